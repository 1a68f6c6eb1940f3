"""The shapes of ``validation.json``: what the runs produce and the claims and report read.

Plain JSON objects (TypedDicts), so the file is written as built. Units are in the keys;
relative values are fractions of the target amplitude; None = not measurable.
"""

from __future__ import annotations

from typing import Any, Literal, NotRequired, TypedDict

from server.offline.analysis import AnalysisSummary
from server.offline.simulate import SimulationSummary
from server.offline.tuning import Figures, TuningReportJson


class TableRow(Figures):
    """One Table III run: variant, condition, measured amplitude and its figures."""

    variant: str
    controller: str
    window: str | None
    frequency_hz: float
    amplitude_um: float
    normal_force_n: float
    amplitude_measured_um: float | None


class FrictionLinearisation(TypedDict):
    """First-harmonic equivalent friction: N/m, N s/m and the linearised resonance, Hz."""

    k_eq_n_per_m: float
    c_eq_ns_per_m: float
    resonance_hz: float


class PrLinear(TypedDict):
    """Linear motion of the PR resonant pair (1/s per V/m, -, s; None = no growth or beat)."""

    drift_per_unit_ki: float
    re_z: float
    predicted_tau_s: float | None
    predicted_beat_period_s: float | None


class LinEntry(FrictionLinearisation):
    """A condition's friction linearisation and the linear predictions on that plant."""

    frequency_hz: float
    amplitude_um: float
    normal_force_n: float
    pi_linear_error: float
    pi_sensitivity_harmonics_2_4: list[float]
    pr: PrLinear
    pr_friction_free: PrLinear
    pi_simulated_error: float | None


class Trace(TypedDict):
    """Decimated one-period amplitude: times (s) and amplitudes (µm)."""

    t_s: list[float]
    amplitude_um: list[float | None]


class Envelope(TypedDict):
    """Swings of the envelope error: band (-), crossings (s), extremes (%), period, tau (s)."""

    band: float
    crossings_s: list[float]
    extremes_pct: list[float]
    beat_period_s: float | None
    decay_tau_s: float | None


class Fig9Run(TypedDict):
    """A DAC or PI run of Fig. 9."""

    gains: dict[str, float]
    figures: Figures
    summary: SimulationSummary
    trace: Trace
    settle_s: float | None


class PrRun(TypedDict):
    """A PR run from standstill (Fig. 9, Fig. 14)."""

    frequency_hz: float
    gains: dict[str, float]
    figures: Figures
    summary: SimulationSummary
    trace: Trace
    envelope: Envelope


class FreePrRun(PrRun):
    """The PR run on the friction-free plant, with its linear prediction."""

    plant: dict[str, float]
    travel_limit_um: float
    linear: PrLinear


#: The runs of Fig. 9.
Fig9Name = Literal["dac", "pi", "pr", "pr_friction_free"]


class Fig9Runs(TypedDict):
    dac: Fig9Run
    pi: Fig9Run
    pr: PrRun
    pr_friction_free: FreePrRun


class Fig9(TypedDict):
    """Fig. 9: 50 Hz / 200 µm from standstill."""

    frequency_hz: float
    amplitude_um: float
    duration_s: float
    runs: Fig9Runs


class ConditionJson(TypedDict):
    frequency_hz: float
    amplitude_um: float


class TableIII(TypedDict):
    """The Table III runs: conditions, loads (N), run length (s), rows, linearisation."""

    conditions: list[ConditionJson]
    loads_n: list[float]
    duration_s: float
    rows: list[TableRow]
    friction_linearisation: list[LinEntry]


class Meta(TypedDict):
    """How the file was made; the times (s) are added once they are known."""

    command: str
    quick: bool
    machine: str
    timing_s: NotRequired[dict[str, float]]
    wall_time_s: NotRequired[float]
    wall_time_total_s: NotRequired[float]


class ClaimJson(TypedDict):
    """JSON form of :class:`server.offline.validation.claims.Claim`."""

    id: str
    paper: str
    verdict: str
    #: Free-form: each claim quotes its own numbers (units in the keys).
    measured: dict[str, Any]
    why: str


class RunResults(TypedDict):
    """Everything the claims read."""

    meta: Meta
    tuning: TuningReportJson
    table_iii: TableIII
    fig9: Fig9
    fig14: list[PrRun]
    analysis: AnalysisSummary


class ValidationResult(RunResults):
    """The whole of ``validation.json``."""

    claims: list[ClaimJson]
