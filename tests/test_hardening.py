"""Issue 13's repros against a real server: each now gets a 4xx or the right outcome.

DNS rebinding, a 60 MB body, inputs that made 500s, CSV formula injection, a full disk,
spoofed forwarded headers, tokens in the access log, SIGTERM mid-run, the viewer cap and the
queue bound.
"""

from __future__ import annotations

import csv
import io
import json
import os
import signal
import socket
import sqlite3
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any
from urllib.parse import unquote

import httpx
import pandas as pd
import psutil
import pytest
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import connect

from server.devices.sim.simulated_rig import SimulatedRig
from server.model.states import RunState
from server.runs.manager import RigService
from server.storage.csvsafe import FORMULA_STARTS
from tests.conftest import Server, wait_for, ws_recv

SHORT = {"controller": "dac", "frequency_hz": 50, "amplitude_um": 200, "duration_s": 1.0}
LONG = {**SHORT, "duration_s": 600.0}
TERMINAL = {"completed", "stopped", "aborted", "tripped", "failed", "interrupted"}


def state(srv: Server) -> dict[str, Any]:
    with srv.op() as c:
        snap: dict[str, Any] = c.get("/api/rig").json()
    return snap


def run_to_end(srv: Server, spec: dict[str, Any]) -> dict[str, Any]:
    with srv.op() as c:
        r = c.post("/api/rig/start", json=spec)
        assert r.status_code == 200, r.text
        run_id = r.json()["run"]["run_id"]
    wait_for(lambda: state(srv)["state"]["state"] in TERMINAL, timeout=60)
    with srv.op() as c:
        c.post("/api/rig/acknowledge")
        return {"run_id": run_id, **c.get(f"/api/runs/{run_id}").json()}


def ws(srv: Server, token: str, **headers: str) -> Any:
    return connect(
        srv.ws_url,
        additional_headers={"Authorization": f"Bearer {token}", **headers},
        open_timeout=10,
    )


# -- Host check (DNS rebinding) ----------------------------------------------------------------


def test_rebinding_request_is_refused_and_nothing_moves(server_factory: Any) -> None:
    srv = server_factory("--speed", "5", "--no-auth")
    evil = {"Host": f"evil.example:{srv.port}", "Origin": f"http://evil.example:{srv.port}"}
    with httpx.Client(base_url=srv.base, timeout=10) as c:
        r = c.post("/api/rig/start", json={"duration_s": 2}, headers=evil)
        assert r.status_code == 421, r.text
        assert c.get("/api/rig", headers={"Host": "evil.example"}).status_code == 421
        time.sleep(0.5)
        snap = c.get("/api/rig").json()
    assert snap["state"]["state"] == "idle" and snap["health"]["driving"] is False
    with (
        pytest.raises((InvalidStatus, ConnectionClosed)),
        connect(srv.ws_url, additional_headers=evil, open_timeout=10) as w,
    ):
        w.recv(timeout=5)
    # the names a lab uses still work: loopback names and IP literals
    for host in (
        "localhost",
        f"localhost:{srv.port}",
        f"127.0.0.1:{srv.port}",
        f"[::1]:{srv.port}",
    ):
        with httpx.Client(base_url=srv.base, timeout=10) as c:
            assert c.get("/api/rig", headers={"Host": host}).status_code == 200, host


def test_configured_host_names_are_served(server_factory: Any) -> None:
    srv = server_factory(env={"HFRR_ALLOWED_HOSTS": '["rig-3.lab.example"]'})
    with srv.client(srv.viewer) as c:
        assert c.get("/api/rig", headers={"Host": "rig-3.lab.example:80"}).status_code == 200
        assert c.get("/api/rig", headers={"Host": "rig-4.lab.example"}).status_code == 421


# -- body size and 422s ------------------------------------------------------------------------


def _post_raw(port: int, path: str, body_len: int, chunk: bytes = b"x" * 65536) -> bytes:
    """POST ``body_len`` bytes with a declared length, sending until the server answers."""
    with socket.create_connection(("127.0.0.1", port), timeout=20) as s:
        head = (
            f"POST {path} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n"
            f"Content-Type: application/json\r\nContent-Length: {body_len}\r\n\r\n"
        )
        s.sendall(head.encode())
        s.setblocking(False)
        sent, answer = 0, b""
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and b"\r\n\r\n" not in answer:
            try:
                answer += s.recv(65536)
                if not answer:
                    break
            except BlockingIOError:
                pass
            if sent < body_len:
                try:
                    sent += s.send(chunk[: body_len - sent])
                except (BlockingIOError, BrokenPipeError, ConnectionResetError):
                    time.sleep(0.001)
        return answer


