"""A run's summary: steady figures over its last half second and whole-run statistics.

One set of figure names for the worker, the run log, REST and the websocket: amplitude,
offset and friction as the cycle metrics call them, ``peak_voltage_v`` the largest |coil
voltage| of any cycle (the cycle CSV's column), ``t_converge_s`` the start of the final
stretch within +-1 % of the target.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from pydantic import BaseModel, ConfigDict

from server.model.cycles import CycleMetrics


class RunSummary(BaseModel):
    """Figures of one run (units in the names; each described below, and so in OpenAPI)."""

    model_config = ConfigDict(extra="ignore", use_attribute_docstrings=True)

    cycles: int = 0
    """Cycles analysed over the whole run."""
    samples: int = 0
    """Samples recorded."""
    elapsed_s: float = 0.0
    """Rig time from the first to the last sample, s."""
    amplitude_um: float | None = None
    """Mean amplitude, last 0.5 s, µm."""
    rel_amplitude_error: float | None = None
    """(amplitude - target) / target."""
    offset_um: float | None = None
    """Mean offset, last 0.5 s, µm."""
    thd: float | None = None
    """Mean THD (harmonics 2-4 over 1), last 0.5 s."""
    friction_coefficient: float | None = None
    """Mean mu, last 0.5 s."""
    peak_voltage_v: float | None = None
    """Largest |coil voltage| of any cycle (the cycles' peak_voltage_v), V."""
    t_converge_s: float | None = None
    """Start of the final +-1 % stretch, s."""
    recovered: bool | None = None
    """True for a run that the server found unfinished at start (interrupted)."""
    friction_coefficient_mean: float | None = None
    """Mean mu, whole run."""
    film_pct_mean: float | None = None
    """Mean film %, whole run."""
    fluid_temperature_c_mean: float | None = None
    """Mean fluid temperature from motion start, °C."""
    fluid_temperature_c_min: float | None = None
    """Lowest fluid temperature from motion start, °C."""
    fluid_temperature_c_max: float | None = None
    """Highest fluid temperature from motion start, °C."""
    ambient_temperature_c_start: float | None = None
    """Lab air temperature at motion start (the AVP's first reading), °C."""
    ambient_temperature_c_end: float | None = None
    """Lab air temperature at the test's end (the AVP's second reading), °C."""
    ambient_rh_pct_start: float | None = None
    """Lab relative humidity at motion start (the AVP's first reading), %."""
    ambient_rh_pct_end: float | None = None
    """Lab relative humidity at the test's end (the AVP's second reading), %."""
    heating_time_s: float | None = None
    """Rig time from the test start to motion start (heating), s."""
    simulated_mwsd_um: float | None = None
    """Simulated fluid: predicted mean wear scar diameter, µm."""
    simulated_scar_x_um: float | None = None
    """Simulated: along stroke, µm."""
    simulated_scar_y_um: float | None = None
    """Simulated: across, µm."""


def summarise(
    tail_rows: Sequence[CycleMetrics],
    *,
    n_cycles: int,
    samples: int,
    elapsed_s: float,
    peak_voltage_v: float,
    t_converge_s: float | None,
    last_s: float = 0.5,
) -> RunSummary:
    """The summary from the most recent cycles (``tail_rows``) and the whole-run totals."""
    out = RunSummary(cycles=n_cycles, samples=samples, elapsed_s=round(elapsed_s, 6))
    if not tail_rows:
        return out
    t_end = tail_rows[-1].t_s
    tail = [r for r in tail_rows if r.t_s >= t_end - last_s] or list(tail_rows[-1:])
    target = tail[-1].target_um
    amp = float(np.mean([r.amplitude_um for r in tail]))
    out.amplitude_um = amp
    out.rel_amplitude_error = (amp - target) / target if target > 0 else None
    out.offset_um = float(np.mean([r.offset_um for r in tail]))
    out.thd = float(np.mean([r.thd for r in tail]))
    out.friction_coefficient = float(np.mean([r.friction_coefficient for r in tail]))
    out.peak_voltage_v = peak_voltage_v
    out.t_converge_s = t_converge_s
    return out
