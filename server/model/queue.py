"""Queue items and their status table.

``queued`` -> (``awaiting_operator`` ->) ``confirmed`` -> ``running`` -> ``done`` (with the
run's outcome, or ``refused`` when the start was refused). A waiting or finished item may be
``removed``. An item found ``running`` at startup (the server died during its run) becomes
``interrupted`` and is never started again by itself.
"""

from __future__ import annotations

import time
from enum import StrEnum
from typing import Literal

from pydantic import BaseModel, Field

from server.model.states import RunState
from server.spec import TestSpec


class QueueStatus(StrEnum):
    QUEUED = "queued"
    AWAITING_OPERATOR = "awaiting_operator"
    CONFIRMED = "confirmed"
    RUNNING = "running"
    DONE = "done"
    REMOVED = "removed"
    INTERRUPTED = "interrupted"


#: Items that wait for their turn, in queue order.
WAITING = frozenset({QueueStatus.QUEUED, QueueStatus.AWAITING_OPERATOR, QueueStatus.CONFIRMED})
#: Items still in the queue (waiting or running).
OPEN = WAITING | {QueueStatus.RUNNING}

QUEUE_TRANSITIONS: dict[QueueStatus, frozenset[QueueStatus]] = {
    QueueStatus.QUEUED: frozenset(
        {QueueStatus.AWAITING_OPERATOR, QueueStatus.CONFIRMED, QueueStatus.REMOVED}
    ),
    QueueStatus.AWAITING_OPERATOR: frozenset({QueueStatus.CONFIRMED, QueueStatus.REMOVED}),
    QueueStatus.CONFIRMED: frozenset({QueueStatus.RUNNING, QueueStatus.DONE, QueueStatus.REMOVED}),
    QueueStatus.RUNNING: frozenset({QueueStatus.DONE, QueueStatus.INTERRUPTED}),
    QueueStatus.DONE: frozenset({QueueStatus.REMOVED}),
    QueueStatus.INTERRUPTED: frozenset({QueueStatus.REMOVED}),
    QueueStatus.REMOVED: frozenset(),
}


class QueueError(ValueError):
    """A queue command that cannot be done (unknown item, wrong status)."""


ItemOutcome = RunState | Literal["refused"]


class QueueItem(BaseModel):
    """One queued test."""

    id: str
    position: float
    spec: TestSpec
    status: QueueStatus = QueueStatus.QUEUED
    run_id: str | None = None
    outcome: ItemOutcome | None = Field(None, description="how its run ended, or refused")
    created_at: float = Field(default_factory=time.time, description="unix s")
    created_by: str | None = None
    confirmed_by: str | None = None
    note: str | None = None
    started_at: float | None = Field(None, description="unix s")
    finished_at: float | None = Field(None, description="unix s")

    def move(self, new: QueueStatus) -> None:
        """Change the status, or raise :class:`QueueError` if the table does not allow it."""
        if new not in QUEUE_TRANSITIONS[self.status]:
            raise QueueError(f"item is {self.status.value}; it cannot become {new.value}")
        self.status = new


class QueueSnapshot(BaseModel):
    """The queue: open items in order, then the most recently finished ones."""

    paused: bool
    auto_confirm: bool
    current: str | None = Field(description="id of the item whose run is going")
    finished_total: int
    items: list[QueueItem]
    revision: int = Field(
        0,
        ge=0,
        description="the queue's change counter: a snapshot with a lower revision is older "
        "(a page drops it when a newer one is shown)",
    )


class QueueAdded(QueueSnapshot):
    """The queue after an add, and the items added."""

    added: list[QueueItem]
