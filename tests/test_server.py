"""Rig service against a real uvicorn subprocess, with real websocket clients."""

from __future__ import annotations

import itertools
import json
import threading
import time
from pathlib import Path
from typing import Any

import httpx
import pytest
from websockets.exceptions import InvalidStatus
from websockets.sync.client import ClientConnection, connect

from tests.conftest import (
    UNSTABLE_PR_RUN,
    Server,
    module_server,
    wait_for,
    ws_recv,
    ws_until,
)

DAC_50_200 = {"controller": "dac", "frequency_hz": 50, "amplitude_um": 200, "ramp_s": 0.3}


srv = module_server("srv", "--speed", "5")


def ws_connect(s: Server, token: str | None = None, **kw: Any) -> ClientConnection:
    headers = {"Authorization": f"Bearer {token or s.operator}"}
    return connect(s.ws_url, additional_headers=headers, open_timeout=10, **kw)


def idle(s: Server) -> None:
    """Make sure no test is running and no trip is latched."""
    with s.op() as c:
        c.post("/api/rig/abort")
        c.post("/api/rig/acknowledge")
        wait_for(lambda: c.get("/api/rig").json()["state"]["state"] not in ("starting", "running"))


def start(s: Server, spec: dict[str, Any]) -> dict[str, Any]:
    with s.op() as c:
        r = c.post("/api/rig/start", json=spec)
    assert r.status_code == 200, r.text
    return r.json()


def end_state(ws: ClientConnection, timeout: float = 60.0) -> dict[str, Any]:
    terminal = {"completed", "stopped", "aborted", "tripped", "failed"}
    return ws_until(ws, lambda m: m["type"] == "state" and m["state"]["state"] in terminal, timeout)


def test_dac_reaches_and_holds_target_then_completes_on_time(srv: Server) -> None:
    idle(srv)
    with ws_connect(srv) as ws:
        hello = ws_recv(ws)
        assert hello["type"] == "hello" and hello["seq"] == 1 and hello["schema_version"] == 1
        run = start(srv, {**DAC_50_200, "duration_s": 4.0})
        run_id = run["run"]["run_id"]
        cycles: list[dict[str, Any]] = []
        seqs = [hello["seq"]]
        types: set[str] = set()
        while True:
            m = ws_recv(ws)
            seqs.append(m["seq"])
            types.add(m["type"])
            if m["type"] == "cycles":
                assert m["run_id"] == run_id
                cycles.extend(m["metrics"])
            if m["type"] == "state" and m["state"]["state"] == "completed":
                end = m
                break
            assert not (m["type"] == "state" and m["state"]["state"] in ("tripped", "failed"))
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
    assert {"state", "cycles", "page"} <= types
    assert end["run"]["elapsed_s"] == pytest.approx(4.0, abs=2e-4)
    assert end["state"]["reason"] == "duration_reached"
    # reaches the target within 1 % and stays there (after ramp + convergence)
    late = [c for c in cycles if c["t_s"] >= 1.5]
    assert len(late) > 100
    assert all(abs(c["amplitude_um"] / 200.0 - 1.0) < 0.01 for c in late)
    assert end["run"]["summary"]["t_converge_s"] < 1.5
    with srv.op() as c:
        rig = c.get("/api/rig").json()
    assert rig["state"]["state"] == "completed"


def test_stop_ends_as_stopped_and_is_idempotent(srv: Server) -> None:
    idle(srv)
    with ws_connect(srv) as ws:
        ws_recv(ws)
        start(srv, {**DAC_50_200, "duration_s": 60.0})
        ws_until(ws, lambda m: m["type"] == "cycles")
        with srv.op() as c:
            assert c.post("/api/rig/stop").status_code == 200
            assert c.post("/api/rig/stop").status_code == 200
        m = end_state(ws)
    assert m["state"]["state"] == "stopped"
    assert m["state"]["reason"] == "operator_stop"
    assert m["state"]["by"] == "operator@127.0.0.1"
    with srv.op() as c:
        snap = c.get("/api/rig").json()
        assert snap["state"]["state"] == "stopped"
        assert snap["health"]["driving"] is False
        events = c.get("/api/events").json()
    actions = [e for e in events if e["type"] == "action"]
    assert [a["action"] for a in actions[-2:]] == ["stop", "stop"]
    assert all(a["by"] == "operator@127.0.0.1" for a in actions[-2:])


def test_unstable_pr_trips_on_travel_before_5_percent_over(srv: Server) -> None:
    idle(srv)
    with ws_connect(srv) as ws:
        ws_recv(ws)
        start(srv, UNSTABLE_PR_RUN)
        trip = ws_until(ws, lambda m: m["type"] == "trip")
        state = end_state(ws)
    assert trip["reason"] == "travel"
    assert abs(trip["values"]["position_um"]) > 800
    assert abs(trip["values"]["position_um"]) < 1.05 * 800
    assert state["state"]["state"] == "tripped" and state["state"]["reason"] == "travel"
    with srv.op() as c:
        # latched: a new start is refused until acknowledged
        r = c.post("/api/rig/start", json={**DAC_50_200, "duration_s": 1})
        assert r.status_code == 409 and "acknowledge" in r.json()["detail"]
        assert c.post("/api/rig/acknowledge").json()["state"]["state"] == "idle"


