"""Build report pieces from the project's own records (duck-typed on their fields).

* :func:`result_from_record`: a ``server.results.ResultRecord`` (or any object with its
  fields) -> :class:`ReportResult`. Whether it is a standard result must be said, by the
  argument or by a ``standard_result`` field on the record; verdicts are dropped otherwise.
* :func:`conditions_from_conformance`: a ``server.recipes.ConformanceReport`` (its
  ``parameters``) -> :class:`ConditionRow` rows, with the measured means the caller has.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

from server.reports.data import ConditionRow, ReportResult, ReportVerdict

__all__ = ["PARAMETER_NAMES", "conditions_from_conformance", "result_from_record"]

#: Condition names as a person reads them, by recipe parameter.
PARAMETER_NAMES: dict[str, str] = {
    "frequency_hz": "Frequency",
    "amplitude_um": "Amplitude",
    "normal_force_n": "Load",
    "duration_s": "Duration",
    "fluid_temperature_c": "Fluid temperature",
    "fluid_volume_ml": "Fluid volume",
}


def _verdict(v: Any) -> ReportVerdict:
    return ReportVerdict(
        spec=str(v.spec),
        limit_um=float(v.limit_um),
        result_um=float(v.result_um),
        passes=bool(v.passes),
        margin_um=float(v.margin_um),
        reproducibility_um=None if v.reproducibility_um is None else float(v.reproducibility_um),
        within_reproducibility=v.within_reproducibility,
        text=str(getattr(v, "text", "")),
    )


def result_from_record(
    record: Any,
    *,
    standard_result: bool | None = None,
    reason: str | None = None,
    measured_by: str = "",
) -> ReportResult:
    """A :class:`ReportResult` from a ``ResultRecord``-shaped object.

    Raises:
        ValueError: when neither ``standard_result`` nor ``record.standard_result`` says
            whether the run is a standard result.
    """
    standard = standard_result
    if standard is None:
        standard = getattr(record, "standard_result", None)
    if standard is None:
        raise ValueError("say whether the run gives a standard result (standard_result)")
    why = reason if reason is not None else str(getattr(record, "reason", "") or "")
    inputs = record.inputs
    return ReportResult(
        scar_x_um=float(inputs.scar_x_um),
        scar_y_um=float(inputs.scar_y_um),
        mwsd_um=float(record.mwsd_um),
        standard_result=bool(standard),
        avp_kpa=record.avp_kpa,
        ws14_um=record.ws14_um,
        result_basis=record.result_basis,
        air_temperature_c=record.air_temperature_mean_c,
        reason=why,
        relative_humidity_pct=record.relative_humidity_mean_pct,
        reproducibility_um=record.reproducibility_um,
        verdicts=tuple(_verdict(v) for v in record.verdicts) if standard else (),
        warnings=tuple(str(w) for w in getattr(record, "warnings", ())),
        measured_by=measured_by,
    )


def conditions_from_conformance(
    parameters: Iterable[Any],
    measured_means: Mapping[str, float] | None = None,
    names: Mapping[str, str] | None = None,
) -> tuple[ConditionRow, ...]:
    """Condition rows from ``ConformanceReport.parameters`` (``ParameterConformance``-shaped).

    ``measured_means`` holds the measured mean per parameter (unit of the parameter) where
    the caller computed one; ``names`` overrides :data:`PARAMETER_NAMES`.
    """
    means = dict(measured_means or {})
    labels = {**PARAMETER_NAMES, **dict(names or {})}
    rows = []
    for p in parameters:
        rows.append(
            ConditionRow(
                name=labels.get(p.parameter, p.parameter),
                unit=str(p.unit),
                set_value=p.nominal,
                band_low=p.lower,
                band_high=p.upper,
                measured_mean=means.get(p.parameter),
                measured_min=p.observed_min,
                measured_max=p.observed_max,
                status=p.status,
                note=_note(p),
            )
        )
    return tuple(rows)


def _note(p: Any) -> str:
    """Words for a band that was left: share of the time inside and the first excursion."""
    if p.status != "out_of_band":
        return ""
    parts = []
    if p.share_in_band is not None:
        parts.append(f"{100.0 * p.share_in_band:.1f} % of the time in band")
    if p.first_excursion_s is not None:
        parts.append(f"first left at {p.first_excursion_s:.0f} s")
    return "; ".join(parts)
