"""A command the rig worker did not take in time is withdrawn and never runs.

A START whose caller gave up (the REST route's 504, the queue's timeout) used to stay in the
worker's queue: the worker ran it later (the coil driven after the operator was told the
start failed) and then died answering a cancelled future. Real parts: a simulated rig and a
RigService with its worker thread. The one stand-in is the run log's start check, held until
the test lets go, as a slow database or a long compile holds the worker.
"""

from __future__ import annotations

import concurrent.futures
import threading
from collections.abc import Iterator

import pytest

from server.devices.rig import SampleBlock
from server.devices.sim.simulated_rig import SimulatedRig
from server.model.errors import StorageError, Unanswered
from server.model.record import RunRecord
from server.model.rig import RigSnapshot
from server.model.states import ACTIVE, RunState
from server.runs.commands import Command, wait_answer, wait_stop
from server.runs.manager import NullRecorder, RigService
from server.spec import TestSpec
from tests.conftest import wait_for

SPEC = TestSpec(controller="dac", frequency_hz=50, amplitude_um=200, duration_s=60, ramp_s=0.1)


class HeldRecorder(NullRecorder):
    """Records nothing; its first start check waits for ``release`` and then refuses."""

    def __init__(self) -> None:
        self.entered = threading.Event()
        self.release = threading.Event()
        self.checks = 0

    def check_start(self, spec: TestSpec) -> None:
        self.checks += 1
        if self.checks == 1:
            self.entered.set()
            assert self.release.wait(30)
            raise StorageError("run log busy (held by the test)")


@pytest.fixture
def held() -> Iterator[tuple[RigService, SimulatedRig, HeldRecorder]]:
    rig = SimulatedRig(speed=5.0)
    rec = HeldRecorder()
    svc = RigService(rig, lambda m: None, rig_id="t", recorder=rec)
    svc.start_worker()
    yield svc, rig, rec
    rec.release.set()
    svc.shutdown()


def test_a_start_the_worker_did_not_take_in_time_never_runs(
    held: tuple[RigService, SimulatedRig, HeldRecorder],
) -> None:
    svc, rig, rec = held
    first = svc.command("start", spec=SPEC, by="first")
    assert rec.entered.wait(30)  # the worker is inside the first start's check
    late = svc.command("start", spec=SPEC, by="late")
    with pytest.raises(Unanswered, match="withdrawn and will not run"):
        wait_answer(late, 0.2)
    assert late.cancelled()
    rec.release.set()
    with pytest.raises(StorageError):
        wait_answer(first, 30)
    # the worker answers what came after: it has passed the withdrawn start by then
    assert wait_answer(svc.command("acknowledge", by="test"), 30).state.state is RunState.IDLE
    assert svc.worker_alive, svc.worker_error
    assert svc.run is None and svc.machine.state is RunState.IDLE
    assert not rig.health().driving
    assert rec.checks == 1  # the late start never reached the run log
    # and the next start runs
    snap = wait_answer(svc.command("start", spec=SPEC, by="next"), 30)
    assert snap.run is not None and snap.run.spec.duration_s == 60
    wait_for(lambda: rig.health().driving, timeout=20)
    wait_answer(svc.command("stop", by="test"), 30)
    wait_for(lambda: svc.machine.state not in ACTIVE, timeout=20)
    assert svc.machine.state is RunState.STOPPED and not rig.health().driving


def test_stop_abort_and_halt_run_even_when_their_caller_gave_up() -> None:
    taken = {}
    for name in ("stop", "abort", "halt", "start", "acknowledge"):
        fut: concurrent.futures.Future[RigSnapshot] = concurrent.futures.Future()
        assert fut.cancel()
        cmd = Command(name, {}, fut)
        taken[name] = cmd.take()
        cmd.answer(RigSnapshot.model_construct())  # a withdrawn command's answer goes nowhere
        cmd.fail(RuntimeError("nobody waits"))
    assert [name for name, ran in taken.items() if ran] == ["stop", "abort", "halt"]


def test_an_answer_taken_just_in_time_is_waited_for() -> None:
    fut: concurrent.futures.Future[RigSnapshot] = concurrent.futures.Future()
    assert fut.set_running_or_notify_cancel()  # the worker has taken it, not yet answered
    snap = RigSnapshot.model_construct()
    # answered after the first wait (0.5 s), well inside the second (to 1.0 s)
    threading.Timer(0.6, fut.set_result, (snap,)).start()
    assert wait_answer(fut, 0.5) is snap
    slow: concurrent.futures.Future[RigSnapshot] = concurrent.futures.Future()
    assert slow.set_running_or_notify_cancel()
    with pytest.raises(Unanswered, match="took the command but did not finish"):
        wait_answer(slow, 0.05)


class HangingRecorder(NullRecorder):
    """Records nothing; once ``hang`` is set, its next ``samples`` call (the worker's, on a
    block of the run) waits for ``release``: a worker that hangs while the coil is driven."""

    def __init__(self) -> None:
        self.hang = threading.Event()
        self.entered = threading.Event()
        self.release = threading.Event()

    def samples(self, run: RunRecord, block: SampleBlock) -> None:
        if self.hang.is_set() and not self.entered.is_set():
            self.entered.set()
            assert self.release.wait(30)


def test_a_stop_the_hung_worker_does_not_take_switches_the_coil_off_directly() -> None:
    rig = SimulatedRig(speed=5.0)
    rec = HangingRecorder()
    svc = RigService(rig, lambda m: None, rig_id="t", recorder=rec)
    svc.start_worker()
    try:
        wait_answer(svc.command("start", spec=SPEC, by="test"), 30)
        wait_for(lambda: rig.health().driving, timeout=20)
        rec.hang.set()
        assert rec.entered.wait(30)  # the worker hangs with the coil driven
        assert rig.health().driving
        with pytest.raises(Unanswered, match="switched off directly"):
            wait_stop(svc.command("stop", by="test"), 0.2, svc.make_safe)
        assert not rig.health().driving
        rec.release.set()  # the worker comes back and still runs the stop
        wait_for(lambda: svc.machine.state not in ACTIVE, timeout=20)
        assert svc.machine.state is RunState.STOPPED and svc.worker_alive
    finally:
        rec.release.set()
        svc.shutdown()
