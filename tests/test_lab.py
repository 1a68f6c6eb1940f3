"""The lab overview: two real servers (rig-a, rig-b) on one run database publish their status
into ``lab_status``; rig-b's state change shows in rig-a's ``GET /api/lab`` (latency printed,
not asserted) and a SIGKILLed rig-b is shown stale. Runs on a shared SQLite file always and on
the PostgreSQL test cluster when HFRR_TEST_POSTGRES_URL is set."""

from __future__ import annotations

import signal
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.conftest import Server, postgres_database, start_server, wait_for

SHORT = {"controller": "dac", "frequency_hz": 50, "amplitude_um": 200, "ramp_s": 0.1}


@pytest.fixture(params=["sqlite", "postgresql"])
def db_url(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[str]:
    if request.param == "sqlite":
        yield f"sqlite:///{tmp_path / 'lab.db'}"
        return
    with postgres_database("hfrr_lab") as url:
        yield url


def lab_rig(c: Any, rig_id: str) -> dict[str, Any] | None:
    rigs = c.get("/api/lab").json()["rigs"]
    return next((r for r in rigs if r["rig_id"] == rig_id), None)


def test_two_rigs_in_one_overview(tmp_path: Path, db_url: str) -> None:
    env = {"HFRR_DATABASE_URL": db_url}
    a = start_server(tmp_path / "a", "--speed", "5", "--rig-id", "rig-a", env=env)
    b: Server | None = None
    try:
        b = start_server(tmp_path / "b", "--speed", "5", "--rig-id", "rig-b", env=env)
        with a.client(a.viewer) as va, b.op() as ob:
            view = wait_for(
                lambda: len(va.get("/api/lab").json()["rigs"]) == 2 and va.get("/api/lab").json()
            )
            assert view["this_rig"] == "rig-a" and view["stale_after_s"] > 0
            both = {r["rig_id"]: r for r in view["rigs"]}
            assert both["rig-b"]["state"] == "idle" and not both["rig-b"]["stale"]
            assert both["rig-a"]["kind"] == "sim"
            assert "stroke calibration missing" in both["rig-b"]["problems"]
            t0 = time.monotonic()
            r = ob.post("/api/rig/start", json={**SHORT, "duration_s": 20, "operator": "Ann"})
            t_answer = time.monotonic()
            assert r.status_code == 200, r.text
            run_id = r.json()["run"]["run_id"]
            seen = wait_for(
                lambda: (s := lab_rig(va, "rig-b")) and s["run_id"] == run_id and s, every=0.01
            )
            t_seen = time.monotonic()
            assert seen["state"] in ("starting", "running") and seen["operator"] == "Ann"
            print(
                f"lab latency rig-b start -> rig-a /api/lab ({db_url.split(':')[0]}): "
                f"{(t_seen - t0) * 1000:.0f} ms from the request, "
                f"{(t_seen - t_answer) * 1000:.0f} ms after its answer"
            )
            running = wait_for(
                lambda: (
                    (s := lab_rig(va, "rig-b"))
                    and s["state"] == "running"
                    and s["friction_coefficient"] is not None
                    and s["time_left_s"] is not None
                    and s
                ),
            )
            assert running["phase"] == "motion" and 0 < running["time_left_s"] <= 20
            b.stop(signal.SIGKILL)
            t_kill = time.monotonic()
            stale = wait_for(lambda: (s := lab_rig(va, "rig-b")) and s["stale"] and s, timeout=20)
            print(f"rig-b shown stale {time.monotonic() - t_kill:.1f} s after SIGKILL")
            assert stale["state"] == "running" and stale["age_s"] > view["stale_after_s"]
            assert not lab_rig(va, "rig-a")["stale"]  # type: ignore[index]
    finally:
        a.stop()
        if b is not None:
            b.stop()