def test_60_mb_login_body_is_refused_with_413_and_little_memory(server: Server) -> None:
    proc = psutil.Process(server.proc.pid)
    before = proc.memory_info().rss
    answers = [_post_raw(server.port, "/api/login", 60 * 1024 * 1024) for _ in range(4)]
    after = proc.memory_info().rss
    for a in answers:
        assert a.startswith(b"HTTP/1.1 413"), a[:200]
    assert len(answers[0]) < 2000  # a short answer, not the body echoed back
    assert after - before < 20 * 1024 * 1024, (before, after)
    # chunked (no declared length): cut off at the limit too
    body = (b"x" * 65536 for _ in range(40))
    with httpx.Client(base_url=server.base, timeout=20) as c:
        r = c.post("/api/login", content=body, headers={"content-type": "application/json"})
    assert r.status_code == 413


FIVE_HUNDREDS: list[tuple[str, str, str]] = [
    ("POST", "/api/rig/start", '{"duration_s": NaN}'),
    ("POST", "/api/rig/start", '{"amplitude_um": Infinity}'),
    ("POST", "/api/rig/start", '{"frequency_hz": 1e999}'),
    ("POST", "/api/rig/start", '{"operator": "\\ud800", "duration_s": 1}'),
    ("POST", "/api/queue", '{"spec": {"duration_s": -Infinity}}'),
    ("POST", "/api/queue", '{"recipe": "iso-12156-1", "overrides": {"sample_label": "x"}}'),
    ("POST", "/api/queue", '{"recipe": "iso-12156-1", "overrides": {"limits": "x"}}'),
    ("POST", "/api/queue", '{"recipe": "iso-12156-1", "overrides": {"index": 3}}'),
    ("GET", "/api/runs?offset=9223372036854775808", ""),
]


def test_inputs_that_made_500s_get_4xx(server: Server) -> None:
    with server.op() as c:
        for method, path, body in FIVE_HUNDREDS:
            r = c.request(
                method,
                path,
                content=body.encode() or None,
                headers={"content-type": "application/json"},
            )
            assert 400 <= r.status_code < 500, (path, body, r.status_code, r.text[:300])
            assert len(r.content) < 20_000
            if r.status_code == 422:
                assert r.json()["detail"], r.text
        assert c.get("/api/rig").json()["state"]["state"] == "idle"
        queue = c.get("/api/queue").json()
    assert queue["items"] == []  # nothing invalid was accepted


def test_non_ascii_tokens_are_wrong_tokens_not_errors(server: Server) -> None:
    bad = "é".encode()
    with httpx.Client(base_url=server.base, timeout=10) as c:
        r = c.get("/api/rig", headers=[(b"authorization", b"Bearer " + bad)])
        assert r.status_code == 401
        r = c.get("/api/rig", headers=[(b"cookie", b"hfrr_session=" + bad)])
        assert r.status_code == 401
        assert c.get("/login", params={"token": "é"}).status_code == 401
        assert c.post("/api/login", json={"token": "é\ud7ff"}).status_code == 401
    with (
        pytest.raises((InvalidStatus, ConnectionClosed)),
        connect(
            server.ws_url, additional_headers=[("Authorization", "Bearer é")], open_timeout=10
        ) as w,
    ):
        w.recv(timeout=5)


# -- CSV formula injection ---------------------------------------------------------------------

EVIL_OPERATOR = 'x,=HYPERLINK("http://evil.example","click")'
EVIL_SAMPLE = "a,b,=1+1"


def test_csv_exports_have_no_formula_cell(server: Server) -> None:
    run = run_to_end(
        server,
        {**SHORT, "operator": EVIL_OPERATOR, "sample_label": EVIL_SAMPLE, "notes": "@SUM(1)\t,"},
    )
    with server.client(server.viewer) as c:
        for kind in ("samples", "cycles"):
            r = c.get(f"/api/runs/{run['run_id']}/{kind}.csv")
            assert r.status_code == 200
            cells = [cell for row in csv.reader(io.StringIO(r.text)) for cell in row]
            text = [x for x in cells if not _is_number(x)]  # "-0.5" is a number, not a formula
            assert text and not [x for x in text if x.startswith(FORMULA_STARTS)]
            comments = [row for row in csv.reader(io.StringIO(r.text)) if row[0].startswith("#")]
            assert all(len(row) == 1 for row in comments), [r for r in comments if len(r) > 1]
            head = {k: unquote(v) for k, _, v in (row[0][2:].partition(": ") for row in comments)}
            assert head["operator"] == EVIL_OPERATOR and head["sample_label"] == EVIL_SAMPLE
            assert json.loads(head["spec"])["notes"] == "@SUM(1)\t,"
            df = pd.read_csv(io.StringIO(r.text), comment="#")
            assert len(df) > 0 and all(df[col].dtype.kind in "fi" for col in df.columns)


