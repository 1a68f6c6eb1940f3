"""The run path's compiled code is loaded before the first run drives the rig.

In a fresh interpreter (numba's state is per process): before :func:`warm_up` none of the
run path's compiled functions is loaded; after it each one is; a run's real blocks (a
simulated rig's, through the cycle analyzer, the interlocks and a raw file written and read
back) then load nothing more, so the warm-up used the argument types a run uses. The order in
a real server (warm-up logged before the first run starts) is checked in
``test_serial_dsp.py`` and ``test_firmware.py``.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

from conftest import Server, wait_for

from server.spec import InterlockLimits  # importing server sets NUMBA_CACHE_DIR

ROOT = Path(__file__).resolve().parent.parent
#: the warm-up's log line: "run path's compiled code loaded in 0.61 s (before the rig is connected)"
TOOK = re.compile(r"compiled code loaded in ([0-9.]+) s")

SCRIPT = r"""
import json, sys, tempfile
from pathlib import Path
from server.runs import cycle_kernel as ck, interlock_kernel as ik
from server.storage import compiled as sc
fns = {
    "analyse": ck.analyse, "append": ck.append, "scan": ik.scan,
    "to_counts": sc.to_counts, "to_exact_counts": sc.to_exact_counts,
    "delta4": sc.delta4, "delta8": sc.delta8, "undelta4": sc.undelta4, "undelta8": sc.undelta8,
}
def loaded():
    return {k: len(f.signatures) for k, f in fns.items()}

from server.runs.warmup import warm_up
from server.spec import TestSpec
spec = TestSpec()
before = loaded()
took = warm_up(spec, 42.0)
after = loaded()
again = warm_up(spec, 42.0)

from server.devices.sim.simulated_rig import SimulatedRig
from server.runs.cycles import CycleAnalyzer
from server.runs.interlocks import Interlocks
from server.storage.rawfile import RawReader, RawWriter
from server.storage.runfile import slow_columns, stored_columns
rig = SimulatedRig(speed=None)
rig.connect()
rig.configure(spec.model_copy(update={"fluid": "reference-high"}).drive_config(42.0))
rig.start()
rig.start_motion()
blocks = []
while sum(b.n for b in blocks) < 20_000:
    b = rig.poll(1.0)
    if b is not None and b.n:
        blocks.append(b)
rig.close()
t0 = float(blocks[0].columns["t_s"][0])
cycles = CycleAnalyzer(spec.frequency_hz, 1e-4, t0)
locks = Interlocks(spec, bus_voltage_v=42.0, t_start_s=t0)
rows = 0
d = Path(tempfile.mkdtemp())
raw = RawWriter(d / "run.hfrr", stored_columns(blocks[0]))
slow = RawWriter(d / "run.slow.hfrr", slow_columns())
for b in blocks:
    rows += len(cycles.feed(b))
    assert locks.check(b) is None
    raw.append(b.first_index, {**b.columns, **b.extra})
    if b.n_slow:
        slow.append(b.first_index, b.slow)
raw.close()
slow.close()
with RawReader(d / "run.hfrr") as r:
    n = sum(len(r.read(c)["t_s"]) for c in r.chunks())
with RawReader(d / "run.slow.hfrr") as r:
    n_slow = sum(len(r.read(c)["t_s"]) for c in r.chunks())
print(json.dumps({
    "before": before, "after": after, "run": loaded(), "took": took, "again": again,
    "cycles": rows, "samples": n, "slow": n_slow,
}))
"""


def test_warm_up_loads_every_compiled_function_of_a_run_with_a_runs_types() -> None:
    out = subprocess.run(
        [sys.executable, "-c", SCRIPT], cwd=ROOT, capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr
    got = json.loads(out.stdout.strip().splitlines()[-1])
    print(got)
    assert all(n == 0 for n in got["before"].values()), got["before"]
    assert all(n >= 1 for n in got["after"].values()), got["after"]
    assert got["took"] > 0 and got["again"] is None
    # the run's blocks really went through every part, and needed nothing new compiled
    assert got["cycles"] >= 90 and got["samples"] >= 20_000 and got["slow"] >= 15
    assert got["run"] == got["after"]


def test_a_warm_up_longer_than_the_link_timeout_does_not_trip_the_first_run(
    server_factory: Callable[..., Server], tmp_path: Path
) -> None:
    """A fresh install compiles the run path (seconds on a loaded machine): done at the
    first START, that kept the worker from polling, the START timed out (504) and the
    simulated rig looked like a stale link (``link_lost`` at arming; a CI dry run). The
    server's numba cache is this machine's without the cycle analyzer's kernel, so its
    warm-up really compiles that (seconds); the rest starts as fast as ever."""
    src = Path(os.environ["NUMBA_CACHE_DIR"])
    cache = tmp_path / "numba"
    shutil.copytree(
        src,
        cache,
        ignore=lambda d, names: [n for n in names if n.startswith("cycle_kernel.analyse")],
    )
    srv = server_factory("--speed", "5", env={"NUMBA_CACHE_DIR": str(cache)})
    spec = {"controller": "dac", "frequency_hz": 50, "amplitude_um": 200, "duration_s": 1.0}
    with srv.op() as c:
        r = c.post("/api/rig/start", json=spec)
        assert r.status_code == 200, r.text
        run_id = r.json()["run"]["run_id"]
        state = wait_for(
            lambda: (
                (s := c.get("/api/rig").json()["state"])["state"]
                in ("completed", "tripped", "failed")
                and s
            ),
            timeout=120,
        )
        run = c.get(f"/api/runs/{run_id}").json()
    took = [float(m) for m in TOOK.findall(srv.log())]
    assert len(took) == 1
    timeout_s = InterlockLimits().link_timeout_s
    assert took[0] > timeout_s, f"the warm-up took {took[0]} s: nothing was tested"
    assert state["state"] == "completed", state
    assert run["outcome"] == "completed" and run["reason"] == "duration_reached", run


FREEZE_SCRIPT = r"""
import gc, json
from server.devices.sim.simulated_rig import SimulatedRig
from server.runs.manager import RigService
before = gc.get_freeze_count()
svc = RigService(SimulatedRig(speed=None), lambda m: None, rig_id="sim-1")
svc.start_worker()
first = gc.get_freeze_count()
second = RigService(SimulatedRig(speed=None), lambda m: None, rig_id="sim-2")
second.start_worker()
print(json.dumps({"before": before, "first": first, "again": gc.get_freeze_count()}))
second.shutdown()
svc.shutdown()
"""


def test_the_start_up_heap_is_frozen_once_before_the_rig_is_connected() -> None:
    """After the worker starts, what start-up loaded is out of the garbage collector's walks
    (a full collection of it held the GIL 60-100 ms, bench/gc_pause.py); a second service
    in the process freezes nothing more."""
    out = subprocess.run(
        [sys.executable, "-c", FREEZE_SCRIPT], cwd=ROOT, capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr[-2000:]
    counts = json.loads(out.stdout.strip().splitlines()[-1])
    assert counts["before"] == 0 and counts["first"] > 50_000, counts
    assert counts["again"] == counts["first"], counts