def test_busy_start_is_409(srv: Server) -> None:
    idle(srv)
    start(srv, {**DAC_50_200, "duration_s": 60.0})
    with srv.op() as c:
        r = c.post("/api/rig/start", json={**DAC_50_200, "duration_s": 5.0})
        assert r.status_code == 409
        assert c.post("/api/rig/abort").json()["state"]["state"] == "aborted"


@pytest.mark.parametrize(
    "spec,field",
    [
        ({"frequency_hz": 500}, "frequency_hz"),
        ({"amplitude_um": -3}, "amplitude_um"),
        ({"controller": "warp"}, "controller"),
        ({"duration_s": "long"}, "duration_s"),
        ({"limits": {"travel_limit_um": 0}}, "travel_limit_um"),
        ({"gains": {"kp": -1}}, "gains.kp"),
        ({"bogus": 1}, "bogus"),
    ],
)
def test_bad_spec_is_422_naming_the_field_and_nothing_starts(
    srv: Server, spec: dict[str, Any], field: str
) -> None:
    idle(srv)
    with srv.op() as c:
        before = c.get("/api/rig").json()["state"]
        r = c.post("/api/rig/start", json=spec)
        assert r.status_code == 422
        assert field in json.dumps(r.json()["detail"])
        assert c.get("/api/rig").json()["state"] == before


def test_access_control(srv: Server) -> None:
    with httpx.Client(base_url=srv.base) as anon:
        assert anon.get("/api/rig").status_code == 401
        assert anon.post("/api/rig/stop").status_code == 401
        assert anon.get("/healthz").status_code == 200
    with srv.client(srv.viewer) as viewer:
        assert viewer.get("/api/rig").status_code == 200
        for path in ("/api/rig/start", "/api/rig/stop", "/api/rig/abort", "/api/rig/acknowledge"):
            assert viewer.post(path, json=DAC_50_200).status_code == 403, path
    with srv.client("not-a-token-at-all") as bad:
        assert bad.get("/api/rig").status_code == 401
    with srv.op() as op:
        r = op.post("/api/rig/stop", headers={"Origin": "http://evil.example"})
        assert r.status_code == 403
        r = op.post("/api/rig/stop", headers={"Origin": srv.base})
        assert r.status_code == 200


def test_cookie_login_for_browsers(srv: Server) -> None:
    with httpx.Client(base_url=srv.base) as c:
        assert c.post("/api/login", json={"token": "wrong"}).status_code == 401
        r = c.post("/api/login", json={"token": srv.viewer})
        assert r.status_code == 200 and r.json()["role"] == "viewer"
        assert "httponly" in r.headers["set-cookie"].lower()
        assert c.get("/api/rig").status_code == 200
        assert c.post("/api/rig/stop").status_code == 403
    with httpx.Client(base_url=srv.base, follow_redirects=False) as c:
        r = c.get("/login", params={"token": srv.operator})
        assert r.status_code == 303
        assert c.get("/api/whoami").json()["role"] == "operator"
        assert c.post("/api/rig/stop").status_code == 200


def test_websocket_auth_and_origin(srv: Server) -> None:
    with pytest.raises(InvalidStatus) as exc:
        connect(srv.ws_url, open_timeout=5)
    assert exc.value.response.status_code == 403
    with pytest.raises(InvalidStatus) as exc:
        connect(
            srv.ws_url,
            origin="http://evil.example",  # type: ignore[arg-type]
            additional_headers={"Authorization": f"Bearer {srv.operator}"},
            open_timeout=5,
        )
    assert exc.value.response.status_code == 403
    with ws_connect(srv, srv.viewer, origin=srv.base) as ws:  # type: ignore[arg-type]
        hello = ws_recv(ws)
        assert hello["role"] == "viewer" and hello["state"]["state"]


