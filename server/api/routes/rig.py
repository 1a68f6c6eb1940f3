"""The rig: state, run control, presets."""

from __future__ import annotations

import asyncio

from fastapi import APIRouter, HTTPException, Request, status

from server.api.deps import Operator, ServiceDep, StateDep, Viewer, Who, signed
from server.api.routes.lab import start_warnings, started
from server.devices.rig import RigError
from server.model.errors import Busy, Latched, StorageError, Unanswered
from server.model.events import Action, Event
from server.model.rig import ClientInfo, JsonSchema, Preset, PresetSpec, RigSnapshot
from server.runs.commands import wait_answer, wait_stop
from server.runs.manager import RigService
from server.spec import TestSpec

router = APIRouter(prefix="/api", tags=["rig"])

COMMAND_TIMEOUT_S = 5.0

#: Why a command was refused -> HTTP status and the message's prefix.
_REFUSALS: tuple[tuple[type[Exception], int, str], ...] = (
    (Busy, status.HTTP_409_CONFLICT, ""),
    (Unanswered, status.HTTP_504_GATEWAY_TIMEOUT, ""),
    (Latched, status.HTTP_409_CONFLICT, ""),
    (StorageError, status.HTTP_507_INSUFFICIENT_STORAGE, "run log refused: "),
    (RigError, status.HTTP_503_SERVICE_UNAVAILABLE, "rig refused: "),
)


async def _control(
    svc: RigService, action: Action, who: str, spec: TestSpec | None = None
) -> RigSnapshot:
    """Audit the request (with who), hand it to the worker and wait for its answer (504
    when it does not come; the command is then withdrawn, or the message says it ran)."""
    if spec is None:
        svc.audit(action, who)
        fut = svc.command(action, by=who)
    else:
        svc.audit(action, who, operator=spec.operator, sample=spec.sample_label)
        fut = svc.command(action, spec=spec, by=who)
    try:  # a command the worker did not take in time is withdrawn: it never runs later
        if action in ("stop", "abort"):  # ... and a stop unanswered switches the coil off
            return await asyncio.to_thread(wait_stop, fut, COMMAND_TIMEOUT_S, svc.make_safe)
        return await asyncio.to_thread(wait_answer, fut, COMMAND_TIMEOUT_S)
    except Exception as exc:
        for kind, code, prefix in _REFUSALS:
            if isinstance(exc, kind):
                raise HTTPException(code, f"{prefix}{exc}") from exc
        raise


@router.get("/rig", summary="State, current run, latest metrics and health")
def get_rig(st: StateDep, _: Viewer) -> RigSnapshot:
    snap = st.service.snapshot()
    snap.clients = [
        ClientInfo(role=c.role, queued=len(c.entries), sent=c.sent, dropped_pages=c.dropped_pages)
        for c in list(st.hub.clients)
    ]
    snap.dropped_pages = st.hub.dropped_pages
    return snap


@router.post("/rig/start", summary="Start a test (409 when busy or a trip is latched)")
async def start(
    spec: TestSpec, svc: ServiceDep, who: Who, p: Operator, request: Request
) -> RigSnapshot:
    spec = signed(spec, p)  # the run's operator: the logged-in user unless the spec names one
    warnings = await start_warnings(request, spec)  # calibration policy: 409 on refuse
    snap = await _control(svc, "start", who, spec)
    snap.warnings = warnings or None
    started(request, snap.run.run_id if snap.run else None, warnings, who)
    return snap


@router.post("/rig/stop", summary="Stop the test (ends as 'stopped'); idempotent")
async def stop(svc: ServiceDep, who: Who) -> RigSnapshot:
    return await _control(svc, "stop", who)


@router.post("/rig/abort", summary="Abort now (ends as 'aborted'); idempotent")
async def abort(svc: ServiceDep, who: Who) -> RigSnapshot:
    return await _control(svc, "abort", who)


@router.post("/rig/acknowledge", summary="Clear a latched trip")
async def acknowledge(svc: ServiceDep, who: Who) -> RigSnapshot:
    return await _control(svc, "acknowledge", who)


@router.get("/events", summary="Recent state changes and operator actions")
def events(svc: ServiceDep, _: Viewer, limit: int = 200) -> list[Event]:
    limit = max(1, min(limit, 1000))
    return list(svc.events)[-limit:]


@router.get("/spec/schema", summary="JSON schema of TestSpec (drives the UI form)")
async def spec_schema(_: Viewer) -> JsonSchema:
    return JsonSchema.model_validate(TestSpec.model_json_schema())


TABLE_III = [(f, a) for f in (30, 40, 50, 60) for a in (100, 150, 200, 250)]


@router.get("/presets", summary="The paper's Table III conditions and Table IV tuning point")
async def presets(_: Viewer) -> list[Preset]:
    out = [
        Preset(
            name="table-iv-tuning",
            title="Table IV tuning point: 30 Hz / 100 µm / 6 N",
            spec=PresetSpec(frequency_hz=30.0, amplitude_um=100.0, normal_force_n=6.0),
        )
    ]
    for f, a in TABLE_III:
        out.append(
            Preset(
                name=f"table-iii-{f}hz-{a}um",
                title=f"Table III: {f} Hz / {a} µm / 6 N",
                spec=PresetSpec(frequency_hz=f, amplitude_um=a, normal_force_n=6.0),
            )
        )
    return out
