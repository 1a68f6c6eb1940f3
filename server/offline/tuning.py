"""Tune the controllers once at the paper's Table IV condition (30 Hz / 100 µm / 6 N).

The paper (section IV-B) tunes every controller at Table IV and keeps the gains for the 16
conditions of Table III. Here that is a small, documented grid search with
:func:`server.offline.simulate.run_simulation` from standstill; every grid point keeps its
figures so
the report can show why the winner won.

Criteria (all figures from :func:`figures_of`, steady state = the last 0.5 s of the run):

* **DAC** (eq. (15), Hamming window eq. (18)): minimise the convergence time ``t_converge_s``
  (start of the final stretch inside ±1 % of the target, :func:`server.metrics.convergence_time`)
  subject to |relative amplitude error| < 1e-3, |relative offset| < 1e-3, no bus saturation
  (max |u| < Vbus) and convergence within the run. Ties: smaller |error|.
* **PI** (eq. (13)): minimise |relative amplitude error| subject to max |u| < 0.9 Vbus,
  THD < 5 % and a steady envelope (ripple of the sliding one-period amplitude over the last
  0.5 s < 2 % of the target). The ripple condition is ours: THD counts harmonics 2-4 only, and
  at high kp this plant settles into a limit cycle whose envelope swings by tens of percent
  while THD stays below 5 % (see the grid in docs/validation.md).
* **PR** (eq. (14)): the paper's kp = 10 V/m with a few resonant gains ki; the linear analysis
  (:mod:`server.offline.analysis`) finds no stable positive ki on the friction-free plant, so this
  is a
  sweep, not a tuning. The selected ki (for the Fig. 9 comparison) is the one with the smallest
  final |error| under the PI constraints, if any meets them.

Units: gains in V/m (kp, kpb) and V/(m s) (ki, kib; PR ki in V/m as eq. (14) integrates the
error through s/(s^2 + w0^2)); times in s; voltages in V; errors, offsets, THD, ripple relative.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import TypedDict

import numpy as np

from server.controllers.gains import ControllerKind, DACGains, PIGains, PRGains, Window
from server.devices.sim.kernel import OUT_T, OUT_U, OUT_XM
from server.metrics import sliding_amplitude
from server.offline.simulate import SimulationResult, SimulationSpec, run_simulation

#: Table IV: the tuning condition (frequency Hz, amplitude µm, normal force N).
TABLE_IV_FREQUENCY_HZ = 30.0
TABLE_IV_AMPLITUDE_UM = 100.0
TABLE_IV_NORMAL_FORCE_N = 6.0

#: Length of each tuning run from standstill, s (figures over the last 0.5 s).
TUNING_DURATION_S = 1.5
#: Steady-state window for the figures and the envelope ripple, s.
STEADY_WINDOW_S = 0.5

#: DAC grid (V/m, V/(m s)): amplitude regulator kp x ki, offset compensator (kpb, kib) pairs.
DAC_KP_GRID: tuple[float, ...] = (0.0, 2e3, 5e3, 1e4, 2e4)
DAC_KI_GRID: tuple[float, ...] = (2e5, 3e5, 5e5, 7e5, 1e6, 1.5e6)
DAC_OFFSET_GRID: tuple[tuple[float, float], ...] = ((3e3, 3e4), (1e4, 1e5), (3e4, 3e5))
#: DAC limits: |rel error|, |rel offset| (-); saturation means max |u| >= this share of Vbus.
DAC_MAX_REL_ERROR = 1e-3
DAC_MAX_REL_OFFSET = 1e-3
DAC_SATURATION_SHARE = 0.999

#: PI grid (V/m, V/(m s)).
PI_KP_GRID: tuple[float, ...] = (1e4, 2e4, 2.5e4, 3e4, 3.5e4, 4e4, 5e4, 7e4, 1e5)
PI_KI_GRID: tuple[float, ...] = (1e5, 3e5, 1e6, 1.5e6, 2e6, 3e6)
#: PI limits: max |u| share of Vbus, THD (-), envelope ripple (-).
PI_MAX_VOLTAGE_SHARE = 0.9
PI_MAX_THD = 0.05
PI_MAX_RIPPLE = 0.02

#: PR: the paper's kp (section IV-A), resonant gains swept, run length (s; growth is slow).
PR_KP = 10.0
PR_KI_GRID: tuple[float, ...] = (1e3, 3e3, 1e4, 3e4, 5e4)
PR_DURATION_S = 30.0
#: Times (s) at which the PR envelope is reported.
PR_ENVELOPE_TIMES_S: tuple[float, ...] = (1.0, 2.0, 5.0, 10.0, 15.0, 20.0, 25.0, 30.0)


class GridPointJson(TypedDict):
    """JSON form of :class:`GridPoint`."""

    gains: dict[str, float]
    figures: Figures
    feasible: bool
    violations: list[str]


class TuningConditionJson(TypedDict):
    """The tuning condition: Hz, µm, N."""

    frequency_hz: float
    amplitude_um: float
    normal_force_n: float


#: Table IV as a condition (the tuning runs' spec and each result take it).
TABLE_IV: TuningConditionJson = {
    "frequency_hz": TABLE_IV_FREQUENCY_HZ,
    "amplitude_um": TABLE_IV_AMPLITUDE_UM,
    "normal_force_n": TABLE_IV_NORMAL_FORCE_N,
}


class TuningJson(TypedDict):
    """JSON form of :class:`TuningResult` (the whole grid included)."""

    controller: str
    criterion: str
    condition: TuningConditionJson
    duration_s: float
    tuned: bool
    gains: dict[str, float]
    best: GridPointJson | None
    n_grid: int
    n_feasible: int
    grid: list[GridPointJson]
    wall_time_s: float
    notes: list[str]


class TuningReportJson(TypedDict):
    """JSON form of :class:`TuningReport`."""

    dac: TuningJson
    pi: TuningJson
    pr: TuningJson


class Figures(TypedDict):
    """Figures of one run (JSON as it is). Relative values are fractions of the target
    amplitude."""

    rel_amplitude_error: float | None
    rel_offset: float | None
    thd: float | None
    t_converge_s: float | None
    max_abs_voltage_v: float
    #: (max - min) of the sliding one-period amplitude over the steady window / target, -.
    envelope_ripple: float | None
    tripped: bool


def envelope_ripple(result: SimulationResult, window_s: float = STEADY_WINDOW_S) -> float | None:
    """(max - min) / target of the one-period DFT amplitude over the last ``window_s`` s, -."""
    d = result.block.data
    target = result.spec.amplitude_um * 1e-6
    if target <= 0 or result.block.n < 2:
        return None
    t = d[OUT_T]
    amp = sliding_amplitude(t, d[OUT_XM], result.spec.frequency_hz)
    tail = amp[t >= t[-1] - window_s]
    tail = tail[np.isfinite(tail)]
    if tail.size == 0:
        return None
    return float((tail.max() - tail.min()) / target)


def figures_of(result: SimulationResult) -> Figures:
    """The figures the criteria use, from ``result.summary`` plus the envelope ripple."""
    s = result.summary
    u = result.block.data[OUT_U]
    return Figures(
        rel_amplitude_error=s.get("rel_amplitude_error"),
        rel_offset=s.get("rel_offset"),
        thd=s.get("thd"),
        t_converge_s=s.get("t_converge_s"),
        max_abs_voltage_v=float(np.max(np.abs(u))) if u.size else 0.0,
        envelope_ripple=envelope_ripple(result),
        tripped=bool(s.get("tripped")),
    )


@dataclass(frozen=True)
class GridPoint:
    """One grid point: gains (SI), its figures, and the constraints it violates (if any)."""

    gains: dict[str, float]
    figures: Figures
    violations: tuple[str, ...]

    @property
    def feasible(self) -> bool:
        """True iff no constraint is violated."""
        return not self.violations

    def as_dict(self) -> GridPointJson:
        """JSON-serialisable form."""
        return {
            "gains": dict(self.gains),
            "figures": self.figures.copy(),
            "feasible": self.feasible,
            "violations": list(self.violations),
        }


@dataclass(frozen=True)
class TuningResult:
    """Outcome of one controller's search at Table IV.

    ``gains`` is the selected point's gains, or the model defaults when no point is feasible
    (``best`` is then None and ``tuned`` False).
    """

    controller: str
    criterion: str
    frequency_hz: float
    amplitude_um: float
    normal_force_n: float
    duration_s: float
    gains: dict[str, float]
    best: GridPoint | None
    grid: list[GridPoint]
    wall_time_s: float
    notes: list[str] = field(default_factory=list)

    @property
    def tuned(self) -> bool:
        """True iff some grid point met every constraint."""
        return self.best is not None

    @property
    def n_feasible(self) -> int:
        """Number of grid points that met every constraint."""
        return sum(1 for p in self.grid if p.feasible)

    def as_dict(self) -> TuningJson:
        """JSON-serialisable form (the whole grid included)."""
        return {
            "controller": self.controller,
            "criterion": self.criterion,
            "condition": {
                "frequency_hz": self.frequency_hz,
                "amplitude_um": self.amplitude_um,
                "normal_force_n": self.normal_force_n,
            },
            "duration_s": self.duration_s,
            "tuned": self.tuned,
            "gains": dict(self.gains),
            "best": self.best.as_dict() if self.best else None,
            "n_grid": len(self.grid),
            "n_feasible": self.n_feasible,
            "grid": [p.as_dict() for p in self.grid],
            "wall_time_s": self.wall_time_s,
            "notes": list(self.notes),
        }


def _spec(
    controller: ControllerKind,
    gains: dict[str, float],
    duration_s: float,
    window: Window = "hamming",
) -> SimulationSpec:
    return SimulationSpec(
        controller=controller,
        gains=gains,
        **TABLE_IV,
        duration_s=duration_s,
        window=window,
    )


def _bus_v(spec: SimulationSpec) -> float:
    return float(spec.rig.bus_voltage_v)


def dac_violations(fig: Figures, bus_voltage_v: float) -> tuple[str, ...]:
    """Constraints of the DAC criterion that ``fig`` violates (empty = feasible)."""
    out: list[str] = []
    if fig["tripped"]:
        out.append("tripped")
    e, o = fig["rel_amplitude_error"], fig["rel_offset"]
    if e is None or not abs(e) < DAC_MAX_REL_ERROR:
        out.append(f"|rel error| >= {DAC_MAX_REL_ERROR:g}")
    if o is None or not abs(o) < DAC_MAX_REL_OFFSET:
        out.append(f"|rel offset| >= {DAC_MAX_REL_OFFSET:g}")
    if fig["max_abs_voltage_v"] >= DAC_SATURATION_SHARE * bus_voltage_v:
        out.append("bus saturation")
    if fig["t_converge_s"] is None:
        out.append("not converged")
    return tuple(out)


def pi_violations(fig: Figures, bus_voltage_v: float) -> tuple[str, ...]:
    """Constraints of the PI criterion that ``fig`` violates (empty = feasible)."""
    out: list[str] = []
    if fig["tripped"]:
        out.append("tripped")
    if fig["rel_amplitude_error"] is None:
        out.append("no figures")
    if fig["max_abs_voltage_v"] >= PI_MAX_VOLTAGE_SHARE * bus_voltage_v:
        out.append(f"max |u| >= {PI_MAX_VOLTAGE_SHARE:g} Vbus")
    if fig["thd"] is None or not fig["thd"] < PI_MAX_THD:
        out.append(f"THD >= {PI_MAX_THD:g}")
    if fig["envelope_ripple"] is None or not fig["envelope_ripple"] < PI_MAX_RIPPLE:
        out.append(f"envelope ripple >= {PI_MAX_RIPPLE:g}")
    return tuple(out)


Violations = Callable[[Figures, float], tuple[str, ...]]


def _grid_point(
    controller: ControllerKind,
    gains: dict[str, float],
    duration_s: float,
    violations: Violations,
    window: Window = "hamming",
) -> tuple[GridPoint, SimulationResult]:
    """Run one grid point at Table IV; its figures and the constraints it violates."""
    spec = _spec(controller, gains, duration_s, window)
    res = run_simulation(spec)
    fig = figures_of(res)
    return GridPoint(gains, fig, violations(fig, _bus_v(spec))), res


def _fastest(p: GridPoint) -> tuple[float, float]:
    """DAC order: convergence time (s), then |relative error|."""
    assert p.figures["t_converge_s"] is not None and p.figures["rel_amplitude_error"] is not None
    return (p.figures["t_converge_s"], abs(p.figures["rel_amplitude_error"]))


def _smallest_error(p: GridPoint) -> float:
    """PI and PR order: |relative error|."""
    assert p.figures["rel_amplitude_error"] is not None
    return abs(p.figures["rel_amplitude_error"])


def _select(
    controller: ControllerKind,
    criterion: str,
    grid: list[GridPoint],
    order: Callable[[GridPoint], float | tuple[float, float]],
    default_gains: dict[str, float],
    duration_s: float,
    started_s: float,
    notes: Sequence[str] = (),
) -> TuningResult:
    """The search's result: the feasible point first in ``order``, else ``default_gains``."""
    feasible = [p for p in grid if p.feasible]
    best = min(feasible, key=order) if feasible else None
    return TuningResult(
        controller=controller.value,
        criterion=criterion,
        **TABLE_IV,
        duration_s=duration_s,
        gains=dict(best.gains) if best else default_gains,
        best=best,
        grid=grid,
        wall_time_s=time.perf_counter() - started_s,
        notes=list(notes),
    )


