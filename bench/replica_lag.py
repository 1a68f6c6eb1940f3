"""The lab's shared copy (issue 16): replication lag, SIGKILL loss, and serving another rig's run.

1. Lag, in process: a StorageRecorder with ``shared_dir`` records a simulated run at real
   time (``--lag-s``, default 20 s); the replicator keeps, for every copy, the time from the
   size noted by the writer (right after its local ``fsync``) to the copy ``fsync``-ed on
   the share. Printed: p50 / p95 / max in ms.
2. Two real servers (rig-a, rig-b) on one SQLite run database file and one shared
   directory: rig-b records a ``--run-s`` (60 s) run at ``--speed max``, rig-a its own of
   the same length; each server's samples CSV download is timed (``--repeat`` times, best
   kept): rig-a serving rig-b's run (from the share) vs rig-a serving its own.
3. SIGKILL loss: ``--kills`` times, rig-b (``--speed 1``) is killed 2-4 s into a run; the
   rig time of the last sample in rig-b's own raw file minus that of the shared copy.

Here the "share" is a directory on the same local disk (no NAS on this machine), so the lag
is the replicator's own cost, not a network's; figures from this 2-core machine, shared with
other work, are noisy.

    .venv/bin/python bench/replica_lag.py [--lag-s 20] [--run-s 60] [--kills 4]

The last line is
``replica_lag_ms_p95=<n> csv_own_s=<n> csv_shared_s=<n> sigkill_missing_s_max=<n>``.
"""

from __future__ import annotations

import argparse
import random
import shutil
import signal
import sys
import tempfile
import time
from pathlib import Path

import httpx
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from server.devices.sim.simulated_rig import SimulatedRig
from server.model.states import RunState
from server.runs.manager import RigService
from server.spec import TestSpec
from server.storage.rawfile import RawReader
from server.storage.recorder import StorageRecorder
from server.storage.replica import Replicator
from tests.conftest import Server, start_server, wait_for

SPEC = {"controller": "dac", "frequency_hz": 50, "amplitude_um": 200, "ramp_s": 0.1}


def lag(tmp: Path, seconds: float) -> np.ndarray:
    (tmp / "lag-share").mkdir()
    rec = StorageRecorder(tmp / "lag", rig_id="bench", shared_dir=tmp / "lag-share")
    svc = RigService(SimulatedRig(speed=1.0), lambda m: None, rig_id="bench", recorder=rec)
    svc.start_worker()
    try:
        svc.command("start", spec=TestSpec(**SPEC, duration_s=seconds), by="bench").result(10)
        wait_for(
            lambda: svc.machine.state not in (RunState.STARTING, RunState.RUNNING), seconds * 3
        )
    finally:
        svc.shutdown()
        rec.close()
    assert isinstance(rec.replica, Replicator)
    return np.asarray(rec.replica.lags_s) * 1000.0


def csv_time(s: Server, run_id: str, repeat: int) -> tuple[float, int]:
    """(best wall time of the samples CSV download, s; its size, bytes)."""
    best, size = float("inf"), 0
    with s.client(s.viewer) as c:
        c.timeout = httpx.Timeout(600.0)
        for _ in range(repeat):
            t = time.perf_counter()
            size = 0
            with c.stream("GET", f"/api/runs/{run_id}/samples.csv") as r:
                r.raise_for_status()
                for chunk in r.iter_bytes():
                    size += len(chunk)
            best = min(best, time.perf_counter() - t)
    return best, size


def one_run(s: Server, seconds: float) -> str:
    with s.op() as c:
        r = c.post("/api/rig/start", json={**SPEC, "duration_s": seconds})
        r.raise_for_status()
        run_id: str = r.json()["run"]["run_id"]
        wait_for(lambda: not c.get(f"/api/runs/{run_id}").json()["live"], 600, every=0.2)
    return run_id


def last_t(path: Path) -> float:
    with RawReader(path) as r:
        chunks = [info for info, _ in r.iter_chunks()]
    return chunks[-1].t_last_s if chunks else float("nan")


def serve_and_kill(tmp: Path, run_s: float, repeat: int, kills: int) -> tuple[float, float, list]:
    share = tmp / "share"
    share.mkdir()
    env = {"HFRR_DATABASE_URL": f"sqlite:///{tmp / 'lab.db'}", "HFRR_SHARED_DATA_DIR": str(share)}
    a = start_server(tmp / "rig-a", "--speed", "max", "--rig-id", "rig-a", env=env)
    b = start_server(tmp / "rig-b", "--speed", "max", "--rig-id", "rig-b", env=env)
    try:
        run_b, run_a = one_run(b, run_s), one_run(a, run_s)
        wait_for(lambda: (share / "rig-b" / "runs" / f"{run_b}.hfrr.sha256").exists(), 120)
        (own, own_bytes), (shared, shared_bytes) = (
            csv_time(a, run_a, repeat),
            csv_time(a, run_b, repeat),
        )
        print(f"CSV sizes: own {own_bytes} B, rig-b's {shared_bytes} B")
        b.stop()
        missing = []
        for _ in range(kills):
            b = start_server(tmp / "rig-b", "--speed", "1", "--rig-id", "rig-b", env=env)
            with b.op() as c:
                r = c.post("/api/rig/start", json={**SPEC, "duration_s": 3600})
                run_id = r.json()["run"]["run_id"]
                wait_for(lambda c=c, i=run_id: c.get(f"/api/runs/{i}").json()["samples"] > 0, 30)
            time.sleep(random.uniform(2.0, 4.0))
            b.stop(signal.SIGKILL)
            local = tmp / "rig-b" / "runs" / f"{run_id}.hfrr"
            missing.append(last_t(local) - last_t(share / "rig-b" / "runs" / f"{run_id}.hfrr"))
        return own, shared, missing
    finally:
        a.stop()
        b.stop()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lag-s", type=float, default=20.0, help="real-time run for the lag, s")
    ap.add_argument("--run-s", type=float, default=60.0, help="simulated run to download, s")
    ap.add_argument("--repeat", type=int, default=3, help="downloads of each (best kept)")
    ap.add_argument("--kills", type=int, default=4, help="SIGKILLed runs")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="hfrr-replica-"))
    try:
        lags = lag(tmp, args.lag_s)
        p50, p95 = np.percentile(lags, [50, 95])
        print(f"lag: {lags.size} copies, p50 {p50:.2f} ms, p95 {p95:.2f} ms, max {lags.max():.2f}")
        own, shared, missing = serve_and_kill(tmp, args.run_s, args.repeat, args.kills)
        print(
            f"samples CSV of a {args.run_s:.0f} s run from rig-a: own {own:.2f} s, "
            f"rig-b's from the share {shared:.2f} s"
        )
        print(
            "SIGKILL: rig time missing at rig-a vs rig-b's file, s:",
            " ".join(f"{m:.3f}" for m in missing),
        )
        print(
            f"replica_lag_ms_p95={p95:.2f} csv_own_s={own:.2f} csv_shared_s={shared:.2f} "
            f"sigkill_missing_s_max={max(missing, default=float('nan')):.3f}"
        )
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
