"""The report's content as words and table rows, shared by the PDF and the HTML writers.

Everything here is plain text (not yet escaped or made Latin-1); the writers do that.
"""

from __future__ import annotations

from dataclasses import dataclass

from server.reports.data import ConditionRow, ReportData, ReportEvent, ReportResult
from server.reports.text import fmt_num, fmt_time

__all__ = [
    "ResultBox",
    "condition_cells",
    "event_cells",
    "identification",
    "integrity",
    "result_box",
    "verdict_cells",
]

CONDITION_HEADERS = ("Condition", "Set", "Band", "Mean", "Min", "Max", "Status")
VERDICT_HEADERS = ("Specification", "Limit", "Result", "Verdict", "Margin", "Reproducibility")
EVENT_HEADERS = ("Time", "Kind", "Who", "What")

#: Tone of each condition status: a band left is bad, unchecked is a warning.
_STATUS_TONE = {
    "in_band": "good",
    "out_of_band": "bad",
    "not_measured": "warn",
    "no_samples": "warn",
    "no_tolerance": "plain",
}


@dataclass(frozen=True)
class ResultBox:
    """The result block: title, lines, tone ("good"/"bad"/"warn"/"muted"/"plain")."""

    title: str
    lines: tuple[str, ...]
    tone: str


def _duration(seconds: float | None) -> str:
    if seconds is None:
        return "-"
    if seconds < 59.95:
        return f"{max(0.0, seconds):.1f} s"
    minutes, sec = divmod(round(seconds), 60)  # whole seconds first: 4499.6 s is 75 min 0 s
    return f"{minutes} min {sec} s"


def identification(d: ReportData) -> list[tuple[str, str]]:
    """Label/value pairs identifying the test."""
    specimen = {"Ball batch": d.ball_batch or "-", "Disc batch": d.disc_batch or "-"}
    pairs = [
        ("Lab", d.lab_name or "-"),
        ("Rig", d.rig_id or "-"),
        ("Method", d.method_name or "-"),
        ("Edition", d.method_edition or "-"),
        ("Run id", d.run_id),
        ("Sample ID", d.sample_id or "-"),
        *specimen.items(),
        ("Operator", d.operator or "-"),
        ("Duration", _duration(d.duration_s)),
        ("Start", fmt_time(d.started_at)),
        ("End", fmt_time(d.ended_at)),
        ("Outcome", d.outcome or "-"),
        ("Reason", d.outcome_reason or "-"),
    ]
    return pairs + list(d.extra_fields)


def _band(row: ConditionRow, decimals: int) -> str:
    lo, hi = row.band_low, row.band_high
    unit = f" {row.unit}" if row.unit else ""
    if lo is None and hi is None:
        return "-"
    if lo is None:
        return f"<= {fmt_num(hi, decimals)}{unit}"
    if hi is None:
        return f">= {fmt_num(lo, decimals)}{unit}"
    return f"{fmt_num(lo, decimals)} - {fmt_num(hi, decimals)}{unit}"


def _decimals(row: ConditionRow) -> int:
    ref = [abs(v) for v in (row.set_value, row.band_low, row.band_high) if v is not None]
    span = [row.band_high - row.band_low] if row.band_low is not None and row.band_high else []
    scale = min(span + ref) if span + ref else 1.0
    if scale >= 10:
        return 1
    if scale >= 1:
        return 2
    return 3


def condition_cells(row: ConditionRow) -> tuple[tuple[str, str], ...]:
    """(text, tone) per column of :data:`CONDITION_HEADERS`."""
    dec = _decimals(row)
    unit = row.unit

    def num(v: float | None) -> str:
        return fmt_num(v, dec, unit)

    return (
        (row.name, "plain"),
        (num(row.set_value), "plain"),
        (_band(row, dec), "plain"),
        (num(row.measured_mean), "plain"),
        (num(row.measured_min), "plain"),
        (num(row.measured_max), "plain"),
        (row.status_words + (f": {row.note}" if row.note else ""), _STATUS_TONE[row.status]),
    )


