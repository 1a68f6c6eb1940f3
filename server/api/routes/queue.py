"""The test queue: add (spec or recipe, single or batch), list, reorder, remove, pause, confirm.

Queue operations do database work; they run in worker threads of their own (one at a time:
the queue's lock serialises them anyway), never on the event loop and never in the thread
pool that the control routes' authentication uses, so a reorder of thousands of items
delays neither ``/healthz`` nor an abort.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Annotated, Any, TypeVar

import anyio.to_thread
from anyio import CapacityLimiter
from fastapi import APIRouter, HTTPException, Query, status
from pydantic import BaseModel, Field, ValidationError

from server.api.deps import Operator, QueueDep, ServiceDep, Viewer, Who, signed
from server.api.errors import excerpt
from server.model.queue import QueueAdded, QueueError, QueueSnapshot
from server.runs.manager import RigService
from server.scheduling.plan import QueueRequest, UnknownRecipe, expand
from server.scheduling.queue import Queue, QueueFull
from server.spec import TestSpec

router = APIRouter(prefix="/api/queue", tags=["queue"])

T = TypeVar("T")
_limiter: CapacityLimiter | None = None


async def _off_loop(fn: Callable[[], T]) -> T:
    """Run ``fn`` in the queue's own worker thread."""
    global _limiter
    if _limiter is None:  # made on the event loop that serves the requests
        _limiter = CapacityLimiter(1)
    return await anyio.to_thread.run_sync(fn, limiter=_limiter)


class Reorder(BaseModel):
    ids: list[str] = Field(min_length=0, max_length=10000)


def _expand(reqs: list[QueueRequest]) -> list[TestSpec]:
    """Every request's TestSpecs; a bad one is a 422 naming its place in the body."""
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
                [{"loc": ["body", n], "msg": str(excerpt(str(exc), 2000))}],
            ) from exc
        except TypeError as exc:  # overrides naming a label or the condition, or not a dict
            raise HTTPException(
                status.HTTP_422_UNPROCESSABLE_ENTITY,
                [{"loc": ["body", n, "overrides"], "msg": f"overrides not usable: {exc}"}],
            ) from exc
    return specs


@router.get("", summary="The queue: items in order (and the newest finished ones), paused flag")
async def get_queue(
    q: QueueDep, _: Viewer, finished: Annotated[int, Query(ge=0, le=10000)] = 50
) -> QueueSnapshot:
    return await _off_loop(lambda: q.snapshot(finished=finished))


@router.post(
    "",
    summary="Queue one test or a batch (a list); each a spec or a recipe",
    responses={409: {"description": "the queue is full (HFRR_MAX_QUEUE_ITEMS)"}},
)
async def add(
    body: QueueRequest | list[QueueRequest], q: QueueDep, svc: ServiceDep, who: Who, p: Operator
) -> QueueAdded:
    specs = [signed(s, p) for s in _expand(body if isinstance(body, list) else [body])]

    def work() -> QueueAdded:
        items = q.add(specs, by=who)
        svc.audit("queue_add", who, items=[i.id for i in items])
        return QueueAdded(added=items, **dict(q.snapshot()))

    try:
        return await _off_loop(work)
    except QueueFull as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, str(exc)) from exc


@router.post("/reorder", summary="Put the waiting items in this order")
async def reorder(body: Reorder, q: QueueDep, svc: ServiceDep, who: Who) -> QueueSnapshot:
    def work() -> QueueSnapshot:
        q.reorder(body.ids)
        svc.audit("queue_reorder", who, ids=body.ids)
        return q.snapshot()

    try:
        return await _off_loop(work)
    except QueueError as exc:
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_ENTITY, str(exc)) from exc


async def _on_item(item_id: str, q: Queue, op: Callable[[], object]) -> QueueSnapshot:
    """Run ``op`` on a queue item off the loop: unknown item -> 404, wrong status -> 409."""

    def work() -> QueueSnapshot:
        op()
        return q.snapshot()

    try:
        return await _off_loop(work)
    except KeyError as exc:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no queue item {item_id}") from exc
    except QueueError as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, str(exc)) from exc


_ITEM: dict[int | str, dict[str, Any]] = {
    404: {"description": "no such item"},
    409: {"description": "wrong status"},
}


@router.delete("/{item_id}", summary="Remove a waiting item", responses=_ITEM)
async def remove(item_id: str, q: QueueDep, svc: ServiceDep, who: Who) -> QueueSnapshot:
    def op() -> None:
        q.remove(item_id)
        svc.audit("queue_remove", who, item=item_id)

    return await _on_item(item_id, q, op)


@router.post(
    "/{item_id}/confirm", summary="Specimens mounted: let this item start", responses=_ITEM
)
async def confirm(item_id: str, q: QueueDep, svc: ServiceDep, who: Who) -> QueueSnapshot:
    def op() -> None:
        q.confirm(item_id, by=who)
        svc.audit("queue_confirm", who, item=item_id)

    return await _on_item(item_id, q, op)


def _set_paused(q: Queue, svc: RigService, who: str, paused: bool) -> QueueSnapshot:
    q.set_paused(paused)
    svc.audit("queue_pause" if paused else "queue_resume", who)
    return q.snapshot()


@router.post("/pause", summary="Pause the queue (the running test goes on)")
async def pause(q: QueueDep, svc: ServiceDep, who: Who) -> QueueSnapshot:
    return await _off_loop(lambda: _set_paused(q, svc, who, True))


@router.post("/resume", summary="Resume the queue")
async def resume(q: QueueDep, svc: ServiceDep, who: Who) -> QueueSnapshot:
    return await _off_loop(lambda: _set_paused(q, svc, who, False))
