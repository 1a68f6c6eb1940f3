"""The run state machine, with its transition table written out.

idle -> starting (soft ramp of the target) -> running -> completed | stopped | aborted |
tripped | failed. ``completed``, ``stopped``, ``aborted`` and ``failed`` rest until the next
start; ``tripped`` is latched until the operator acknowledges it (-> idle). Stop means "end
normally" (outcome ``stopped``), abort "end now" (``aborted``), trip "an interlock ended it".
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any


class RunState(StrEnum):
    IDLE = "idle"
    STARTING = "starting"
    RUNNING = "running"
    COMPLETED = "completed"
    STOPPED = "stopped"
    ABORTED = "aborted"
    TRIPPED = "tripped"
    FAILED = "failed"


ACTIVE = frozenset({RunState.STARTING, RunState.RUNNING})
TERMINAL = frozenset(
    {RunState.COMPLETED, RunState.STOPPED, RunState.ABORTED, RunState.TRIPPED, RunState.FAILED}
)
_ENDINGS = frozenset(
    {RunState.COMPLETED, RunState.STOPPED, RunState.ABORTED, RunState.TRIPPED, RunState.FAILED}
)

TRANSITIONS: dict[RunState, frozenset[RunState]] = {
    RunState.IDLE: frozenset({RunState.STARTING}),
    RunState.STARTING: _ENDINGS | {RunState.RUNNING},
    RunState.RUNNING: _ENDINGS - {RunState.RUNNING},
    RunState.COMPLETED: frozenset({RunState.STARTING}),
    RunState.STOPPED: frozenset({RunState.STARTING}),
    RunState.ABORTED: frozenset({RunState.STARTING}),
    RunState.FAILED: frozenset({RunState.STARTING}),
    RunState.TRIPPED: frozenset({RunState.IDLE}),
}


class IllegalTransition(RuntimeError):
    """A transition the table does not allow."""


@dataclass(frozen=True)
class Transition:
    """One state change: sequence number, wall time, reason and the values behind it."""

    seq: int
    at: float
    previous: RunState
    state: RunState
    run_id: str | None
    reason: str | None = None
    values: dict[str, Any] = field(default_factory=dict)
    by: str | None = None


class StateMachine:
    """Thread-safe holder of the current state; every change gets the next sequence number."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._state = RunState.IDLE
        self._seq = 0
        self._last: Transition | None = None

    @property
    def state(self) -> RunState:
        return self._state

    @property
    def last(self) -> Transition | None:
        return self._last

    def can(self, new: RunState) -> bool:
        return new in TRANSITIONS[self._state]

    def transition(
        self,
        new: RunState,
        *,
        run_id: str | None,
        reason: str | None = None,
        values: dict[str, Any] | None = None,
        by: str | None = None,
    ) -> Transition:
        """Move to ``new`` or raise :class:`IllegalTransition`."""
        with self._lock:
            if new not in TRANSITIONS[self._state]:
                raise IllegalTransition(f"{self._state.value} -> {new.value} is not allowed")
            self._seq += 1
            tr = Transition(
                seq=self._seq,
                at=time.time(),
                previous=self._state,
                state=new,
                run_id=run_id,
                reason=reason,
                values=dict(values or {}),
                by=by,
            )
            self._state = new
            self._last = tr
            return tr
