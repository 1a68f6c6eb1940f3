"""A run's slow channels (bath temperature, heater duty, ambient air): read back and summarised.

The recorder writes them at the rig's slow rate (10 Hz) to ``runs/<run_id>.slow.hfrr``, a raw
file of :mod:`server.storage.rawfile` with the SLOW_COLUMNS (``t_s`` on the fast samples' rig
clock), beside the run's raw sample file and with the same crash-safety (CRC'd chunks, synced
before the database commits). Here: the whole series as float64 columns, and the figures the
run summary takes from it.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path

import numpy as np

from server.devices.rig import SLOW_COLUMNS
from server.model.summary import RunSummary
from server.storage.rawfile import RawFormatError, RawReader

log = logging.getLogger("hfrr.storage")


def read_slow(path: Path) -> dict[str, np.ndarray]:
    """Every good row of a slow file (complete or still being written), float64 columns;
    raises FileNotFoundError or RawFormatError."""
    with RawReader(path) as reader:
        names = [c.name for c in reader.columns]
        parts: dict[str, list[np.ndarray]] = {n: [] for n in names}
        for _info, cols in reader.iter_chunks():
            for n in names:
                parts[n].append(cols[n].astype(np.float64))
    out = {n: np.concatenate(p) if p else np.zeros(0) for n, p in parts.items()}
    for n in SLOW_COLUMNS:  # a column the rig did not send: NaN
        out.setdefault(n, np.full(out["t_s"].shape, np.nan))
    return out


def _start_end(
    t: np.ndarray, a: np.ndarray, t_motion_s: float | None
) -> tuple[float | None, float | None]:
    """The reading at the test's start and its last one: the latest finite reading at or
    before motion start (as the worker's :class:`~server.runs.bath.BathMonitor` keeps it),
    else the first one."""
    ok = np.isfinite(a)
    if not ok.any():
        return None, None
    start = int(np.argmax(ok))
    if t_motion_s is not None and math.isfinite(t_motion_s):
        before = np.flatnonzero(ok & (t <= t_motion_s))
        if before.size:
            start = int(before[-1])
    return float(a[start]), float(a[np.flatnonzero(ok)[-1]])


def slow_summary(cols: dict[str, np.ndarray], t_motion_s: float | None) -> dict[str, float]:
    """RunSummary figures from the slow series: fluid temperature mean/min/max from motion
    start (°C; none before motion starts), ambient air temperature (°C) and RH (%) at motion
    start (the first reading if motion never started) and at the last reading, and the
    heating time (first slow row to motion start, s).
    Figures without data are left out."""
    t = cols["t_s"]
    out: dict[str, float] = {}
    if t.size == 0:
        return out
    if t_motion_s is not None:
        fluid = cols["fluid_temperature_c"][t >= t_motion_s]
        fluid = fluid[np.isfinite(fluid)]
        if fluid.size:
            out["fluid_temperature_c_mean"] = float(np.mean(fluid))
            out["fluid_temperature_c_min"] = float(np.min(fluid))
            out["fluid_temperature_c_max"] = float(np.max(fluid))
        if math.isfinite(t_motion_s):
            out["heating_time_s"] = max(0.0, float(t_motion_s - t[0]))
    for name in ("ambient_temperature_c", "ambient_rh_pct"):
        first, last = _start_end(t, cols[name], t_motion_s)
        if first is not None and last is not None:
            out[f"{name}_start"] = first
            out[f"{name}_end"] = last
    return out


def decimated(
    cols: dict[str, np.ndarray], max_points: int | None
) -> tuple[int, dict[str, np.ndarray]]:
    """(stride, every stride-th row) so that at most ``max_points`` rows remain."""
    n = int(cols["t_s"].size)
    stride = 1
    if max_points is not None and n > max_points:
        stride = math.ceil(n / max_points)
    return stride, {k: v[::stride] for k, v in cols.items()}


def fill_summary(summary: RunSummary, path: Path | None, t_motion_s: float | None) -> None:
    """Set the summary's slow-channel figures it does not have yet (None) from the slow
    file at ``path`` (nothing when there is none)."""
    if path is None or not path.exists():
        return
    try:
        cols = read_slow(path)
    except (OSError, RawFormatError):
        log.exception("slow file %s", path)
        return
    for name, value in slow_summary(cols, t_motion_s).items():
        if name in RunSummary.model_fields and getattr(summary, name, None) is None:
            setattr(summary, name, value)