def _is_number(cell: str) -> bool:
    try:
        float(cell)
    except ValueError:
        return False
    return True


# -- disk full ---------------------------------------------------------------------------------


@pytest.fixture
def small_disk(tmp_path: Path) -> Iterator[Path]:
    if os.geteuid() != 0:
        pytest.skip("mounting a small tmpfs (a disk that fills) needs root")
    mnt = tmp_path / "small"
    mnt.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=32m", "tmpfs", str(mnt)], check=False)
    if r.returncode != 0:
        pytest.skip("cannot mount a tmpfs here (no mount permission in this container)")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)


def _fill(path: Path) -> None:
    """Write zeros to ``path`` until the file system is full (it may be full already)."""
    try:
        with path.open("wb") as fh:
            while True:
                fh.write(b"\0" * 65536)
                fh.flush()
    except OSError:
        pass


def test_disk_full_mid_run_ends_failed_storage_error(
    server_factory: Any, small_disk: Path, tmp_path: Path
) -> None:
    data = small_disk / "data"
    srv = server_factory("--speed", "2", data_dir=data, env={"HFRR_MIN_FREE_MB": "0"})
    with srv.op() as c:
        r = c.post("/api/rig/start", json={**SHORT, "duration_s": 20.0})
        assert r.status_code == 200, r.text
        run_id = r.json()["run"]["run_id"]
    wait_for(lambda: state(srv)["state"]["state"] == "running", timeout=30)
    filler = small_disk / "filler"
    _fill(filler)
    wait_for(lambda: state(srv)["state"]["state"] in TERMINAL, timeout=60)
    snap = state(srv)
    assert snap["state"]["state"] == "failed" and snap["state"]["reason"] == "storage_error"
    assert snap["health"]["driving"] is False
    filler.unlink(missing_ok=True)  # space comes back: the run's end reaches the database

    def row() -> Any:
        with srv.client(srv.viewer) as c:
            d = c.get(f"/api/runs/{run_id}").json()
        return d if d.get("outcome") == "failed" else None

    d = wait_for(row, timeout=30)
    assert d["reason"] == "storage_error"
    srv.stop()
    again = server_factory("--speed", "5", data_dir=data, env={"HFRR_MIN_FREE_MB": "0"})
    with again.client(again.viewer) as c:
        d = c.get(f"/api/runs/{run_id}").json()
    assert (d["outcome"], d["reason"]) == ("failed", "storage_error")


# -- proxy headers, access log -----------------------------------------------------------------


def test_forwarded_headers_from_an_untrusted_peer_are_ignored(server: Server) -> None:
    spoof = {"X-Forwarded-For": "10.6.6.6", "X-Forwarded-Proto": "https"}
    with server.op() as c:
        assert c.post("/api/rig/abort", headers=spoof).status_code == 200
        events = c.get("/api/events").json()
        # an https Origin is foreign to this http server, whatever X-Forwarded-Proto says
        r = c.post(
            "/api/rig/abort",
            headers={**spoof, "Origin": f"https://127.0.0.1:{server.port}"},
        )
        assert r.status_code == 403
    assert events[-1]["by"] == "operator@127.0.0.1"


def test_trusted_proxy_addresses_are_believed(server_factory: Any) -> None:
    srv = server_factory(env={"HFRR_TRUSTED_PROXIES": '["127.0.0.1"]'})
    with srv.op() as c:
        assert c.post("/api/rig/abort", headers={"X-Forwarded-For": "10.1.2.3"}).status_code == 200
        assert c.get("/api/events").json()[-1]["by"] == "operator@10.1.2.3"


def test_access_log_redacts_tokens(server: Server) -> None:
    with httpx.Client(base_url=server.base, timeout=10) as c:
        assert c.get("/login", params={"token": server.viewer}).status_code == 303
        assert c.get("/login", params={"token": "not-a-token-xyz"}).status_code == 401
    log = wait_for(lambda: (t := server.log()) and "/login?token=REDACTED" in t and t)
    assert server.viewer not in log and "not-a-token-xyz" not in log


# -- SIGTERM -----------------------------------------------------------------------------------


