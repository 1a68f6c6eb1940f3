"""A command for the rig worker and its answer, across threads.

A caller (a route, the queue, ``hfrr batch``) hands a command to the worker
(:meth:`RigService.command`) and waits for the answer with :func:`wait_answer`. A command
the worker has not taken when its caller stops waiting is withdrawn (its future cancelled)
and never runs: a START that was answered "the control worker did not answer" must not
drive the coil later, and a queue item must not start twice. Stop, abort and halt run even
when withdrawn (they only make the rig safer); their answer then goes nowhere. A stop or
abort the worker does not take in time (a worker that hangs while the coil is driven)
switches the coil off directly as well (:func:`wait_stop`).
"""

from __future__ import annotations

import concurrent.futures
import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import TypeVar

from server.model.errors import Unanswered
from server.model.rig import RigSnapshot

log = logging.getLogger("hfrr.worker")

T = TypeVar("T")

#: Commands the worker runs even when their caller has withdrawn them.
SAFE_COMMANDS = frozenset({"stop", "abort", "halt"})


@dataclass
class Command:
    """One request to the worker: its handler's name (``_cmd_<name>``), keyword arguments
    and the future its caller waits on."""

    name: str
    args: dict[str, object]
    future: concurrent.futures.Future[RigSnapshot]

    def take(self) -> bool:
        """Mark the command taken by the worker; False when it was withdrawn and must not
        run (a withdrawn stop, abort or halt still runs)."""
        if self.future.set_running_or_notify_cancel():
            return True
        if self.name in SAFE_COMMANDS:
            log.warning("%s: its caller stopped waiting; run all the same", self.name)
            return True
        log.warning("%s withdrawn by its caller before the worker took it: not run", self.name)
        return False

    def answer(self, result: RigSnapshot) -> None:
        if not self.future.cancelled():
            self.future.set_result(result)

    def fail(self, exc: BaseException) -> None:
        if not self.future.cancelled():
            self.future.set_exception(exc)


def wait_answer(
    fut: concurrent.futures.Future[T], timeout_s: float, worker: str = "the control worker"
) -> T:
    """The worker's answer to a command (its error is raised here), waiting ``timeout_s``.

    When the worker has not taken the command by then (``set_running_or_notify_cancel``) it
    is withdrawn and :class:`Unanswered` raised; when it has, its answer is awaited another
    ``timeout_s`` (handlers are short), then :class:`Unanswered` says it was taken.
    ``worker`` names the thread in the messages (the run log writer takes deletions).
    """
    try:
        return fut.result(timeout_s)
    except TimeoutError:
        if fut.cancel():
            raise Unanswered(
                f"{worker} did not take the command within {timeout_s:g} s; "
                "it was withdrawn and will not run"
            ) from None
    try:
        return fut.result(timeout_s)
    except TimeoutError:
        raise Unanswered(
            f"{worker} took the command but did not finish it within {2 * timeout_s:g} s"
        ) from None


def wait_stop(
    fut: concurrent.futures.Future[RigSnapshot], timeout_s: float, make_safe: Callable[[], None]
) -> RigSnapshot:
    """:func:`wait_answer` for a stop or abort: when the worker does not take it in time, the
    coil is switched off directly (``make_safe``, the rig's own stop) and
    :class:`Unanswered` says so; the worker still runs the command when it comes back."""
    try:
        return wait_answer(fut, timeout_s)
    except Unanswered as exc:
        log.error("the control worker did not answer a stop: the coil is switched off directly")
        make_safe()
        raise Unanswered(f"{exc}; the coil was switched off directly") from None
