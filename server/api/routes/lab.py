"""The lab: every rig's status, verification control charts, calibration records, and the
calibration policy at a standard start. Handlers are plain ``def`` (database work in the
threadpool, never on the event loop)."""

from __future__ import annotations

import asyncio
import time
from typing import Annotated

from fastapi import APIRouter, HTTPException, Query, Request, status
from fastapi.responses import FileResponse, Response
from pydantic import BaseModel, Field

from server.api.deps import RunLogDep, StateDep, Viewer, Who
from server.api.web import PAGE_HEADERS, WEB_DIR
from server.lab import calibration, verification
from server.lab.certificate import calibration_certificate, verification_record
from server.lab.gate import StartRefused, rig_problems
from server.lab.reference import UnknownReference
from server.lab.service import LabService
from server.lab.status import STALE_S, LabRig, read_lab
from server.spec import TestSpec

router = APIRouter(prefix="/api/lab", tags=["lab"])
pages = APIRouter(include_in_schema=False)

RigQuery = Annotated[
    str | None, Query(pattern=r"^[A-Za-z0-9_.-]{1,40}$", description="rig id; default this rig")
]
PDF_RESPONSE: dict[int | str, dict[str, object]] = {
    200: {"content": {"application/pdf": {}}, "description": "PDF document"}
}


def get_lab(request: Request) -> LabService:
    lab: LabService | None = getattr(request.app.state, "lab", None)
    if lab is None:
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, "no run log: no lab view")
    return lab


async def start_warnings(request: Request, spec: TestSpec) -> list[str]:
    """The calibration policy before ``POST /api/rig/start``: 409 on refuse, else warnings."""
    lab: LabService | None = getattr(request.app.state, "lab", None)
    if lab is None:
        return []
    try:
        return await asyncio.to_thread(lab.check_start, spec)
    except StartRefused as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, str(exc)) from exc


def started(request: Request, run_id: str | None, warnings: list[str], by: str) -> None:
    """After a start the policy let through with warnings: event and websocket message."""
    lab: LabService | None = getattr(request.app.state, "lab", None)
    if lab is not None:
        lab.started(run_id, warnings, by)


class LabView(BaseModel):
    """``GET /api/lab``."""

    now: float = Field(description="server time, unix s")
    stale_after_s: float
    transport: str = Field(description="how the statuses travel")
    policy: str = Field(description="HFRR_CALIBRATION_POLICY of this server")
    this_rig: str
    rigs: list[LabRig]


@router.get("", summary="Every rig of the lab: status, last seen, stale, quality problems")
def lab_view(request: Request, st: StateDep, _: Viewer) -> LabView:
    lab = get_lab(request)
    now = time.time()
    rigs = read_lab(lab.engine, now)
    for rig in rigs:
        rig.problems = rig_problems(lab.engine, rig.rig_id, now)
    return LabView(
        now=now,
        stale_after_s=STALE_S,
        transport="shared table lab_status, written every 0.5 s and on each state change; polled",
        policy=lab.policy,
        this_rig=st.settings.rig_id,
        rigs=rigs,
    )


@router.get("/verification", summary="A rig's control chart of its verification runs")
def control_chart(
    request: Request, st: StateDep, _: Viewer, rig: RigQuery = None
) -> verification.ControlChart:
    return verification.control_chart(get_lab(request).engine, rig or st.settings.rig_id)


@router.get(
    "/verification.pdf",
    summary="A rig's verification record as PDF",
    response_class=Response,
    responses=PDF_RESPONSE,
)
def verification_pdf(request: Request, st: StateDep, _: Viewer, rig: RigQuery = None) -> Response:
    rig_id = rig or st.settings.rig_id
    chart = verification.control_chart(get_lab(request).engine, rig_id)
    return _pdf(verification_record(chart), f"verification-{rig_id}.pdf")


class JudgeRequest(BaseModel):
    run_id: str = Field(min_length=1, max_length=100)


@router.post("/verifications", summary="Judge (again) a verification run, e.g. after its scar")
def judge(
    body: JudgeRequest, request: Request, rec: RunLogDep, who: Who
) -> verification.Verification:
    row = rec.db.get_run(body.run_id)
    if row is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no run {body.run_id!r}")
    try:
        v = verification.judge_row(row, by=who)
    except (verification.NotAVerification, UnknownReference) as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, str(exc)) from exc
    verification.store(get_lab(request).engine, v)
    return v


@router.post("/calibrations", summary="Record a calibration (the server judges pass/fail)")
def add_calibration(
    body: calibration.CalibrationInput, request: Request, st: StateDep, who: Who
) -> calibration.CalibrationRecord:
    rec = calibration.build_record(body, st.settings.rig_id, who, time.time())
    calibration.store(get_lab(request).engine, rec)
    return rec


@router.get("/calibrations", summary="Calibration records, newest first")
def calibrations(
    request: Request, _: Viewer, rig: RigQuery = None
) -> list[calibration.CalibrationRecord]:
    return calibration.list_calibrations(get_lab(request).engine, rig)


def _record(request: Request, cal_id: str) -> calibration.CalibrationRecord:
    rec = calibration.get_calibration(get_lab(request).engine, cal_id)
    if rec is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no calibration {cal_id!r}")
    return rec


@router.get("/calibrations/{cal_id}", summary="One calibration record")
def one_calibration(cal_id: str, request: Request, _: Viewer) -> calibration.CalibrationRecord:
    return _record(request, cal_id)


@router.get(
    "/calibrations/{cal_id}/certificate.pdf",
    summary="The calibration certificate as PDF",
    response_class=Response,
    responses=PDF_RESPONSE,
)
def certificate(cal_id: str, request: Request, _: Viewer) -> Response:
    rec = _record(request, cal_id)
    return _pdf(calibration_certificate(rec), f"calibration-{rec.id}.pdf")


def _pdf(body: bytes, filename: str) -> Response:
    return Response(
        body,
        media_type="application/pdf",
        headers={"Content-Disposition": f'attachment; filename="{filename}"'},
    )


def page(name: str) -> Response:
    path = WEB_DIR / name
    if not path.is_file():
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"web/{name} is missing")
    return FileResponse(path, media_type="text/html", headers=PAGE_HEADERS)


@pages.get("/lab")
async def lab_page() -> Response:
    return page("lab.html")


@pages.get("/compare")
async def compare_page() -> Response:
    return page("compare.html")
