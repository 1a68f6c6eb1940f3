"""The test queue: add (spec or recipe, single or batch), list, reorder, remove, pause, confirm."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, FastAPI, HTTPException, Query, Request, status
from pydantic import BaseModel, Field, ValidationError

from server.api.deps import Operator, StateDep, Viewer
from server.api.routes.rig import _audit, _who
from server.scheduling.plan import QueueRequest, UnknownRecipe, expand
from server.scheduling.queue import Queue, QueueError

router = APIRouter(prefix="/api/queue", tags=["queue"])


def _queue(st: StateDep) -> Queue:
    q = st.extras.get("queue")
    if q is None:
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, "the queue is not available")
    assert isinstance(q, Queue)
    return q


class Reorder(BaseModel):
    ids: list[str] = Field(min_length=0, max_length=10000)


@router.get("", summary="The queue: items in order (and the newest finished ones), paused flag")
async def get_queue(
    st: StateDep, _: Viewer, finished: Annotated[int, Query(ge=0, le=10000)] = 50
) -> dict[str, Any]:
    return _queue(st).snapshot(finished=finished)


@router.post("", summary="Queue one test or a batch (a list); each a spec or a recipe")
async def add(
    body: QueueRequest | list[QueueRequest], request: Request, st: StateDep, p: Operator
) -> dict[str, Any]:
    reqs = body if isinstance(body, list) else [body]
    specs = []
    for n, req in enumerate(reqs):
        try:
            specs.extend(expand(req))
        except UnknownRecipe as exc:
            raise HTTPException(
                status.HTTP_422_UNPROCESSABLE_ENTITY,
                [{"loc": ["body", n, "recipe"], "msg": f"unknown recipe {exc.args[0]!r}"}],
            ) from exc
        except (ValueError, ValidationError) as exc:
            raise HTTPException(
                status.HTTP_422_UNPROCESSABLE_ENTITY,
                [{"loc": ["body", n], "msg": str(exc)}],
            ) from exc
    who = _who(p, request)
    items = _queue(st).add(specs, by=who)
    _audit(st, "queue_add", who, items=[i.id for i in items])
    return {"added": [i.model_dump(mode="json") for i in items], **_queue(st).snapshot()}


@router.post("/reorder", summary="Put the waiting items in this order")
async def reorder(body: Reorder, request: Request, st: StateDep, p: Operator) -> dict[str, Any]:
    try:
        _queue(st).reorder(body.ids)
    except QueueError as exc:
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_ENTITY, str(exc)) from exc
    _audit(st, "queue_reorder", _who(p, request), ids=body.ids)
    return _queue(st).snapshot()


@router.delete("/{item_id}", summary="Remove a waiting item")
async def remove(item_id: str, request: Request, st: StateDep, p: Operator) -> dict[str, Any]:
    try:
        _queue(st).remove(item_id)
    except KeyError as exc:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no queue item {item_id}") from exc
    except QueueError as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, str(exc)) from exc
    _audit(st, "queue_remove", _who(p, request), item=item_id)
    return _queue(st).snapshot()


@router.post("/{item_id}/confirm", summary="Specimens mounted: let this item start")
async def confirm(item_id: str, request: Request, st: StateDep, p: Operator) -> dict[str, Any]:
    who = _who(p, request)
    try:
        _queue(st).confirm(item_id, by=who)
    except KeyError as exc:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no queue item {item_id}") from exc
    except QueueError as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, str(exc)) from exc
    _audit(st, "queue_confirm", who, item=item_id)
    return _queue(st).snapshot()


@router.post("/pause", summary="Pause the queue (the running test goes on)")
async def pause(request: Request, st: StateDep, p: Operator) -> dict[str, Any]:
    _queue(st).set_paused(True)
    _audit(st, "queue_pause", _who(p, request))
    return _queue(st).snapshot()


@router.post("/resume", summary="Resume the queue")
async def resume(request: Request, st: StateDep, p: Operator) -> dict[str, Any]:
    _queue(st).set_paused(False)
    _audit(st, "queue_resume", _who(p, request))
    return _queue(st).snapshot()


def include(app: FastAPI) -> None:
    app.include_router(router)
