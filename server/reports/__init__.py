"""Test reports (PDF and printable HTML) from plain typed input.

Build a :class:`ReportData` (helpers in :mod:`server.reports.adapt` turn a result record
and a conformance report into its pieces), then :func:`render_pdf` -> bytes or
:func:`render_html` -> str. No I/O, no database, no network.
"""

from typing import TYPE_CHECKING

from server.reports.adapt import conditions_from_conformance, result_from_record
from server.reports.data import (
    ConditionRow,
    ReportData,
    ReportEvent,
    ReportResult,
    ReportVerdict,
    Series,
)
from server.reports.html import render_html

if TYPE_CHECKING:
    from server.reports.pdf import render_pdf

__all__ = [
    "ConditionRow",
    "ReportData",
    "ReportEvent",
    "ReportResult",
    "ReportVerdict",
    "Series",
    "conditions_from_conformance",
    "render_html",
    "render_pdf",
    "result_from_record",
]


def __getattr__(name: str) -> object:
    """``render_pdf`` on first use: fpdf takes 0.3 s to import, which the server's start
    need not wait for."""
    if name == "render_pdf":
        from server.reports.pdf import render_pdf

        return render_pdf
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
