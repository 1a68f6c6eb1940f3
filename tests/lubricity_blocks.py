"""SampleBlocks with the issue-12 channels and cycles, for the storage tests (and their crash
child).

A block of ``n`` samples at 10 kHz from sample index ``first`` carries the fast columns (the
contact potential a telegraph of 0 / 15 mV), and one slow row per 1000 samples (10 Hz): a
bath warming towards 60 °C, a heater duty, ambient 22 °C / 45 % drifting slowly.

Run as a script (``python -m tests.lubricity_blocks DATA_DIR``) it records one endless run
into DATA_DIR with the real recorder, printing the flushed sample count after each flush, so
a test can SIGKILL it mid-run.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from server.devices.rig import SAMPLE_COLUMNS, SampleBlock
from server.model.cycles import CycleMetrics
from server.model.record import RunRecord
from server.spec import TestSpec

RATE_HZ = 10_000.0
SLOW_EVERY = 1000  # samples per slow row: 10 Hz


def bath_c(t_s: np.ndarray) -> np.ndarray:
    """The made-up bath temperature at rig time t_s, °C."""
    return 60.0 - 38.0 * np.exp(-t_s / 2.0)


def cycle(i: int, t_s: float, **fields: float) -> CycleMetrics:
    """Cycle ``i`` ending at ``t_s`` (s): 200 µm at 2 N, ``fields`` where the test differs."""
    values = {
        "amplitude_um": 200.0,
        "target_um": 200.0,
        "offset_um": 0.1,
        "thd": 0.01,
        "friction_mean_n": 0.4,
        "friction_coefficient": 0.2,
        "normal_force_n": 2.0,
        "peak_voltage_v": 3.0,
    }
    return CycleMetrics(index=i, t_s=t_s, **{**values, **fields})


def block(first: int, n: int, *, with_slow: bool = True) -> SampleBlock:
    idx = np.arange(first, first + n)
    t = idx / RATE_HZ
    cols = {c: np.sin(idx * 0.01 + k) * 1e-4 for k, c in enumerate(SAMPLE_COLUMNS)}
    cols["t_s"] = t
    cols["normal_force_n"] = np.full(n, 2.0)
    cols["contact_potential_v"] = np.where((idx // 37) % 3 == 0, 0.015, 0.0)
    slow: dict[str, np.ndarray] = {}
    if with_slow:
        s_idx = idx[idx % SLOW_EVERY == 0]
        ts = s_idx / RATE_HZ
        slow = {
            "t_s": ts,
            "fluid_temperature_c": bath_c(ts),
            "heater_duty": np.clip(1.0 - ts / 10.0, 0.0, 1.0),
            "ambient_temperature_c": 22.0 + 0.01 * ts,
            "ambient_rh_pct": 45.0 - 0.02 * ts,
        }
    return SampleBlock(first_index=first, columns=cols, slow=slow)


def run_record(run_id: str, **spec: object) -> RunRecord:
    return RunRecord(run_id=run_id, spec=TestSpec(**spec), started_at=time.time())  # type: ignore[arg-type]


def _child(data_dir: Path) -> None:
    from server.storage.recorder import StorageRecorder

    rec = StorageRecorder(data_dir, rig_id="crash")
    run = run_record("crash-20260101T000000-abcdef", duration_s=3600.0)
    rec.begin(run)
    first = 0
    while True:
        b = block(first, 200)
        first += b.n
        if first >= 20_000 and not np.isfinite(run.t_start_s):
            run.t_start_s = 2.0  # motion starts at rig time 2 s
        run.samples = first
        rec.samples(run, b)
        if first % 10_000 == 0:
            rec.flush()
            print(first, flush=True)
        time.sleep(0.002)


if __name__ == "__main__":
    _child(Path(sys.argv[1]))
