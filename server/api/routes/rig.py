"""The rig: state, run control, presets."""

from __future__ import annotations

import asyncio
import logging
import time
from typing import Any

from fastapi import APIRouter, HTTPException, Request, status

from server.api.deps import Operator, StateDep, Viewer
from server.auth import Principal
from server.devices.rig import RigError
from server.runs.manager import Busy, Latched, StorageError
from server.spec import TestSpec

router = APIRouter(prefix="/api", tags=["rig"])
log = logging.getLogger("hfrr.audit")

COMMAND_TIMEOUT_S = 5.0


def _who(p: Principal, request: Request) -> str:
    host = request.client.host if request.client else "?"
    return f"{p.label}@{host}"


async def _run(st: StateDep, name: str, **args: Any) -> dict[str, Any]:
    fut = st.service.command(name, **args)
    try:
        result: dict[str, Any] = await asyncio.wait_for(asyncio.wrap_future(fut), COMMAND_TIMEOUT_S)
    except Busy as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, str(exc)) from exc
    except Latched as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, str(exc)) from exc
    except StorageError as exc:
        raise HTTPException(
            status.HTTP_507_INSUFFICIENT_STORAGE, f"run log refused: {exc}"
        ) from exc
    except RigError as exc:
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, f"rig refused: {exc}") from exc
    except TimeoutError as exc:
        raise HTTPException(
            status.HTTP_504_GATEWAY_TIMEOUT, "the control worker did not answer"
        ) from exc
    return result


def _audit(st: StateDep, action: str, who: str, **extra: Any) -> None:
    event = {"type": "action", "action": action, "by": who, "at": time.time(), **extra}
    log.info("%s by %s %s", action, who, extra or "")
    st.service.events.append(event)
    st.service.recorder.event(st.service.run, event)


@router.get("/rig", summary="State, current run, latest metrics and health")
async def get_rig(st: StateDep, _: Viewer) -> dict[str, Any]:
    snap = st.service.snapshot()
    snap["clients"] = [
        {"role": c.role, "queued": len(c.entries), "sent": c.sent, "dropped_pages": c.dropped_pages}
        for c in st.hub.clients
    ]
    snap["dropped_pages"] = st.hub.dropped_pages
    return snap


@router.post("/rig/start", summary="Start a test (409 when busy or a trip is latched)")
async def start(spec: TestSpec, request: Request, st: StateDep, p: Operator) -> dict[str, Any]:
    who = _who(p, request)
    _audit(st, "start", who, operator=spec.operator, sample=spec.sample_label)
    return await _run(st, "start", spec=spec, by=who)


@router.post("/rig/stop", summary="Stop the test (ends as 'stopped'); idempotent")
async def stop(request: Request, st: StateDep, p: Operator) -> dict[str, Any]:
    who = _who(p, request)
    _audit(st, "stop", who)
    return await _run(st, "stop", by=who)


@router.post("/rig/abort", summary="Abort now (ends as 'aborted'); idempotent")
async def abort(request: Request, st: StateDep, p: Operator) -> dict[str, Any]:
    who = _who(p, request)
    _audit(st, "abort", who)
    return await _run(st, "abort", by=who)


@router.post("/rig/acknowledge", summary="Clear a latched trip")
async def acknowledge(request: Request, st: StateDep, p: Operator) -> dict[str, Any]:
    who = _who(p, request)
    _audit(st, "acknowledge", who)
    return await _run(st, "acknowledge", by=who)


@router.get("/events", summary="Recent state changes and operator actions")
async def events(st: StateDep, _: Viewer, limit: int = 200) -> list[dict[str, Any]]:
    limit = max(1, min(limit, 1000))
    return list(st.service.events)[-limit:]


@router.get("/spec/schema", summary="JSON schema of TestSpec (drives the UI form)")
async def spec_schema(_: Viewer) -> dict[str, Any]:
    return TestSpec.model_json_schema()


TABLE_III = [(f, a) for f in (30, 40, 50, 60) for a in (100, 150, 200, 250)]


@router.get("/presets", summary="The paper's Table III conditions and Table IV tuning point")
async def presets(_: Viewer) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = [
        {
            "name": "table-iv-tuning",
            "title": "Table IV tuning point: 30 Hz / 100 µm / 6 N",
            "spec": {"frequency_hz": 30.0, "amplitude_um": 100.0, "normal_force_n": 6.0},
        }
    ]
    for f, a in TABLE_III:
        out.append(
            {
                "name": f"table-iii-{f}hz-{a}um",
                "title": f"Table III: {f} Hz / {a} µm / 6 N",
                "spec": {"frequency_hz": float(f), "amplitude_um": float(a), "normal_force_n": 6.0},
            }
        )
    return out
