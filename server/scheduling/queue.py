"""The test queue: ordered items, persisted by a store, executed one at a time.

The items and their status table are :mod:`server.model.queue`. On real hardware every item
waits in ``awaiting_operator`` until ``confirm`` (new specimens mounted); with the simulated
rig items may confirm themselves.

Every change (add, reorder, remove, confirm, pause or resume, and the runner's start, finish
or "awaiting operator" of an item) increments :attr:`Queue.revision` and hands the new
snapshot to :attr:`Queue.on_change` (the app publishes it as a websocket ``queue`` message).
"""

from __future__ import annotations

import asyncio
import logging
import secrets
import threading
import time
from collections.abc import Callable
from typing import Protocol

from server.model.errors import Busy, Latched, StorageError, Unanswered
from server.model.queue import (
    OPEN,
    WAITING,
    QueueError,
    QueueItem,
    QueueSnapshot,
    QueueStatus,
)
from server.model.states import ACTIVE, RunState
from server.runs.commands import wait_answer
from server.runs.manager import RigService
from server.spec import TestSpec

log = logging.getLogger("hfrr.queue")

__all__ = ["MemoryStore", "Queue", "QueueError", "QueueFull", "QueueItem", "QueueStore"]


class StartGate(Protocol):
    """The calibration policy of every standard start (:class:`server.lab.service.LabService`):
    ``check_start`` gives the warnings or raises (a RuntimeError: the item is refused);
    ``started`` records them for the run that then started."""

    def check_start(self, spec: TestSpec) -> list[str]: ...

    def started(self, run_id: str | None, warnings: list[str], by: str) -> None: ...


class QueueStore(Protocol):
    """Persistence of queue items and the paused flag."""

    def load(self) -> list[QueueItem]: ...

    def save(self, item: QueueItem) -> None: ...

    def save_many(self, items: list[QueueItem]) -> None: ...

    def paused(self) -> bool: ...

    def set_paused(self, paused: bool) -> None: ...


class MemoryStore:
    """A store that forgets everything at exit (tests, ``hfrr batch``)."""

    def __init__(self) -> None:
        self.items: dict[str, QueueItem] = {}
        self._paused = False

    def load(self) -> list[QueueItem]:
        return [i.model_copy() for i in self.items.values()]

    def save(self, item: QueueItem) -> None:
        self.items[item.id] = item.model_copy()

    def save_many(self, items: list[QueueItem]) -> None:
        for item in items:
            self.save(item)

    def paused(self) -> bool:
        return self._paused

    def set_paused(self, paused: bool) -> None:
        self._paused = paused


#: Finished items in the snapshot handed to ``on_change`` (the page shows the last 10).
CHANGE_FINISHED = 10


class QueueFull(QueueError):
    """Adding would put more than ``max_items`` items in the queue's waiting list."""


