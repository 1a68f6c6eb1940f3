"""One closed-loop test on the simulated rig from standstill: the engine of ``hfrr simulate``.

Composes a controller, the plant and the kernel; returns the samples and the figures.
SI inside; the summary at the edge carries units in its names (``amplitude_um``).
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TypedDict

import numpy as np

from server.controllers.base import make_controller
from server.controllers.gains import validate_gains
from server.devices.sim.kernel import (
    OUT_AMP,
    OUT_DC,
    OUT_FCONTACT,
    OUT_FF,
    OUT_I,
    OUT_T,
    OUT_U,
    OUT_X,
    OUT_XM,
)
from server.devices.sim.simulator import TRIP_REASONS, Block, Simulation
from server.metrics import run_figures
from server.offline.spec import SimulationSpec

__all__ = [
    "TRIP_REASONS",
    "SimulationResult",
    "SimulationSpec",
    "SimulationSummary",
    "build_simulation",
    "run_simulation",
]


class SimulationSummary(TypedDict):
    """The ``hfrr simulate --json`` object (units in the names; None = not measurable)."""

    controller: str
    gains: dict[str, float]
    frequency_hz: float
    target_amplitude_um: float
    normal_force_n: float
    duration_s: float
    simulated_s: float
    samples: int
    tripped: bool
    trip_reason: str | None
    amplitude_um: float | None
    rel_amplitude_error: float | None
    rel_offset: float | None
    thd: float | None
    t_converge_s: float | None
    max_abs_voltage_v: float | None
    max_abs_position_um: float | None


@dataclass
class SimulationResult:
    """Samples of the whole run and the figures of :func:`server.metrics.run_figures`."""

    spec: SimulationSpec
    block: Block
    summary: SimulationSummary


def build_simulation(spec: SimulationSpec) -> Simulation:
    """Controller + plant for ``spec``, at rest, ready to run."""
    gains = validate_gains(spec.controller, spec.gains, spec.voltage_amplitude_v)
    ctrl = make_controller(
        spec.controller,
        gains,
        frequency_hz=spec.frequency_hz,
        amplitude_m=spec.amplitude_um * 1e-6,
        ramp_s=spec.ramp_s,
        bus_voltage_v=spec.rig.bus_voltage_v,
        period_s=spec.rig.control_period_s,
        window=spec.window,
        antiwindup=spec.antiwindup,
    )
    return Simulation(
        ctrl,
        plant=spec.plant,
        rig=spec.rig,
        split=spec.split,
        x_limit_m=spec.travel_limit_um * 1e-6 if spec.travel_limit_um else math.inf,
        normal_force_n=spec.normal_force_n,
        scenario=spec.scenario,
        noise=spec.noise,
    )


def run_simulation(spec: SimulationSpec, block_size: int = 10_000) -> SimulationResult:
    """Run ``spec`` from standstill for its duration and compute its figures."""
    sim = build_simulation(spec)
    block = sim.run_for(spec.duration_s, block=block_size)
    return SimulationResult(spec=spec, block=block, summary=summarise(spec, block))


def summarise(spec: SimulationSpec, block: Block) -> SimulationSummary:
    """The ``hfrr simulate --json`` object (units in the names)."""
    d = block.data
    period_s = spec.rig.control_period_s
    amplitude_um = rel_error = rel_offset = thd = t_converge_s = None
    peak_v = _finite(float(np.max(np.abs(d[OUT_U]))) if block.n else 0.0)
    if block.n * period_s >= max(0.1, 2.0 / spec.frequency_hz):
        window_s = min(0.5, 0.5 * block.n * period_s)
        target_m = spec.amplitude_um * 1e-6
        fig = run_figures(d[OUT_T], d[OUT_XM], d[OUT_U], spec.frequency_hz, target_m, window_s)
        amplitude_um = _finite(fig.amplitude_m * 1e6)
        rel_error, rel_offset, thd = (
            _finite(fig.rel_amplitude_error),
            _finite(fig.rel_offset),
            _finite(fig.thd),
        )
        t_converge_s, peak_v = fig.t_converge_s, _finite(fig.max_abs_voltage_v)
    return {
        "controller": spec.controller.value,
        "gains": dict(spec.gains),
        "frequency_hz": spec.frequency_hz,
        "target_amplitude_um": spec.amplitude_um,
        "normal_force_n": spec.normal_force_n,
        "duration_s": spec.duration_s,
        "simulated_s": float(block.n * period_s),
        "samples": block.n,
        "tripped": block.trip_reason is not None,
        "trip_reason": block.trip_reason,
        "amplitude_um": amplitude_um,
        "rel_amplitude_error": rel_error,
        "rel_offset": rel_offset,
        "thd": thd,
        "t_converge_s": t_converge_s,
        "max_abs_voltage_v": peak_v,
        "max_abs_position_um": (_finite(float(np.max(np.abs(d[OUT_X]))) * 1e6) if block.n else 0.0),
    }


def _finite(value: float) -> float | None:
    return value if math.isfinite(value) else None


CSV_COLUMNS = (
    ("t_s", OUT_T, 1.0),
    ("position_um", OUT_X, 1e6),
    ("measured_position_um", OUT_XM, 1e6),
    ("voltage_v", OUT_U, 1.0),
    ("current_a", OUT_I, 1.0),
    ("friction_n", OUT_FF, 1.0),
    ("contact_friction_n", OUT_FCONTACT, 1.0),
    ("amplitude_estimate_um", OUT_AMP, 1e6),
    ("offset_estimate_um", OUT_DC, 1e6),
)


def write_csv(result: SimulationResult, path: Path) -> None:
    """Write every sample as CSV with units in the column names and a ``#`` header."""
    d = result.block.data
    with path.open("w", newline="") as fh:
        fh.write(f"# hfrr simulate: {result.spec.model_dump_json(exclude={'plant', 'rig'})}\n")
        w = csv.writer(fh)
        w.writerow([name for name, _, _ in CSV_COLUMNS] + ["friction_sensor_n", "normal_force_n"])
        cols = [d[row] * scale for _, row, scale in CSV_COLUMNS]
        cols += [result.block.friction_sensor_n, result.block.normal_force_sensor_n]
        w.writerows(np.column_stack(cols).tolist())