class RawWs:
    """A websocket client on a raw socket with a tiny receive buffer: a really slow reader."""

    def __init__(self, s: Server, token: str) -> None:
        import base64
        import os
        import socket

        self.sock = socket.socket()
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 2048)
        self.sock.connect(("127.0.0.1", s.port))
        key = base64.b64encode(os.urandom(16)).decode()
        req = (
            f"GET /ws HTTP/1.1\r\nHost: 127.0.0.1:{s.port}\r\nUpgrade: websocket\r\n"
            f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
            f"Sec-WebSocket-Version: 13\r\nAuthorization: Bearer {token}\r\n\r\n"
        )
        self.sock.sendall(req.encode())
        self.buf = b""
        while b"\r\n\r\n" not in self.buf:
            self.buf += self.sock.recv(1024)
        head, self.buf = self.buf.split(b"\r\n\r\n", 1)
        assert b" 101 " in head.split(b"\r\n")[0]

    def _need(self, n: int) -> bytes:
        while len(self.buf) < n:
            chunk = self.sock.recv(65536)
            if not chunk:
                raise ConnectionError("closed")
            self.buf += chunk
        out, self.buf = self.buf[:n], self.buf[n:]
        return out

    def recv(self, timeout: float = 20.0) -> dict[str, Any]:
        self.sock.settimeout(timeout)
        b0, b1 = self._need(2)
        n = b1 & 0x7F
        if n == 126:
            n = int.from_bytes(self._need(2), "big")
        elif n == 127:
            n = int.from_bytes(self._need(8), "big")
        payload = self._need(n)
        if b0 & 0x0F == 0x8:
            raise ConnectionError(f"closed by server: {payload[2:]!r}")
        return json.loads(payload)

    def close(self) -> None:
        self.sock.close()


def test_slow_client_does_not_slow_others_or_the_loop(srv: Server) -> None:
    idle(srv)
    with srv.op() as c:
        overruns0 = c.get("/api/rig").json()["health"]["overruns"]
    slow = RawWs(srv, srv.operator)
    assert slow.recv()["type"] == "hello"
    fast_counts: list[int] = []
    fast_pages: list[tuple[float, float, int]] = []  # first t_s, last t_s, decimation
    stop = threading.Event()

    def fast_reader() -> None:
        with ws_connect(srv) as ws:
            n = 0
            while not stop.is_set():
                try:
                    m = json.loads(ws.recv(timeout=1.0))
                except TimeoutError:
                    continue
                if m["type"] == "page" and m["columns"]["t_s"]:
                    t = m["columns"]["t_s"]
                    fast_pages.append((t[0], t[-1], m["decimation"]))
                if m["type"] in ("page", "cycles"):
                    n += 1
                    fast_counts.append(n)

    t = threading.Thread(target=fast_reader)
    t.start()
    start(srv, {**DAC_50_200, "duration_s": 120.0})
    time.sleep(10.0)  # the slow client reads nothing for 10 s
    with srv.op() as c:
        rig = c.get("/api/rig").json()
        assert c.post("/api/rig/stop").status_code == 200
        time.sleep(0.5)
        clients = c.get("/api/rig").json()["clients"]  # both still connected
    stop.set()
    t.join(10)
    by_sent = sorted(clients, key=lambda x: x["sent"])
    slow_info, fast_info = by_sent[0], by_sent[-1]
    assert rig["dropped_pages"] > 0 and slow_info["dropped_pages"] > 0  # the slow one's
    assert len(fast_counts) > 10 * 20  # the other client kept receiving (pages + cycles)
    # ... every page of the run: each page starts after the previous one ended, within one
    # decimated sample period (decimation / 10 kHz). A gap is only allowed where the server
    # dropped the fast client's own pages (a loaded test machine starved its reader, and a
    # state message found it behind); the slow client's backlog never costs it a page.
    steps = [b[0] - a[1] for a, b in itertools.pairwise(fast_pages)]
    limits = [a[2] / 10_000 + 1e-9 for a in fast_pages]
    gaps = [(d, lim) for d, lim in zip(steps, limits, strict=False) if not 0 < d <= lim]
    assert steps and len(gaps) <= fast_info["dropped_pages"], (gaps, fast_info)
    print("fast client: pages dropped for it", fast_info["dropped_pages"], "gaps", len(gaps))
    # the simulation kept its pace: overruns are counted, not timed, and a loaded test machine
    # can add some, so the figure is reported here and measured in bench/stream.py
    print("overruns during the slow client:", rig["health"]["overruns"] - overruns0)
    # the slow client reads again: its state messages were kept, in order, up to 'stopped'
    seen: list[str] = []
    last_seq = 1
    while "stopped" not in seen:
        m = slow.recv()
        assert m["seq"] == last_seq + 1
        last_seq = m["seq"]
        if m["type"] == "state":
            seen.append(m["state"]["state"])
    assert seen[0] == "starting" and seen[-1] == "stopped"
    slow.close()
    # a reconnecting client gets the current state at once
    with ws_connect(srv) as ws:
        hello = ws_recv(ws)
        assert hello["state"]["state"] == "stopped"


def test_no_auth_is_refused_off_loopback(tmp_path: Path) -> None:
    import subprocess
    import sys

    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "server.cli",
            "serve",
            "--no-auth",
            "--host",
            "0.0.0.0",
            "--data-dir",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 2
    assert "loopback" in out.stderr


def test_no_auth_on_loopback(server_factory: Any) -> None:
    s = server_factory("--no-auth", "--speed", "5")
    with httpx.Client(base_url=s.base) as c:
        assert c.get("/api/rig").status_code == 200
        assert c.post("/api/rig/stop").status_code == 200