def tune_dac(
    kp_grid: Sequence[float] = DAC_KP_GRID,
    ki_grid: Sequence[float] = DAC_KI_GRID,
    offset_grid: Sequence[tuple[float, float]] = DAC_OFFSET_GRID,
    duration_s: float = TUNING_DURATION_S,
    window: Window = "hamming",
) -> TuningResult:
    """Grid search of the DAC gains at Table IV (criterion in the module docstring)."""
    t0 = time.perf_counter()
    grid = [
        _grid_point(
            ControllerKind.DAC,
            {"kp": float(kp), "ki": float(ki), "kpb": float(kpb), "kib": float(kib)},
            duration_s,
            dac_violations,
            window,
        )[0]
        for (kpb, kib), kp, ki in itertools.product(offset_grid, kp_grid, ki_grid)
    ]
    criterion = (
        f"min t_converge (±1 % band) s.t. |rel error| < {DAC_MAX_REL_ERROR:g}, "
        f"|rel offset| < {DAC_MAX_REL_OFFSET:g}, max |u| < Vbus, converged; "
        f"window {window}"
    )
    return _select(
        ControllerKind.DAC, criterion, grid, _fastest, DACGains().model_dump(), duration_s, t0
    )


def tune_pi(
    kp_grid: Sequence[float] = PI_KP_GRID,
    ki_grid: Sequence[float] = PI_KI_GRID,
    duration_s: float = TUNING_DURATION_S,
) -> TuningResult:
    """Grid search of the PI gains at Table IV (criterion in the module docstring)."""
    t0 = time.perf_counter()
    grid = [
        _grid_point(
            ControllerKind.PI, {"kp": float(kp), "ki": float(ki)}, duration_s, pi_violations
        )[0]
        for kp, ki in itertools.product(kp_grid, ki_grid)
    ]
    criterion = (
        f"min |rel error| s.t. max |u| < {PI_MAX_VOLTAGE_SHARE:g} Vbus, "
        f"THD < {PI_MAX_THD:g}, envelope ripple < {PI_MAX_RIPPLE:g}"
    )
    return _select(
        ControllerKind.PI, criterion, grid, _smallest_error, PIGains().model_dump(), duration_s, t0
    )


