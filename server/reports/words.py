"""Run outcomes, trip reasons and state reasons in words, with their values.

The one table a person reads: the report uses :func:`reason_text`; ``web/js/format.js``
(``reasonText``) holds the same templates for the pages.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

__all__ = ["OUTCOME_WORDS", "reason_text"]

#: How a run ended, as a person says it.
OUTCOME_WORDS: dict[str, str] = {
    "completed": "completed",
    "stopped": "stopped by the operator",
    "aborted": "aborted by the operator",
    "tripped": "tripped",
    "failed": "failed",
    "interrupted": "interrupted (server restart)",
}


def _n(values: Mapping[str, Any], key: str, unit: str = "", digits: int = 4) -> str:
    v = values.get(key)
    if not isinstance(v, int | float) or isinstance(v, bool) or not math.isfinite(v):
        return "?"
    text = f"{float(v):.{digits}g}"
    return f"{text} {unit}" if unit else text


def _travel(v: Mapping[str, Any]) -> str:
    pos = v.get("position_um")
    shown = abs(pos) if isinstance(pos, int | float) else pos
    return f"Travel limit: {_n({'p': shown}, 'p', 'µm')} reached, limit {_n(v, 'limit_um', 'µm')}"


def _voltage(v: Mapping[str, Any]) -> str:
    if "voltage_amplitude_v" in v:
        return (
            f"Drive voltage: {_n(v, 'voltage_amplitude_v', 'V')} asked, "
            f"above the {_n(v, 'bus_voltage_v', 'V')} supply"
        )
    return (
        f"Drive voltage at the {_n(v, 'bus_voltage_v', 'V')} supply limit for "
        f"{_n(v, 'at_bus_for_s', 's', 3)}, allowed {_n(v, 'dwell_s', 's', 3)}"
    )


def _link(v: Mapping[str, Any]) -> str:
    if v.get("connected") is False:
        return "Rig link lost: the rig is not connected"
    if "no_samples_for_s" in v:
        return f"Rig link lost: no samples for {_n(v, 'no_samples_for_s', 's', 3)}"
    return f"Rig link lost: last sample {_n(v, 'last_sample_age_s', 's', 3)} old"


_TEMPLATES = {
    "travel": _travel,
    "voltage": _voltage,
    "link_lost": _link,
    "amplitude_band": lambda v: (
        f"Amplitude out of band: {_n(v, 'amplitude_um', 'µm')} against "
        f"{_n(v, 'target_um', 'µm')} ± {_n(v, 'band_pct', '%')} for "
        f"{_n(v, 'outside_for_s', 's', 3)}"
    ),
    "friction_spike": lambda v: (
        f"Friction spike: coefficient {_n(v, 'friction_coefficient', '', 3)}, "
        f"limit {_n(v, 'spike', '', 3)}"
    ),
    "friction_cutoff": lambda v: (
        f"Friction cut-off: coefficient {_n(v, 'friction_coefficient', '', 3)} above "
        f"{_n(v, 'limit', '', 3)} for {_n(v, 'above_for_s', 's', 3)}"
    ),
    "non_finite": lambda v: f"Invalid reading: {v.get('column', '?')} is not a number",
    "temperature_sensor": lambda v: (
        "Temperature sensor fault: no readings"
        if "no_slow_rows_for_s" in v
        else f"Temperature sensor fault: reading {_n(v, 'fluid_temperature_c', '°C')}"
    ),
    "over_temperature": lambda v: (
        f"Over-temperature: fluid at {_n(v, 'fluid_temperature_c', '°C')}, "
        f"limit {_n(v, 'limit_c', '°C')}"
    ),
    "heater_fault": lambda v: (
        f"Heater fault: fluid at {_n(v, 'fluid_temperature_c', '°C')} does not follow the heater"
    ),
    "temperature_band": lambda v: (
        f"Fluid temperature out of band: {_n(v, 'fluid_temperature_c', '°C')} against "
        f"{_n(v, 'setpoint_c', '°C')} ± {_n(v, 'band_c', '°C')}"
    ),
    "duration_reached": lambda v: "Completed: the test ran its full duration",
    "operator_stop": lambda v: "Stopped by the operator",
    "operator_abort": lambda v: "Aborted by the operator",
    "software_error": lambda v: f"Software error: {v.get('error', '')}".rstrip(": "),
    "storage_error": lambda v: f"Storage error: {v.get('error', '')}".rstrip(": "),
    "start_failed": lambda v: f"Start failed: {v.get('error', '')}".rstrip(": "),
    "start": lambda v: "Started",
    "ramp_done": lambda v: "Drive ramp done, running",
    "bath_stable": lambda v: "Bath stable, motion started",
    "in_band": lambda v: "Bath in band, stabilising",
    "left_band": lambda v: "Bath left its band, heating again",
    "acknowledged": lambda v: "Trip acknowledged",
}


def reason_text(reason: str | None, values: Mapping[str, Any] | None = None) -> str:
    """A reason code (``travel``, ``friction_cutoff``, ...) and its values as a sentence."""
    if not reason:
        return ""
    template = _TEMPLATES.get(reason)
    if template is None:
        return reason.replace("_", " ").capitalize()
    return template(dict(values or {}))