class Queue:
    """Queue operations (thread-safe; blocking, so callers run them off the event loop) and
    the runner that feeds the rig service. At most ``max_items`` items wait at once."""

    def __init__(
        self,
        store: QueueStore,
        service: RigService,
        *,
        auto_confirm: bool,
        max_items: int = 1000,
    ) -> None:
        self._lock = threading.Lock()
        self.store = store
        self.service = service
        self.auto_confirm = auto_confirm
        self.max_items = max_items
        self.items: dict[str, QueueItem] = {i.id: i for i in store.load()}
        for item in self.items.values():
            if item.status is QueueStatus.RUNNING:
                item.move(QueueStatus.INTERRUPTED)
                item.note = "the server stopped during this item's run; not restarted"
                store.save(item)
        self.current: str | None = None
        #: changes so far (a snapshot carries it, so that an older one can be told apart)
        self.revision = 0
        #: called with the new snapshot after every change, outside the queue's lock
        self.on_change: Callable[[QueueSnapshot], None] | None = None
        #: orders the calls of ``on_change``: snapshots go out in revision order, each once
        self._notify_lock = threading.Lock()
        self._notified = 0
        #: the start gate (set by the app once the lab service exists; None: no gate)
        self.gate: StartGate | None = None

    def _changed(self) -> None:
        """Tell ``on_change`` (a failure there is logged; the change itself stands).

        Changes come from several threads (REST requests, the runner): the snapshot is taken
        and handed on under one lock, and one older than a snapshot already handed on is
        dropped (that newer one holds this change too), so screens never see the queue go
        back to an older revision.
        """
        if self.on_change is None:
            return
        with self._notify_lock:
            snap = self.snapshot(finished=CHANGE_FINISHED)
            if snap.revision <= self._notified:
                return
            self._notified = snap.revision
            try:
                self.on_change(snap)
            except Exception:
                log.exception("queue change notification failed")

    # -- operations ---------------------------------------------------------------------
    def listing(self) -> list[QueueItem]:
        with self._lock:
            return sorted(
                (i for i in self.items.values() if i.status is not QueueStatus.REMOVED),
                key=lambda i: (i.status not in OPEN, i.position),
            )

    def waiting(self) -> list[QueueItem]:
        return [i for i in self.listing() if i.status in WAITING]

    def add(self, specs: list[TestSpec], by: str) -> list[QueueItem]:
        with self._lock:
            waiting = sum(1 for i in self.items.values() if i.status in WAITING)
            if waiting + len(specs) > self.max_items:
                raise QueueFull(
                    f"the queue holds at most {self.max_items} waiting items "
                    f"({waiting} waiting, {len(specs)} asked)"
                )
            top = max((i.position for i in self.items.values()), default=0.0)
            out = [
                QueueItem(id=secrets.token_hex(6), position=top + n, spec=spec, created_by=by)
                for n, spec in enumerate(specs, start=1)
            ]
            self.store.save_many(out)
            self.items.update((i.id, i) for i in out)
            self.revision += 1
        self._changed()
        return out

    def _get(self, item_id: str) -> QueueItem:
        item = self.items.get(item_id)
        if item is None or item.status is QueueStatus.REMOVED:
            raise KeyError(item_id)
        return item

    def remove(self, item_id: str) -> QueueItem:
        with self._lock:
            item = self._get(item_id)
            if item.status is QueueStatus.RUNNING:
                raise QueueError("the item is running; stop the run instead")
            item.move(QueueStatus.REMOVED)
            self.store.save(item)
            self.revision += 1
        self._changed()
        return item

    def reorder(self, ids: list[str]) -> list[QueueItem]:
        """Put the waiting items in the order of ``ids`` (all waiting items, exactly once)."""
        with self._lock:
            waiting = {i.id for i in self.items.values() if i.status in WAITING}
            if set(ids) != waiting or len(ids) != len(waiting):
                raise QueueError("reorder needs every waiting item id exactly once")
            moved = []
            for pos, item_id in enumerate(ids, start=1):
                item = self.items[item_id]
                item.position = float(pos)
                moved.append(item)
            self.store.save_many(moved)
            self.revision += 1
        self._changed()
        return self.listing()

    def confirm(self, item_id: str, by: str) -> QueueItem:
        with self._lock:
            item = self._get(item_id)
            if item.status not in (QueueStatus.AWAITING_OPERATOR, QueueStatus.QUEUED):
                raise QueueError(
                    f"item is {item.status.value}; only waiting items can be confirmed"
                )
            item.move(QueueStatus.CONFIRMED)
            item.confirmed_by = by
            self.store.save(item)
            self.revision += 1
        self._changed()
        return item

    @property
    def paused(self) -> bool:
        return self.store.paused()

    def set_paused(self, paused: bool) -> None:
        with self._lock:
            self.store.set_paused(paused)
            self.revision += 1
        self._changed()

    # -- runner -------------------------------------------------------------------------
    def step(self) -> None:
        """Advance the queue once: finish the current item, start or prepare the next one."""
        with self._lock:
            before = self.revision
            self._finish_current()
            self._start_next()
            changed = self.revision != before
        if changed:
            self._changed()

    def _finish_current(self) -> None:
        """The current item is done once the rig is no longer active (lock held)."""
        svc = self.service
        state = svc.machine.state
        if self.current is None or state in ACTIVE:
            return
        item = self.items[self.current]
        run = svc.run
        item.move(QueueStatus.DONE)
        item.outcome = run.state if run and run.run_id == item.run_id else state
        item.finished_at = time.time()
        self.store.save(item)
        self.current = None
        self.revision += 1

    def _start_next(self) -> None:
        """Start (or, on real hardware, put before the operator) the head item (lock held)."""
        svc = self.service
        state = svc.machine.state
        if self.current is not None or self.paused or state in ACTIVE:
            return
        if state is RunState.TRIPPED:
            return
        waiting = sorted(
            (i for i in self.items.values() if i.status in WAITING), key=lambda i: i.position
        )
        if not waiting:
            return
        head = waiting[0]
        if head.status is QueueStatus.QUEUED:
            if not self.auto_confirm:
                head.move(QueueStatus.AWAITING_OPERATOR)
                self.store.save(head)
                self.revision += 1
                return
            head.move(QueueStatus.CONFIRMED)
            head.confirmed_by = "auto (simulated rig)"
        if head.status is not QueueStatus.CONFIRMED:
            return
        by = f"queue:{head.id}"
        try:  # the gate's StartRefused is a RuntimeError: the item ends refused
            warnings = self.gate.check_start(head.spec) if self.gate else []
            snap = wait_answer(svc.command("start", spec=head.spec, by=by), 10.0)
        except (Busy, Latched):
            return
        except Unanswered as exc:  # withdrawn, nothing started: the item waits for the next go
            log.warning("queue item %s not started: %s", head.id, exc)
            return
        except (StorageError, ValueError, RuntimeError) as exc:
            log.warning("queue item %s refused: %s", head.id, exc)
            head.move(QueueStatus.DONE)
            head.outcome = "refused"
            head.note = str(exc)
            head.finished_at = time.time()  # it ended here: it sorts among the finished
            self.store.save(head)
            self.revision += 1
            return
        head.move(QueueStatus.RUNNING)
        head.started_at = time.time()
        head.run_id = snap.run.run_id if snap.run else None
        if warnings and self.gate is not None:
            head.note = "started with calibration warnings: " + "; ".join(warnings)
            self.gate.started(head.run_id, warnings, by)
        self.store.save(head)
        self.current = head.id
        self.revision += 1

    async def run_forever(self, every_s: float = 0.2) -> None:
        while True:
            try:
                await asyncio.to_thread(self.step)
            except Exception:
                log.exception("queue step failed")
            await asyncio.sleep(every_s)

    def snapshot(self, finished: int = 50) -> QueueSnapshot:
        """Running and waiting items in queue order, then the ``finished`` most recently
        finished ones in the order they finished (the list stays bounded)."""
        revision = self.revision  # read first: the items are at least this new
        items = self.listing()
        open_items = [i for i in items if i.status in OPEN]
        ended = [i for i in items if i.status not in OPEN]
        ended.sort(key=lambda i: (i.finished_at or i.started_at or i.created_at, i.position))
        kept = ended[len(ended) - finished :] if finished else []
        return QueueSnapshot(
            paused=self.paused,
            auto_confirm=self.auto_confirm,
            current=self.current,
            finished_total=len(ended),
            items=open_items + kept,
            revision=revision,
        )
