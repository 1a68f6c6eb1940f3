"""Several rigs, one PostgreSQL: two real servers writing concurrently lose nothing."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from typing import Any

import pytest

from tests.conftest import POSTGRES_URL, Server, postgres_database, start_server, wait_for

pytestmark = pytest.mark.skipif(
    not POSTGRES_URL, reason="HFRR_TEST_POSTGRES_URL is not set (scripts/test sets it)"
)


@pytest.fixture
def pg_url() -> Iterator[str]:
    """A fresh database on the test cluster, dropped afterwards."""
    with postgres_database("hfrr_multi") as url:
        yield url


def run_many(s: Server, n: int, out: list[str], errors: list[str]) -> None:
    spec = {
        "controller": "dac",
        "frequency_hz": 50,
        "amplitude_um": 200,
        "ramp_s": 0.1,
        "duration_s": 1.5,
    }
    try:
        with s.op() as c:
            for _ in range(n):
                r = c.post("/api/rig/start", json=spec)
                assert r.status_code == 200, r.text
                out.append(r.json()["run"]["run_id"])
                wait_for(
                    lambda c=c: c.get("/api/rig").json()["state"]["state"] == "completed",
                    timeout=60,
                )
    except Exception as exc:  # reported by the test thread
        errors.append(repr(exc))


def test_two_servers_one_database(tmp_path: Any, pg_url: str) -> None:
    env = {"HFRR_DATABASE_URL": pg_url}
    servers: list[Server] = []
    started: list[Server] = []

    def start(rig: str) -> None:
        started.append(start_server(tmp_path / rig, "--speed", "10", "--rig-id", rig, env=env))

    try:
        # both start at once: the migration lock makes them migrate one after the other
        threads = [threading.Thread(target=start, args=(r,)) for r in ("rig-a", "rig-b")]
        for t in threads:
            t.start()
        for t in threads:
            t.join(120)
        servers = sorted(started, key=lambda s: s.args[s.args.index("--rig-id") + 1])
        assert len(servers) == 2
        ids: dict[str, list[str]] = {"rig-a": [], "rig-b": []}
        errors: list[str] = []
        workers = [
            threading.Thread(target=run_many, args=(s, 4, ids[r], errors))
            for s, r in zip(servers, ("rig-a", "rig-b"), strict=True)
        ]
        for t in workers:
            t.start()
        for t in workers:
            t.join(300)
        assert not errors, errors
        assert all(i.startswith("rig-a-") for i in ids["rig-a"])
        assert all(i.startswith("rig-b-") for i in ids["rig-b"])
        a, b = servers
        with a.op() as c:

            def all_done() -> dict[str, Any] | None:
                got = c.get("/api/runs", params={"limit": 100}).json()
                done = [r for r in got["runs"] if r["outcome"] == "completed"]
                return got if len(done) == 8 else None

            everything = wait_for(all_done, timeout=60)
            only_b = c.get("/api/runs", params={"rig": "rig-b", "limit": 100}).json()
            assert {r["run_id"] for r in everything["runs"]} == set(ids["rig-a"] + ids["rig-b"])
            assert {r["run_id"] for r in only_b["runs"]} == set(ids["rig-b"])
            assert {r["rig_id"] for r in only_b["runs"]} == {"rig-b"}
            # nothing lost: every run has all its cycles and samples, whoever reads it
            # (samples and cycles files stay on the rig that made them: each run's are read
            # from its own server; the shared database holds its row and summary)
            for run in everything["runs"]:
                own = a if run["rig_id"] == "rig-a" else b
                with own.op() as oc:
                    detail = oc.get(f"/api/runs/{run['run_id']}").json()
                    cyc = oc.get(f"/api/runs/{run['run_id']}/cycles").json()
                # 15000 from motion start; a run that began off centre also keeps the samples
                # of its centring move (recorded before t = 0)
                assert detail["samples"] >= 15000
                n_cycles = len(next(iter(cyc["columns"].values()))) if "columns" in cyc else None
                # every cycle of the 1.5 s at 50 Hz, the last one (ending with the run) too
                assert n_cycles == detail["summary"]["cycles"] == 75
        with b.op() as c:  # the other server sees the same log
            assert c.get("/api/runs", params={"limit": 100}).json()["total"] == 8
    finally:
        for s in started:
            s.stop()


# -- one history for the lab: run files through a shared directory (issue 16) --------------

SHORT = {"controller": "dac", "frequency_hz": 50, "amplitude_um": 200, "ramp_s": 0.1}
#: The recorder's flush interval (fsync, then the replicator copies), s of wall time.
FLUSH_S = 0.5


def two_rigs(tmp_path: Any, pg_url: str, *args: str) -> tuple[Server, Server, Any]:
    """rig-a and rig-b on one PostgreSQL and one shared directory (their own data dirs)."""
    share = tmp_path / "share"
    share.mkdir()
    env = {"HFRR_DATABASE_URL": pg_url, "HFRR_SHARED_DATA_DIR": str(share)}
    up: dict[str, Server] = {}

    def start(rig: str) -> None:
        up[rig] = start_server(tmp_path / rig, *args, "--rig-id", rig, env=env)

    threads = [threading.Thread(target=start, args=(r,)) for r in ("rig-a", "rig-b")]
    for t in threads:
        t.start()
    for t in threads:
        t.join(120)
    if len(up) != 2:
        for s in up.values():
            s.stop()
        raise AssertionError(f"only {sorted(up)} started")
    return up["rig-a"], up["rig-b"], share


def without_export_time(text: bytes) -> list[bytes]:
    """An export's lines without its ``exported_at`` header line (the one that differs)."""
    return [ln for ln in text.splitlines() if not ln.startswith(b"# exported_at")]