def test_sigterm_mid_run_ends_interrupted_server_shutdown(server_factory: Any) -> None:
    srv = server_factory("--speed", "5")
    with srv.op() as c:
        run_id = c.post("/api/rig/start", json=LONG).json()["run"]["run_id"]
    wait_for(lambda: state(srv)["state"]["state"] == "running", timeout=30)
    srv.stop(signal.SIGTERM)  # uvicorn shuts down gracefully, then re-raises the signal
    assert srv.proc.returncode in (0, -signal.SIGTERM)
    assert "interrupted by server shutdown" in srv.log()
    with sqlite3.connect(srv.data_dir / "runs.db") as db:
        st, reason = db.execute("SELECT state, reason FROM runs WHERE id = ?", (run_id,)).fetchone()
    assert (st, reason) == ("interrupted", "server_shutdown")


def test_shutdown_switches_the_coil_off_and_logs_interrupted() -> None:
    ended: list[tuple[RunState, str | None]] = []

    class Recorder:
        error: str | None = None

        def check_start(self, spec: Any) -> None: ...
        def begin(self, run: Any) -> None: ...
        def samples(self, run: Any, block: Any) -> None: ...
        def cycles(self, run: Any, rows: Any) -> None: ...
        def event(self, run: Any, event: Any) -> None: ...

        def end(self, run: Any) -> None:
            ended.append((run.state, run.reason))

    from server.spec import TestSpec

    rig = SimulatedRig(rig_id="t", speed=5.0)
    svc = RigService(rig, lambda m: None, rig_id="t", recorder=Recorder())
    svc.start_worker()
    svc.command("start", spec=TestSpec(**LONG), by="test").result(60)
    wait_for(lambda: rig.health().driving, timeout=20)
    svc.shutdown()
    assert ended == [(RunState.INTERRUPTED, "server_shutdown")]
    assert not rig.health().driving


def test_a_start_that_fails_after_the_run_began_ends_it_failed_and_the_coil_safe(
    tmp_path: Path,
) -> None:
    """The rig refuses its start once the run is logged (a link that drops between configure
    and start): the run ends ``failed`` (start_failed) in the log, the caller gets the error,
    nothing drives, and the next start works."""
    from server.devices.rig import RigError
    from server.spec import TestSpec
    from server.storage.recorder import StorageRecorder

    class FailingStart(SimulatedRig):
        fail = True

        def start(self) -> None:
            if self.fail:
                raise RigError("link dropped")
            super().start()

    rec = StorageRecorder(tmp_path / "d", rig_id="t")
    rig = FailingStart(rig_id="t", speed=5.0)
    svc = RigService(rig, lambda m: None, rig_id="t", recorder=rec)
    svc.start_worker()
    try:
        spec = TestSpec(controller="dac", duration_s=0.5, ramp_s=0.1)
        with pytest.raises(RigError, match="link dropped"):
            svc.command("start", spec=spec, by="test").result(30)
        assert svc.machine.state is RunState.FAILED and not rig.health().driving
        failed = svc.run
        assert failed is not None and failed.reason == "start_failed"
        rig.fail = False
        svc.command("start", spec=spec, by="test").result(30)
        wait_for(lambda: svc.machine.state is RunState.COMPLETED, 30)
    finally:
        svc.shutdown()
        rec.close()
    con = sqlite3.connect(tmp_path / "d" / "runs.db")
    row = con.execute("SELECT state, reason FROM runs WHERE id = ?", (failed.run_id,)).fetchone()
    assert row == ("failed", "start_failed")


# -- viewer cap, queue bound -------------------------------------------------------------------


def test_viewers_past_the_cap_are_refused_cleanly_operator_still_gets_in(
    server_factory: Any,
) -> None:
    srv = server_factory(env={"HFRR_MAX_WS_CLIENTS": "2"})
    with ws(srv, srv.viewer) as a, ws(srv, srv.viewer) as b:
        assert ws_recv(a)["type"] == ws_recv(b)["type"] == "hello"
        with ws(srv, srv.viewer) as c, pytest.raises(ConnectionClosed) as closed:
            c.recv(timeout=10)
        assert closed.value.rcvd is not None and closed.value.rcvd.code == 1013
        assert "too many viewers" in closed.value.rcvd.reason
        with ws(srv, srv.operator) as op:
            assert ws_recv(op)["type"] == "hello"
    assert "websocket refused" in srv.log()
    with ws(srv, srv.viewer) as again:  # places come back when viewers leave
        assert ws_recv(again)["type"] == "hello"


def test_queue_is_bounded(server_factory: Any) -> None:
    srv = server_factory(env={"HFRR_MAX_QUEUE_ITEMS": "3"})
    with srv.op() as c:
        c.post("/api/queue/pause")
        body = [{"spec": {**SHORT}} for _ in range(3)]
        assert c.post("/api/queue", json=body).status_code == 200
        r = c.post("/api/queue", json={"spec": SHORT})
        assert r.status_code == 409 and "at most 3" in r.json()["detail"]
        assert len(c.get("/api/queue").json()["items"]) == 3
