"""Scar results of a run: enter the measurement, get MWSD, AVP, WS1.4 and verdicts."""

from __future__ import annotations

import json
from typing import Any

from fastapi import APIRouter, FastAPI, HTTPException, Request, status
from sqlalchemy import update

from server.api.deps import Operator, StateDep, Viewer
from server.api.routes.rig import _audit, _who
from server.recipes import Recipe, load_builtin_recipes, parse_recipe
from server.results import ScarInput, compute_result
from server.storage import schema
from server.storage.recorder import StorageRecorder

router = APIRouter(prefix="/api/runs", tags=["results"])


def _recorder(st: StateDep) -> StorageRecorder:
    rec = st.extras.get("recorder")
    if not isinstance(rec, StorageRecorder):
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, "the run log is not available")
    return rec


def recipe_for(spec: dict[str, Any]) -> Recipe:
    """The run's recipe; a run without one is judged as a bare MWSD (no correction, no R)."""
    name = spec.get("recipe")
    if name:
        recipe = load_builtin_recipes().get(name)
        if recipe is not None:
            return recipe
    return parse_recipe(
        {
            "name": "custom",
            "title": "custom test (no recipe)",
            "standard": "none",
            "edition": "unspecified",
            "humidity_correction": "none",
            "settle_s": 0.0,
            "conditions": [
                {
                    "frequency_hz": spec.get("frequency_hz", 50.0),
                    "amplitude_um": spec.get("amplitude_um", 200.0),
                    "normal_force_n": max(0.01, spec.get("normal_force_n", 6.0)),
                    "duration_s": max(0.1, spec.get("duration_s", 1.0)),
                }
            ],
        }
    )


@router.post("/{run_id}/result", summary="Enter the scar measurement of a run")
async def put_result(
    run_id: str, scar: ScarInput, request: Request, st: StateDep, p: Operator
) -> dict[str, Any]:
    rec = _recorder(st)
    row = rec.db.get_run(run_id)
    if row is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no run {run_id}")
    if rec.is_recording(run_id):
        raise HTTPException(status.HTTP_409_CONFLICT, "the run is still going")
    result = compute_result(scar, recipe_for(json.loads(row.spec_json)))
    text = result.model_dump_json()
    with rec.db.engine.begin() as conn:
        conn.execute(update(schema.runs).where(schema.runs.c.id == run_id).values(result_json=text))
    who = _who(p, request)
    _audit(st, "result", who, run_id=run_id, result_um=result.result_um)
    out: dict[str, Any] = json.loads(text)
    return out


@router.get("/{run_id}/result", summary="The scar result of a run (404 if none entered)")
async def get_result(run_id: str, st: StateDep, _: Viewer) -> dict[str, Any]:
    rec = _recorder(st)
    row = rec.db.get_run(run_id)
    if row is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no run {run_id}")
    if not row.result_json:
        raise HTTPException(status.HTTP_404_NOT_FOUND, "no result entered for this run")
    out: dict[str, Any] = json.loads(row.result_json)
    return out


def include(app: FastAPI) -> None:
    app.include_router(router)
