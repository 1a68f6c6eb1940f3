"""Test report of a recorded run: ``GET /api/runs/{id}/report.pdf`` and the printable page
``GET /api/runs/{id}/report`` (A4 print stylesheet), built from the run log with
:mod:`server.reports` (fpdf2 for the PDF, see docs/report.md)."""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from datetime import UTC, datetime
from typing import Any

import numpy as np
from fastapi import APIRouter, HTTPException, Request, status
from fastapi.responses import HTMLResponse, Response
from fastapi.types import DecoratedCallable

from server.api.deps import RunLogDep, Viewer
from server.api.routes.results import builtin_recipe, run_standard_status
from server.model.cycles import CYCLE_FIELDS
from server.recipes import ConformanceReport
from server.reports import (
    ReportData,
    ReportEvent,
    Series,
    conditions_from_conformance,
    render_html,
    result_from_record,
)
from server.reports.digest import raw_digest
from server.reports.words import OUTCOME_WORDS, reason_text
from server.results import ResultRecord
from server.spec import TestSpec
from server.storage.db import RunDatabase
from server.storage.recorder import StorageRecorder

router = APIRouter(prefix="/api/runs", tags=["report"])

#: Cycles read for the plots (the renderers cut each series to 2000 points, min/max kept).
PLOT_CYCLES = 8000


def _when(t: float | None) -> datetime | None:
    return None if t is None else datetime.fromtimestamp(t, UTC)


def _cycle_series(db: RunDatabase, run_id: str) -> dict[str, np.ndarray]:
    """Every k-th stored cycle (at most about :data:`PLOT_CYCLES`), columnar float64."""
    last = db.last_cycle_index(run_id)
    stride = 1 if last is None else max(1, math.ceil((last + 1) / PLOT_CYCLES))
    cols = db.cycle_arrays(run_id, stride=stride)
    out = {n: np.asarray(cols[n], dtype=np.float64) for n in CYCLE_FIELDS if n in cols}
    out["index"] = np.asarray(cols["idx"], dtype=np.float64)
    return out


def _series(cols: dict[str, np.ndarray], name: str, band: tuple[Any, Any] | None) -> Series | None:
    v = cols.get(name)
    if v is None or not np.any(np.isfinite(v)):
        return None
    low, high = band if band else (None, None)
    return Series(cols["t_s"], v, low, high)


def _events(rec: StorageRecorder, run_id: str) -> list[ReportEvent]:
    out = []
    for e in rec.db.events(run_id):
        d = e.model_dump()
        kind = str(d.get("type", ""))
        if kind == "state":
            text = f"{d['previous']} -> {d['state']}"
            if d.get("reason"):
                text += f": {reason_text(d['reason'], d.get('values'))}"
        elif kind == "trip":
            text = reason_text(d.get("reason"), d.get("values"))
        elif kind == "action":
            text = str(d.get("action", "")).replace("_", " ")
        else:
            text = str(d.get("message") or d.get("reason") or kind)
        out.append(ReportEvent(kind=kind, text=text, who=str(d.get("by") or ""), at=_when(e.at)))
    return out


def build_report(rec: StorageRecorder, row: Any, lab_name: str) -> ReportData:
    """The :class:`ReportData` of a recorded run (row of the runs table)."""
    spec = TestSpec.model_validate_json(row.spec_json)
    recipe = builtin_recipe(spec)
    conf = (
        ConformanceReport.model_validate_json(row.conformance_json)
        if row.conformance_json
        else None
    )
    cols = _cycle_series(rec.db, row.id)
    bands: dict[str, tuple[Any, Any]] = {}
    means: dict[str, float] = {}
    for p in conf.parameters if conf else []:
        bands[p.parameter] = (p.lower, p.upper)
        v = cols.get(p.parameter)
        if v is not None and np.any(np.isfinite(v)):
            means[p.parameter] = float(np.nanmean(v))
    result = None
    if row.result_json:
        record = ResultRecord.model_validate(json.loads(row.result_json))
        standard, reason = (record.standard_result, record.reason)
        if not record.entered_at:  # stored before the standard check existed
            standard, reason = run_standard_status(row, spec)
        result = result_from_record(
            record, standard_result=standard, reason=reason, measured_by=record.entered_by
        )
    raw = rec.files.base(row) / row.raw_path if row.raw_path else None
    values = json.loads(row.values_json or "{}")
    return ReportData(
        lab_name=lab_name,
        rig_id=row.rig_id,
        run_id=row.id,
        method_name=recipe.title if recipe else "custom test (no method)",
        method_edition=recipe.edition if recipe else "",
        sample_id=row.sample_label or spec.sample_label,
        operator=row.operator or spec.operator,
        software_version=row.software_version,
        ball_batch=spec.specimen_ball,
        disc_batch=spec.specimen_disc,
        started_at=_when(row.started_at),
        ended_at=_when(row.ended_at),
        duration_s=row.elapsed_s,
        outcome=OUTCOME_WORDS.get(str(row.state), str(row.state)),
        outcome_reason=reason_text(row.reason, values),
        conformance=conf.status if conf else "",
        conformance_notes=tuple(conf.notes) if conf else (),
        conditions=conditions_from_conformance(conf.parameters, means) if conf else (),
        friction_coefficient=_series(cols, "friction_coefficient", None),
        film_pct=_series(cols, "film_pct", None),
        fluid_temperature_c=_series(cols, "fluid_temperature_c", bands.get("fluid_temperature_c")),
        amplitude_um=_series(cols, "amplitude_um", bands.get("amplitude_um")),
        result=result,
        events=tuple(_events(rec, row.id)),
        raw_sha256=raw_digest(raw) if raw is not None else None,
        raw_file_name=raw.name if raw is not None else "",
        notes=spec.notes,
        generated_at=datetime.now(UTC),
    )


def _report_of(request: Request, rec: StorageRecorder, run_id: str) -> ReportData:
    row = rec.db.get_run(run_id)
    if row is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no run {run_id!r}")
    if rec.is_recording(run_id):
        raise HTTPException(status.HTTP_409_CONFLICT, "the run is still going")
    return build_report(rec, row, request.app.state.hfrr.settings.lab_name)


def _report_route(
    path: str, what: str, response_class: type[Response], media_type: str, description: str
) -> Callable[[DecoratedCallable], DecoratedCallable]:
    """A GET route of the test report as ``what``, declared with its media type in OpenAPI."""
    return router.get(
        path,
        summary=f"Test report of a run ({what})",
        response_class=response_class,
        responses={200: {"content": {media_type: {}}, "description": description}},
    )


@_report_route("/{run_id}/report.pdf", "PDF", Response, "application/pdf", "PDF")
def report_pdf(run_id: str, request: Request, rec: RunLogDep, _: Viewer) -> Response:
    from server.reports.pdf import render_pdf  # fpdf on the first PDF, not at the start

    pdf = render_pdf(_report_of(request, rec, run_id))
    return Response(
        pdf,
        media_type="application/pdf",
        headers={"Content-Disposition": f'inline; filename="{run_id}-report.pdf"'},
    )


@_report_route("/{run_id}/report", "printable HTML page", HTMLResponse, "text/html", "HTML page")
def report_html(run_id: str, request: Request, rec: RunLogDep, _: Viewer) -> HTMLResponse:
    return HTMLResponse(render_html(_report_of(request, rec, run_id)))