def downloads_match(a: Server, b: Server, share: Any) -> None:
    """A run made on rig-b, downloaded from rig-a: samples CSV and Parquet, cycles CSV,
    per-run plot columns and the report, equal to rig-b's own downloads."""
    import io

    import pyarrow.parquet as pq

    with b.op() as cb:
        r = cb.post("/api/rig/start", json={**SHORT, "duration_s": 1.0})
        assert r.status_code == 200, r.text
        run_id = r.json()["run"]["run_id"]
        wait_for(lambda: not cb.get(f"/api/runs/{run_id}").json()["live"], timeout=60)
    # the copy ends with the raw file's SHA-256 sidecar, after the run's files
    wait_for(lambda: (share / "rig-b" / "runs" / f"{run_id}.hfrr.sha256").exists(), 30)
    assert not (a.data_dir / "runs" / f"{run_id}.hfrr").exists()  # rig-a has no file
    got: dict[str, dict[str, bytes]] = {}
    for name, s in (("a", a), ("b", b)):
        with s.client(s.viewer) as c:
            got[name] = {}
            for what in ("samples.csv", "samples.parquet", "cycles.csv", "report.pdf"):
                resp = c.get(f"/api/runs/{run_id}/{what}")
                assert resp.status_code == 200, (name, what, resp.text[:200])
                got[name][what] = resp.content
            cyc = c.get(f"/api/runs/{run_id}/cycles").json()
            got[name]["cycles"] = repr(cyc["columns"]).encode()
    rows_b = without_export_time(got["b"]["samples.csv"])
    assert len(rows_b) > 10_000  # 1 s at 10 kHz, and the header
    # byte for byte the same but for the export time
    assert without_export_time(got["a"]["samples.csv"]) == rows_b
    assert without_export_time(got["a"]["cycles.csv"]) == without_export_time(
        got["b"]["cycles.csv"]
    )
    assert got["a"]["cycles"] == got["b"]["cycles"]  # the per-run plots
    ta, tb = (pq.read_table(io.BytesIO(got[n]["samples.parquet"])) for n in ("a", "b"))
    assert ta.num_rows == tb.num_rows >= 10_000
    # every value (NaN where NaN); the schema's metadata holds the export time
    assert ta.schema.remove_metadata() == tb.schema.remove_metadata()
    assert ta.to_pandas().equals(tb.to_pandas())
    meta_a, meta_b = ({**(t.schema.metadata or {})} for t in (ta, tb))
    for m in (meta_a, meta_b):
        m.pop(b"exported_at", None)
    assert meta_a == meta_b
    assert got["a"]["report.pdf"].startswith(b"%PDF") and got["b"]["report.pdf"][:4] == b"%PDF"