def verdict_cells(r: ReportResult) -> list[tuple[tuple[str, str], ...]]:
    """(text, tone) per column of :data:`VERDICT_HEADERS`, one row per specification."""
    basis = "WS1.4" if r.result_basis == "ws1.4" else "MWSD"
    rows: list[tuple[tuple[str, str], ...]] = []
    for v in r.verdicts:
        word = "PASS" if v.passes else "FAIL"
        tone = "good" if v.passes else "bad"
        rep_tone = "plain"
        if v.reproducibility_um is None:
            rep = "R not known: margin not judged"
        elif v.within_reproducibility:
            rep = f"within R = {v.reproducibility_um:.0f} µm: cannot be told from the limit"
            rep_tone = "warn"
        else:
            rep = f"clear of R = {v.reproducibility_um:.0f} µm"
        rows.append(
            (
                (v.spec, "plain"),
                (f"<= {v.limit_um:.0f} µm", "plain"),
                (f"{basis} {v.result_um:.1f} µm", "plain"),
                (word, tone),
                (f"{v.margin_um:+.1f} µm", "plain"),
                (rep, rep_tone),
            )
        )
    return rows


def _measure_lines(r: ReportResult) -> list[str]:
    lines = [
        f"MWSD {r.mwsd_um:.1f} µm (scar x {r.scar_x_um:.1f} µm, y {r.scar_y_um:.1f} µm)",
    ]
    ambient = []
    if r.air_temperature_c is not None:
        ambient.append(f"air {r.air_temperature_c:.1f} °C")
    if r.relative_humidity_pct is not None:
        ambient.append(f"RH {r.relative_humidity_pct:.1f} %")
    avp = f"AVP {r.avp_kpa:.2f} kPa" if r.avp_kpa is not None else "AVP not recorded"
    lines.append(avp + (f" ({', '.join(ambient)})" if ambient else ""))
    if r.ws14_um is not None:
        lines.append(f"WS1.4 {r.ws14_um:.1f} µm (humidity-corrected to 1.4 kPa)")
    else:
        lines.append("WS1.4 not applied by this method")
    if r.measured_by:
        lines.append(f"Scar measured by {r.measured_by}")
    return lines


def result_box(d: ReportData) -> ResultBox:
    """The result block: the scar figures, and either the basis judged or why not."""
    r = d.result
    if r is None:
        return ResultBox("No scar result yet", ("The scar has not been entered.",), "muted")
    lines = _measure_lines(r)
    if not r.standard_result:
        lines.insert(0, f"Reason: {r.reason or 'not given'}")
        lines.append(
            "No verdict against the fuel specifications (EN 590, ASTM D975, Worldwide Fuel "
            "Charter) is given for it."
        )
        return ResultBox("Not a standard result", tuple(lines + list(r.warnings)), "warn")
    basis = "WS1.4" if r.result_basis == "ws1.4" else "MWSD"
    rep = (
        f"method reproducibility R = {r.reproducibility_um:.0f} µm"
        if r.reproducibility_um is not None
        else "method reproducibility not known"
    )
    lines.append(f"Judged on {basis} {r.result_um:.1f} µm; {rep}")
    tone = "good" if r.verdicts and all(v.passes for v in r.verdicts) else "plain"
    if any(v.within_reproducibility for v in r.verdicts):
        tone = "warn"
    title = f"Result: {basis} {r.result_um:.1f} µm"
    return ResultBox(title, tuple(lines + list(r.warnings)), tone)


def _event_time(e: ReportEvent) -> str:
    parts = []
    if e.at is not None:
        parts.append(e.at.strftime("%H:%M:%S"))
    if e.t_s is not None:
        minutes, sec = divmod(max(0.0, e.t_s), 60.0)
        parts.append(f"+{int(minutes)}:{sec:04.1f}")
    return " ".join(parts) or "-"


def event_cells(e: ReportEvent) -> tuple[str, str, str, str]:
    """Texts per column of :data:`EVENT_HEADERS`."""
    return (_event_time(e), e.kind, e.who or "-", e.text)


def integrity(d: ReportData) -> list[tuple[str, str]]:
    """Software, raw data checksum and generation time."""
    return [
        ("Software", d.software_version or "-"),
        ("Raw data file", d.raw_file_name or "-"),
        ("Raw data SHA-256", d.raw_sha256 or "not available"),
        ("Report made", fmt_time(d.generated_at)),
    ]


def footer_lines(d: ReportData) -> tuple[str, str]:
    """The running footer: software and run, then the raw data checksum."""
    sha = d.raw_sha256 or "not available"
    return (f"hfrr-dashboard {d.software_version} · run {d.run_id}", f"raw data SHA-256 {sha}")
