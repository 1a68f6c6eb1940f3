"""Several rigs, one PostgreSQL: two real servers writing concurrently lose nothing."""

from __future__ import annotations

import os
import secrets
import threading
from collections.abc import Iterator
from typing import Any

import pytest
import sqlalchemy as sa

from tests.conftest import Server, start_server, wait_for

ADMIN_URL = os.environ.get("HFRR_TEST_POSTGRES_URL")
pytestmark = pytest.mark.skipif(
    not ADMIN_URL, reason="HFRR_TEST_POSTGRES_URL is not set (scripts/test sets it)"
)


@pytest.fixture
def pg_url() -> Iterator[str]:
    """A fresh database on the test cluster, dropped afterwards."""
    assert ADMIN_URL
    name = f"hfrr_multi_{secrets.token_hex(4)}"
    admin = sa.create_engine(ADMIN_URL, isolation_level="AUTOCOMMIT")
    with admin.connect() as c:
        c.exec_driver_sql(f"CREATE DATABASE {name}")
    yield ADMIN_URL.rsplit("/", 1)[0] + "/" + name
    with admin.connect() as c:
        c.exec_driver_sql(f"DROP DATABASE IF EXISTS {name} WITH (FORCE)")
    admin.dispose()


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