def amplitude_at(result: SimulationResult, times_s: Iterable[float]) -> list[float | None]:
    """Sliding one-period amplitude (µm) of the measured position at the given times (s)."""
    d = result.block.data
    t = d[OUT_T]
    amp = sliding_amplitude(t, d[OUT_XM], result.spec.frequency_hz)
    period = result.spec.rig.control_period_s
    out: list[float | None] = []
    for ts in times_s:
        j = round(ts / period) - 1
        if 0 <= j < amp.size and math.isfinite(float(amp[j])):
            out.append(float(amp[j]) * 1e6)
        else:
            out.append(None)
    return out


def sweep_pr(
    ki_grid: Sequence[float] = PR_KI_GRID,
    kp: float = PR_KP,
    duration_s: float = PR_DURATION_S,
) -> TuningResult:
    """PR at Table IV with the paper's kp and several ki: figures and the envelope over time.

    Each grid point's figures are over the last 0.5 s of a ``duration_s`` run; the notes give
    the sliding amplitude at :data:`PR_ENVELOPE_TIMES_S`. The selection uses the PI
    constraints and the smallest final |error|.
    """
    t0 = time.perf_counter()
    grid: list[GridPoint] = []
    notes: list[str] = []
    times = [ts for ts in PR_ENVELOPE_TIMES_S if ts <= duration_s]
    for ki in ki_grid:
        gains = {"kp": float(kp), "ki": float(ki)}
        point, res = _grid_point(ControllerKind.PR, gains, duration_s, pi_violations)
        grid.append(point)
        env = ", ".join(
            f"{ts:g} s: {a:.1f}" if a is not None else f"{ts:g} s: -"
            for ts, a in zip(times, amplitude_at(res, times), strict=True)
        )
        notes.append(f"ki = {ki:g}: amplitude (µm) {env}")
    criterion = (
        f"sweep of ki at kp = {kp:g} (paper); selected: min final |rel error| after "
        f"{duration_s:g} s s.t. the PI constraints"
    )
    default = PRGains(kp=kp).model_dump()
    return _select(
        ControllerKind.PR, criterion, grid, _smallest_error, default, duration_s, t0, notes
    )


@dataclass(frozen=True)
class TuningReport:
    """The three searches at Table IV."""

    dac: TuningResult
    pi: TuningResult
    pr: TuningResult

    def as_dict(self) -> TuningReportJson:
        """JSON-serialisable form."""
        return {"dac": self.dac.as_dict(), "pi": self.pi.as_dict(), "pr": self.pr.as_dict()}


def tune_all(pr_duration_s: float = PR_DURATION_S) -> TuningReport:
    """Run the DAC and PI searches and the PR sweep with the default grids."""
    return TuningReport(dac=tune_dac(), pi=tune_pi(), pr=sweep_pr(duration_s=pr_duration_s))
