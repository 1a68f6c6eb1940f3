"""What a test report shows: plain typed input, no I/O, no database.

Units are in the field names (``_um``, ``_s``, ``_kpa``, ``_c``, ``_pct``). The caller (the
REST route, later the records and certificates) fills a :class:`ReportData`; the renderers
in :mod:`server.reports.pdf` and :mod:`server.reports.html` only read it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from datetime import datetime
from typing import Literal

import numpy as np
from numpy.typing import NDArray

#: Conformance status of one condition row (the codes of ``server.recipes`` conformance).
ConditionStatus = Literal["in_band", "out_of_band", "not_measured", "no_samples", "no_tolerance"]

#: The words a person reads for each status.
STATUS_WORDS: dict[str, str] = {
    "in_band": "held its band",
    "out_of_band": "left its band",
    "not_measured": "not measured",
    "no_samples": "no samples after settling",
    "no_tolerance": "recorded, no band",
}

#: The words for a run's overall conformance.
CONFORMANCE_WORDS: dict[str, str] = {
    "conforming": "conforms to the method",
    "non_conforming": "does not conform to the method",
    "incomplete": "conformance incomplete (not every band could be checked)",
}


@dataclass(frozen=True)
class Series:
    """A time series to plot: ``t_s`` (s from the start of the test) and ``values``.

    Both are converted to 1-D float64 arrays of the same length; non-finite values are gaps.
    ``band_low``/``band_high`` (unit of the values) are drawn as dashed lines when given.
    """

    t_s: NDArray[np.float64]
    values: NDArray[np.float64]
    band_low: float | None = None
    band_high: float | None = None

    def __post_init__(self) -> None:
        t = np.asarray(self.t_s, dtype=np.float64).reshape(-1)
        v = np.asarray(self.values, dtype=np.float64).reshape(-1)
        if t.shape != v.shape:
            raise ValueError(f"series: {t.size} times but {v.size} values")
        object.__setattr__(self, "t_s", t)
        object.__setattr__(self, "values", v)


@dataclass(frozen=True)
class ConditionRow:
    """One test condition, set and measured: e.g. frequency 50 Hz, band 49-51 Hz."""

    name: str
    unit: str
    set_value: float | None
    band_low: float | None
    band_high: float | None
    measured_mean: float | None
    measured_min: float | None
    measured_max: float | None
    status: ConditionStatus
    note: str = ""

    @property
    def status_words(self) -> str:
        """The status as words."""
        return STATUS_WORDS.get(self.status, self.status)


@dataclass(frozen=True)
class ReportVerdict:
    """The result read against one specification limit (µm), with the reproducibility R."""

    spec: str
    limit_um: float
    result_um: float
    passes: bool
    margin_um: float
    reproducibility_um: float | None
    within_reproducibility: bool | None
    text: str = ""


@dataclass(frozen=True)
class ReportResult:
    """The scar result.

    ``standard_result`` False means the run did not follow a standard method as written:
    the result is shown as "not a standard result" with ``reason``, and ``verdicts`` must be
    empty (no pass/fail is ever printed for it).
    """

    scar_x_um: float
    scar_y_um: float
    mwsd_um: float
    standard_result: bool
    reason: str = ""
    avp_kpa: float | None = None
    ws14_um: float | None = None
    result_basis: Literal["mwsd", "ws1.4"] = "mwsd"
    air_temperature_c: float | None = None
    relative_humidity_pct: float | None = None
    reproducibility_um: float | None = None
    verdicts: tuple[ReportVerdict, ...] = ()
    warnings: tuple[str, ...] = ()
    measured_by: str = ""

    def __post_init__(self) -> None:
        if not self.standard_result and self.verdicts:
            raise ValueError("a result that is not a standard result carries no verdicts")
        object.__setattr__(self, "verdicts", tuple(self.verdicts))
        object.__setattr__(self, "warnings", tuple(self.warnings))

    @property
    def result_um(self) -> float:
        """The value judged: WS1.4 when the method applies it, else MWSD, µm."""
        if self.result_basis == "ws1.4" and self.ws14_um is not None:
            return self.ws14_um
        return self.mwsd_um


@dataclass(frozen=True)
class ReportEvent:
    """Something that happened in the run: a stop, a trip, an acknowledgement, ...

    ``t_s`` is the time since the start of the test (s), ``at`` the wall-clock time; either
    may be missing.
    """

    kind: str
    text: str
    who: str = ""
    t_s: float | None = None
    at: datetime | None = None


@dataclass(frozen=True)
class ReportData:
    """Everything one test report shows."""

    lab_name: str
    rig_id: str
    run_id: str
    method_name: str
    method_edition: str
    sample_id: str
    operator: str
    software_version: str
    ball_batch: str = ""
    disc_batch: str = ""
    started_at: datetime | None = None
    ended_at: datetime | None = None
    duration_s: float | None = None
    outcome: str = ""
    outcome_reason: str = ""
    conformance: str = ""
    conformance_notes: tuple[str, ...] = ()
    conditions: tuple[ConditionRow, ...] = ()
    friction_coefficient: Series | None = None
    film_pct: Series | None = None
    fluid_temperature_c: Series | None = None
    amplitude_um: Series | None = None
    result: ReportResult | None = None
    events: tuple[ReportEvent, ...] = ()
    raw_sha256: str | None = None
    raw_file_name: str = ""
    notes: str = ""
    generated_at: datetime | None = None
    title: str = "HFRR lubricity test report"
    extra_fields: tuple[tuple[str, str], ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        for name in ("conformance_notes", "conditions", "events", "extra_fields"):
            object.__setattr__(self, name, tuple(getattr(self, name)))

    @property
    def conformance_words(self) -> str:
        """The overall conformance as words ("" when not judged)."""
        return CONFORMANCE_WORDS.get(self.conformance, self.conformance)