def last_time(path: Any) -> tuple[int, float]:
    """(samples, rig time of the last sample, s) in the good chunks of a raw file."""
    from server.storage.rawfile import RawReader

    with RawReader(path) as r:
        chunks = [info for info, _ in r.iter_chunks()]
    return sum(c.n_rows for c in chunks), chunks[-1].t_last_s


def test_rig_b_runs_read_from_rig_a_through_the_share(tmp_path: Any, pg_url: str) -> None:
    """Downloads of rig-b's runs from rig-a equal rig-b's; rig-b SIGKILLed mid-run: its run
    reads from rig-a to the last flush, and the copy is completed when rig-b is back."""
    import io
    import signal

    import pandas as pd

    speed = 2.0
    a, b, share = two_rigs(tmp_path, pg_url, "--speed", str(speed))
    try:
        downloads_match(a, b, share)
        with b.op() as cb:
            r = cb.post("/api/rig/start", json={**SHORT, "duration_s": 3600})
            assert r.status_code == 200, r.text
            run_id = r.json()["run"]["run_id"]
            wait_for(lambda: cb.get(f"/api/runs/{run_id}").json()["samples"] >= 40_000, 60)
        time.sleep(0.3)  # not just after a flush (that progress is committed right after one)
        b.stop(signal.SIGKILL)
        assert b.proc.returncode == -signal.SIGKILL
        local = b.data_dir / "runs" / f"{run_id}.hfrr"
        copy = share / "rig-b" / "runs" / f"{run_id}.hfrr"
        n_local, t_local = last_time(local)
        n_copy, t_copy = last_time(copy)
        with a.client(a.viewer) as ca:
            resp = ca.get(f"/api/runs/{run_id}/samples.csv")
            assert resp.status_code == 200
            df = pd.read_csv(io.BytesIO(resp.content), comment="#")
            detail = ca.get(f"/api/runs/{run_id}").json()
        assert len(df) == n_copy > 0 and df.notna()["t_s"].all()
        assert df["t_s"].diff().iloc[1:].round(6).eq(1e-4).all()  # contiguous, nothing torn
        # what rig-a misses is what rig-b had not flushed (and copied) when it died
        missing_s = t_local - t_copy
        assert 0.0 <= missing_s <= (2 * FLUSH_S + 1.0) * speed, missing_s
        assert n_copy >= detail["samples"]  # all the shared database reported
        print(f"sigkill_missing_s={missing_s:.4f} rig_time (speed {speed})")
        # rig-b back: recovery marks the run, and the copy is completed from its file
        b2 = start_server(
            b.data_dir,
            *b.args,
            env={"HFRR_DATABASE_URL": pg_url, "HFRR_SHARED_DATA_DIR": str(share)},
        )
        try:
            wait_for(lambda: copy.read_bytes() == local.read_bytes(), 30)
            with a.client(a.viewer) as ca:
                d = ca.get(f"/api/runs/{run_id}").json()
                assert d["outcome"] == "interrupted" and d["samples"] == n_local
                resp = ca.get(f"/api/runs/{run_id}/samples.csv")
                assert len(pd.read_csv(io.BytesIO(resp.content), comment="#")) == n_local
        finally:
            b2.stop()
    finally:
        a.stop()
        b.stop()
