"""Calibration certificates and the verification record as PDF (server.reports.pdfkit)."""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

from server import __version__
from server.lab.calibration import CalibrationRecord
from server.lab.verification import ControlChart

if TYPE_CHECKING:  # fpdf is imported on the first certificate (0.3 s of the server's start)
    from server.reports.pdfkit import Cell


def _when(t: float) -> str:
    return time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime(t))


def _day(t: float) -> str:
    return time.strftime("%Y-%m-%d", time.gmtime(t))


def calibration_certificate(rec: CalibrationRecord) -> bytes:
    """One calibration's certificate."""
    from server.reports.pdfkit import Cell, PdfDocument

    doc = PdfDocument(
        f"Calibration certificate: {rec.kind}",
        f"rig {rec.rig_id}",
        rec.id,
        [f"hfrr-dashboard {__version__}; issued {_when(time.time())}"],
        author=rec.by,
    )
    doc.key_values(
        [
            ("rig", rec.rig_id),
            ("kind", f"{rec.kind} ({rec.unit})"),
            ("calibrated", _when(rec.at)),
            ("next due", _day(rec.due_at)),
            ("by", rec.by),
            ("reference", rec.reference_instrument or "not stated"),
        ]
    )
    doc.section("Points")
    rows: list[list[Cell | str]] = []
    for p, err, tol in zip(rec.points, rec.errors, rec.tolerances, strict=True):
        ok = abs(err) <= tol
        rows.append(
            [
                f"{p.reference:g}",
                f"{p.measured:g}",
                f"{err:+.4g}",
                f"± {tol:.4g}",
                Cell("pass" if ok else "fail", "good" if ok else "bad"),
            ]
        )
    u = rec.unit
    doc.table(
        [f"reference, {u}", f"measured, {u}", f"error, {u}", f"tolerance, {u}", "verdict"],
        rows,
        [1, 1, 1, 1, 0.8],
    )
    verdict = "PASS" if rec.passed else "FAIL"
    lines = [f"every point within its tolerance: {'yes' if rec.passed else 'no'}"]
    if rec.notes:
        lines.append(rec.notes)
    doc.box(f"Result: {verdict}", lines, "good" if rec.passed else "bad")
    return doc.output()


def verification_record(chart: ControlChart) -> bytes:
    """A rig's verification history with the control-chart flags."""
    from server.reports.pdfkit import Cell, PdfDocument

    doc = PdfDocument(
        "Verification record (reference fluids)",
        f"rig {chart.rig_id}",
        _day(time.time()),
        [f"hfrr-dashboard {__version__}; accepted values: docs/lab.md"],
    )
    doc.section("Reference fluids")
    doc.table(
        ["fluid", "accepted MWSD, µm", "band, µm"],
        [
            [f, f"{r['accepted_um']:.1f}", f"± {r['band_um']:.0f}"]
            for f, r in chart.references.items()
        ],
        [1.5, 1, 1],
    )
    doc.section("Verifications")
    doc.table(
        ["date", "run", "fluid", "MWSD, µm", "source", "z", "verdict"],
        [
            [
                _when(p.at),
                p.run_id,
                p.fluid,
                f"{p.value_um:.1f}",
                p.source,
                f"{p.z:+.2f}",
                Cell("pass" if p.passed else "fail", "good" if p.passed else "bad"),
            ]
            for p in chart.points
        ],
        [1.3, 2.2, 1.2, 0.9, 0.9, 0.6, 0.7],
    )
    lines = [f.message for f in chart.flags] or ["no control-chart rule fired"]
    doc.box("Drift", lines, "warn" if chart.drift else "good")
    return doc.output()
