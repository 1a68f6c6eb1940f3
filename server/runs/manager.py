"""The control worker: owns the rig, runs one test at a time, checks interlocks on every block.

One thread does everything that touches the rig: it drains the command queue (start, stop,
abort, acknowledge), polls the rig for the next block, checks the interlocks, advances the
state machine, computes per-cycle metrics and hands messages to ``publish`` and records to
the recorder. ``publish`` and the recorder must never block (the server's publish only
schedules a call on the event loop); so nothing on the web side can make this loop wait.
"""

from __future__ import annotations

import concurrent.futures
import logging
import math
import queue
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any, Protocol

import numpy as np
from pydantic import BaseModel

from server.devices.rig import Rig, RigError, RigInfo, SampleBlock
from server.devices.sim.thermal import ThermalParams
from server.devices.sim.tribology import AmbientParams
from server.model.cycles import CycleBatch, CycleMetrics
from server.model.errors import Busy, Latched, StorageError
from server.model.events import (
    Action,
    CentringEvent,
    ControlAction,
    Event,
    LinkEvent,
    StateChange,
    TripEvent,
)
from server.model.messages import Cycles, Health, Page, State, StateInfo, TripMsg
from server.model.record import RunRecord, new_run_id
from server.model.rig import RigSnapshot
from server.model.states import ACTIVE, IllegalTransition, RunState
from server.model.values import Values
from server.runs.bath import BathMonitor
from server.runs.commands import Command
from server.runs.cycles import CycleAnalyzer
from server.runs.interlocks import Interlocks, Trip, link_timeout
from server.runs.pages import contact_column, latest_slow, page_slow, strided
from server.runs.state import StateMachine, Transition
from server.runs.warmup import freeze_heap, warm_up
from server.spec import Checklist, TestSpec

log = logging.getLogger("hfrr.worker")
audit_log = logging.getLogger("hfrr.audit")

PAGE_COLUMNS = ("t_s", "position_um", "voltage_v", "friction_n", "amplitude_um", "target_um")

__all__ = ["Busy", "Latched", "NullRecorder", "RigService", "RunRecorder", "StorageError"]


class RunRecorder(Protocol):
    """Where runs are logged (the run database). Every method must return quickly.

    ``check_start`` runs before a test is started and may raise :class:`StorageError`;
    ``error`` is the run log's last error (None while healthy): a run then ends as failed.
    """

    error: str | None

    def check_start(self, spec: TestSpec) -> None: ...

    def begin(self, run: RunRecord) -> None: ...

    def samples(self, run: RunRecord, block: SampleBlock) -> None: ...

    def cycles(self, run: RunRecord, rows: CycleBatch) -> None: ...

    def event(self, run: RunRecord | None, event: Event) -> None: ...

    def end(self, run: RunRecord) -> None: ...


class NullRecorder:
    """Records nothing (headless tests of the worker)."""

    error: str | None = None

    def check_start(self, spec: TestSpec) -> None:
        return None

    def begin(self, run: RunRecord) -> None:
        return None

    def samples(self, run: RunRecord, block: SampleBlock) -> None:
        return None

    def cycles(self, run: RunRecord, rows: CycleBatch) -> None:
        return None

    def event(self, run: RunRecord | None, event: Event) -> None:
        return None

    def end(self, run: RunRecord) -> None:
        return None


class RigService:
    """Owns a :class:`Rig`; see the module docstring."""

    def __init__(
        self,
        rig: Rig,
        publish: Callable[[BaseModel], None],
        *,
        rig_id: str,
        recorder: RunRecorder | None = None,
        bus_voltage_v: float = 42.0,
        page_interval_s: float = 0.04,
        page_points: int = 100,
        idle_link_timeout_s: float = 2.0,
    ) -> None:
        self.rig = rig
        self.publish = publish
        self.rig_id = rig_id
        self.recorder: RunRecorder = recorder or NullRecorder()
        self.bus_voltage_v = bus_voltage_v
        self.page_interval_s = page_interval_s
        self.page_points = page_points
        self.idle_link_timeout_s = idle_link_timeout_s
        self.machine = StateMachine()
        self.run: RunRecord | None = None
        self.latest: CycleMetrics | None = None
        self.events: deque[Event] = deque(maxlen=1000)
        self.rig_info: RigInfo | None = None
        self.link_ok = False
        self.worker_error: str | None = None
        self._commands: queue.Queue[Command] = queue.Queue()
        self._quit = threading.Event()
        self._thread: threading.Thread | None = None
        self._interlocks: Interlocks | None = None
        self._cycles: CycleAnalyzer | None = None
        self._bath: BathMonitor | None = None
        self._page: list[SampleBlock] = []
        #: the newest slow-channel values (GET /api/rig), None before the rig sent any
        self.latest_slow: dict[str, float | None] | None = None
        self._page_times: list[float] = []
        self._page_wall = 0.0
        self._last_block_wall = time.monotonic()
        self._rig_time_s = 0.0
        self._lock = threading.Lock()

    # -- lifecycle ----------------------------------------------------------------------
    def start_worker(self) -> None:
        """Load the run path's compiled code and freeze the start-up heap
        (:mod:`server.runs.warmup`), connect the rig and start the worker thread. Before the
        rig is connected nothing streams and nobody waits: the server answers requests only
        after this."""
        warm_up(TestSpec(), self.bus_voltage_v)
        freeze_heap()
        self.rig_info = self.rig.connect()
        self.link_ok = True
        self._thread = threading.Thread(target=self._loop, name="hfrr-rig-worker", daemon=True)
        self._thread.start()

    def shutdown(self, timeout_s: float = 5.0) -> None:
        """Coil off, end any run as ``interrupted / server_shutdown``, stop the worker and
        close the rig (SIGTERM, Ctrl-C)."""
        if self.machine.state in ACTIVE:
            try:
                self.command("halt", by="server shutdown").result(timeout_s)
            except Exception:  # the worker may be gone; make the coil safe regardless
                log.exception("halt at shutdown failed")
        self._quit.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
        try:
            self.rig.stop()
        finally:
            self.rig.close()

    @property
    def worker_alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    # -- commands (any thread) ----------------------------------------------------------
    def command(self, name: str, **args: Any) -> concurrent.futures.Future[RigSnapshot]:
        """Queue a command for the worker; the future resolves with its result or error.

        If the worker is dead, stop and abort still make the coil safe directly.
        """
        fut: concurrent.futures.Future[RigSnapshot] = concurrent.futures.Future()
        if not self.worker_alive:
            if name in ("stop", "abort"):
                self.rig.stop()
                fut.set_result(self.snapshot())
            else:
                fut.set_exception(RigError(f"control worker is not running: {self.worker_error}"))
            return fut
        self._commands.put(Command(name, args, fut))
        return fut

    def make_safe(self) -> None:
        """Switch the coil off from the calling thread, past the worker (one that does not
        answer a stop); the rig's stop never raises."""
        self.rig.stop()

    def audit(self, action: Action, by: str, **fields: Any) -> ControlAction:
        """Log an operator's request (with who) in the event list and the run log."""
        event = ControlAction(action=action, by=by, **fields)
        audit_log.info("%s by %s %s", action, by, fields or "")
        self._event(event)
        return event

    def note(self, event: ControlAction) -> None:
        """Add an action another part has logged already (the run log's deletion) to the
        recent events."""
        audit_log.info("%s by %s", event.action, event.by)
        self.events.append(event)

    def health(self) -> Health:
        health = Health.model_validate(self.rig.health(), from_attributes=True)
        health.worker_alive = self.worker_alive
        health.link_ok = self.link_ok
        return health

    def snapshot(self) -> RigSnapshot:
        """State, current run, latest metrics and health, for GET /api/rig."""
        with self._lock:
            run = self.run.info() if self.run else None
            latest = self.latest
        assert self.rig_info is not None, "the rig is not connected"
        return RigSnapshot(
            rig=self.rig_info,
            state=self.state_info(),
            run=run,
            latest=latest,
            health=self.health(),
            slow=self.latest_slow,
        )

    def state_info(self) -> StateInfo:
        tr = self.machine.last
        if tr is None:
            return StateInfo(state=self.machine.state)
        return _state_info(tr)

    # -- worker -------------------------------------------------------------------------
    def _loop(self) -> None:
        try:
            while not self._quit.is_set():
                self._drain_commands()
                if self._quit.is_set():  # halted for shutdown: the run must not go on
                    break
                block = self.rig.poll(0.02)
                now = time.monotonic()
                if block is None:
                    self._on_silence(now - self._last_block_wall)
                    continue
                self._last_block_wall = now
                if not self.link_ok:
                    self.link_ok = True
                self._on_block(block, now)
        except Exception as exc:  # software error: make safe, record, keep stop working
            log.exception("control worker failed")
            self.worker_error = repr(exc)
            try:
                self.rig.stop()
            finally:
                if self.run is not None and self.machine.state in ACTIVE:
                    self._end(RunState.FAILED, reason="software_error", values={"error": repr(exc)})
            for cmd in self._pending_commands():
                cmd.fail(RigError("control worker failed"))

    def _pending_commands(self) -> list[Command]:
        out = []
        while True:
            try:
                out.append(self._commands.get_nowait())
            except queue.Empty:
                return out

    def _drain_commands(self) -> None:
        for cmd in self._pending_commands():
            if not cmd.take():
                continue
            try:
                handler = getattr(self, f"_cmd_{cmd.name}")
                cmd.answer(handler(**cmd.args))
            except Exception as exc:
                cmd.fail(exc)

    def _cmd_start(self, spec: TestSpec, by: str) -> RigSnapshot:
        state = self.machine.state
        if state in ACTIVE:
            raise Busy(f"a test is {state.value}: {self.run.run_id if self.run else ''}")
        if state is RunState.TRIPPED:
            reason = self.machine.last.reason if self.machine.last else None
            raise Latched(f"trip latched ({reason}); acknowledge it first")
        spec = self._simulated_checklist(spec)
        self.recorder.check_start(spec)  # may raise StorageError: nothing started
        # the sim-only options travel in config.simulation; a real rig ignores them
        self.rig.configure(spec.drive_config(self.bus_voltage_v))  # RigError: nothing started
        run = RunRecord(run_id=new_run_id(self.rig_id), spec=spec, started_at=time.time(), by=by)
        with self._lock:
            self.run = run
            self.latest = None
        heating = spec.fluid_temperature_c is not None
        self._bath = None
        self._transition(RunState.HEATING if heating else RunState.STARTING, by=by, reason="start")
        try:
            self.recorder.begin(run)
            trip = Interlocks.arm(spec, self.rig.health(), self.bus_voltage_v)
            if trip is not None:
                self._trip(trip)
                return self.snapshot()
            self.rig.start()  # streaming, heater on with a setpoint; the coil is not driven
            if not heating:
                self.rig.start_motion()
        except Exception as exc:  # the run has begun: end it visibly, the coil safe
            log.exception("start of run %s failed", run.run_id)
            self.rig.stop()
            self._end(RunState.FAILED, reason="start_failed", values={"error": repr(exc)})
            raise
        # the test's and the run's rig times start at the next sample the rig produces
        run.t_test_s = math.nan
        run.t_start_s = math.nan
        self._flush_page()
        self._page_wall = time.monotonic()
        self._last_block_wall = time.monotonic()
        return self.snapshot()

    def _simulated_checklist(self, spec: TestSpec) -> TestSpec:
        """A simulated fluid's run without a checklist gets the simulated bench's: 2.0 mL
        pipetted, specimens clean and mounted, the simulated lab's RH (stored with the run)."""
        if spec.checklist is not None or spec.fluid is None:
            return spec
        if self.rig_info is None or self.rig_info.kind != "sim":
            return spec
        checklist = Checklist(
            fluid_volume_ml=ThermalParams().fluid_volume_ml,
            specimens_cleaned=True,
            specimens_mounted=True,
            lab_rh_pct=AmbientParams().rh_pct,
        )
        return spec.model_copy(update={"checklist": checklist})

    def _cmd_stop(self, by: str) -> RigSnapshot:
        if self.machine.state in ACTIVE:
            self.rig.stop()
            self._end(RunState.STOPPED, reason="operator_stop", by=by)
        return self.snapshot()

    def _cmd_abort(self, by: str) -> RigSnapshot:
        self.rig.stop()
        if self.machine.state in ACTIVE:
            self._end(RunState.ABORTED, reason="operator_abort", by=by)
        return self.snapshot()

    def _cmd_halt(self, by: str) -> RigSnapshot:
        """The server is going down: coil off; the run is logged ``interrupted`` (the live
        state machine has no such ending: this server will not drive the rig again)."""
        self.rig.stop()
        self._quit.set()
        run = self.run
        if run is None or self.machine.state not in ACTIVE:
            return self.snapshot()
        self._flush_page()
        run.ended_at = time.time()
        run.reason = "server_shutdown"
        run.summary = run.summarise()
        previous, run.state = self.machine.state, RunState.INTERRUPTED
        self._event(
            StateChange(
                previous=previous,
                state=RunState.INTERRUPTED,
                reason="server_shutdown",
                by=by,
                run_id=run.run_id,
            )
        )
        log.info("run %s interrupted by %s", run.run_id, by)
        self.recorder.end(run)
        self._interlocks = None
        self._cycles = None
        return self.snapshot()

    def _cmd_acknowledge(self, by: str) -> RigSnapshot:
        if self.machine.state is RunState.TRIPPED:
            self._transition(RunState.IDLE, by=by, reason="acknowledged")
        return self.snapshot()

    def _on_silence(self, silent_s: float) -> None:
        run = self.run
        if run is not None and self.machine.state in ACTIVE:
            trip = link_timeout(run.spec.limits, silent_s)
            if trip is not None:
                self.rig.stop()
                self._trip(trip)
        elif silent_s > self.idle_link_timeout_s and self.link_ok:
            age = self.rig.health().last_sample_age_s
            if age is not None and age <= self.idle_link_timeout_s:
                return  # the DSP streams only while running; its status says the link is alive
            self.link_ok = False
            self._event(LinkEvent(ok=False, silent_s=round(silent_s, 3)))

    def _on_block(self, block: SampleBlock, now: float) -> None:
        run = self.run
        active = run is not None and self.machine.state in ACTIVE
        if block.n == 0:  # a rig-side event without samples (a trip, a lost link)
            if active and block.trip is not None:
                self.rig.stop()
                self._trip(Trip(block.trip, dict(block.trip_values)))
            return
        self._rig_time_s = float(block.columns["t_s"][-1])
        if active and run is not None:
            self._on_test_block(run, block)
        self._page.append(block)
        self._page_times.append(time.time())
        if now - self._page_wall >= self.page_interval_s:
            self._flush_page()
            self._page_wall = now

    def _on_test_block(self, run: RunRecord, block: SampleBlock) -> None:
        """A block of an active test: bath checks in every phase, then heating or motion."""
        t = block.columns["t_s"]
        if math.isnan(run.t_test_s):
            run.t_test_s = float(t[0])
            self._bath = BathMonitor(run.spec, run.t_test_s)
        assert self._bath is not None
        heating = self.machine.state in (RunState.HEATING, RunState.STABILISING)
        if not heating and not block.before_drive and math.isnan(run.t_start_s):
            self._motion_started(run, block, self._bath)
        trip = self._bath.feed(block.slow, float(t[-1]))
        if trip is not None:
            self.rig.stop()
            self._trip(trip)
            return
        if block.centred:
            self._event(CentringEvent(run_id=run.run_id, values=dict(block.centred)))
        if block.before_drive:
            self._record_before_motion(run, block)  # the centring move, or rest before it
            return
        if heating:
            self._on_heating_block(run, block, self._bath)
            return
        self._on_run_block(run, self._trim_to_duration(run, block))

    def _motion_started(self, run: RunRecord, block: SampleBlock, bath: BathMonitor) -> None:
        """The first block after motion start: the run's clock, interlocks and analyzer."""
        run.t_start_s = float(block.columns["t_s"][0])
        bath.motion_started(run.t_start_s)
        self._interlocks = Interlocks(
            run.spec, bus_voltage_v=self.bus_voltage_v, t_start_s=run.t_start_s
        )
        self._cycles = CycleAnalyzer(run.spec.frequency_hz, _sample_period(block), run.t_start_s)
        if "fluid_temperature_c" in bath.latest:  # the reading the first cycles end with
            self._cycles.feed_slow(
                {
                    "t_s": np.array([bath.latest["t_s"]]),
                    "fluid_temperature_c": np.array([bath.latest["fluid_temperature_c"]]),
                }
            )

    def _record_before_motion(self, run: RunRecord, block: SampleBlock) -> bool:
        """A block before the run's clock starts (the centring move, heating): recorded.
        False when the run ends on it (a storage error or a trip)."""
        error = self.recorder.error
        if error:
            self.rig.stop()
            self._end(RunState.FAILED, reason="storage_error", values={"error": error})
            return False
        self.recorder.samples(run, block)
        if block.trip is not None:
            self.rig.stop()
            self._trip(Trip(block.trip, dict(block.trip_values)))
            return False
        return True

    def _on_heating_block(self, run: RunRecord, block: SampleBlock, bath: BathMonitor) -> None:
        """Heating / stabilising: record the block, follow the band, start motion when stable."""
        if not self._record_before_motion(run, block):
            return
        state = self.machine.state
        temp = bath.latest.get("fluid_temperature_c")
        values: Values = {} if temp is None else {"fluid_temperature_c": round(temp, 3)}
        stab = bath.stability
        if stab is not None and bath.latest:
            stable_for = stab.stable_for_s(bath.latest["t_s"])
            run.settle_left_s = max(0.0, stab.settle_s - stable_for)
        if state is RunState.HEATING and bath.in_band and bath.latest:
            self._transition(RunState.STABILISING, reason="in_band", values=values)
        elif state is RunState.STABILISING and not bath.in_band:
            self._transition(RunState.HEATING, reason="left_band", values=values)
        elif state is RunState.STABILISING and bath.stable:
            self.rig.start_motion()
            run.settle_left_s = None
            self._transition(RunState.STARTING, reason="bath_stable", values=values)

    def _trim_to_duration(self, run: RunRecord, block: SampleBlock) -> SampleBlock:
        t_end = run.t_start_s + run.spec.duration_s
        t = block.columns["t_s"]
        if t[-1] < t_end - 1e-12:
            return block
        n = int(np.searchsorted(t, t_end - 1e-12))
        return SampleBlock(
            first_index=block.first_index,
            columns={k: v[:n] for k, v in block.columns.items()},
            trip=block.trip,
            trip_values=block.trip_values,
            extra={k: v[:n] for k, v in block.extra.items()},
        )

    def _on_run_block(self, run: RunRecord, block: SampleBlock) -> None:
        assert self._interlocks is not None and self._cycles is not None
        storage_error = self.recorder.error
        if storage_error:  # the run could not be kept: end it safely and visibly
            self.rig.stop()
            self._end(RunState.FAILED, reason="storage_error", values={"error": storage_error})
            return
        if block.n:
            run.samples += block.n
            run.elapsed_s = float(block.columns["t_s"][-1]) - run.t_start_s
            self.recorder.samples(run, block)
            batch = self._cycles.feed(block)
            if batch:
                run.add_cycles(batch)
                self.recorder.cycles(run, batch)
                with self._lock:
                    self.latest = batch[-1]
                self.publish(Cycles.of(run.run_id, batch))
            trip = self._interlocks.check(block) or self._interlocks.check_cycles(batch)
            if trip is not None:
                self.rig.stop()
                self._trip(trip)
                return
        if block.trip is not None:
            self.rig.stop()
            self._trip(Trip(block.trip, dict(block.trip_values)))
            return
        if self.machine.state is RunState.STARTING and run.elapsed_s >= run.spec.ramp_s:
            self._transition(RunState.RUNNING, reason="ramp_done")
        if run.elapsed_s >= run.spec.duration_s - 1.5 * _sample_period(block):
            self.rig.stop()
            self._end(RunState.COMPLETED, reason="duration_reached")

    def _flush_page(self) -> None:
        if not self._page:
            return
        times = self._page_times
        blocks, self._page = self._page, []
        self._page_times = []
        n = sum(b.n for b in blocks)
        stride = max(1, math.ceil(n / self.page_points))
        cols = {
            k: strided(blocks, k, stride)
            for k in ("t_s", "position_m", "voltage_v", "friction_n", "amplitude_m", "target_m")
        }
        run = self.run
        slow = page_slow(blocks)
        if slow is not None:
            self.latest_slow = latest_slow(slow)
        moving = run is not None and self.machine.state in ACTIVE and math.isfinite(run.t_start_s)
        page = Page(
            run_id=run.run_id if run is not None and self.machine.state in ACTIVE else None,
            decimation=stride,
            produced_at=times[-1] if times else 0.0,
            oldest_at=times[0] if times else 0.0,
            columns={
                "t_s": _round(cols["t_s"], 6),
                "position_um": _round(cols["position_m"] * 1e6, 4),
                "voltage_v": _round(cols["voltage_v"], 4),
                "friction_n": _round(cols["friction_n"], 5),
                "amplitude_um": _round(cols["amplitude_m"] * 1e6, 4),
                "target_um": _round(cols["target_m"] * 1e6, 4),
            },
            slow=slow,
            t_motion_s=run.t_start_s if moving and run is not None else None,
        )
        cp = contact_column(strided(blocks, "contact_potential_v", stride))
        if cp is not None:
            page.columns["contact_potential_v"] = cp
        self.publish(page)

    # -- transitions --------------------------------------------------------------------
    def _transition(
        self,
        state: RunState,
        *,
        reason: str | None = None,
        values: Values | None = None,
        by: str | None = None,
    ) -> Transition:
        run = self.run
        tr = self.machine.transition(
            state, run_id=run.run_id if run else None, reason=reason, values=values, by=by
        )
        if run is not None and state not in (RunState.IDLE,):
            run.state = state
        self._event(StateChange.model_validate(tr, from_attributes=True))
        log.info("state %s -> %s (%s) by %s", tr.previous, tr.state, reason, by)
        self.publish(State(state=_state_info(tr), run=run.info() if run else None))
        return tr

    def _event(self, event: Event) -> None:
        self.events.append(event)
        self.recorder.event(self.run, event)

    def _trip(self, trip: Trip) -> None:
        run_id = self.run.run_id if self.run else None
        self.publish(TripMsg(run_id=run_id, reason=trip.reason, values=trip.values))
        self._event(TripEvent(run_id=run_id, reason=trip.reason, values=trip.values))
        self._end(RunState.TRIPPED, reason=trip.reason, values=trip.values)

    def _end(
        self,
        state: RunState,
        *,
        reason: str,
        values: Values | None = None,
        by: str | None = None,
    ) -> None:
        run = self.run
        if run is None:
            return
        self._flush_page()
        run.ended_at = time.time()
        run.reason = reason
        run.values = dict(values or {})
        run.figures = self._end_figures()
        run.summary = run.summarise()
        try:
            self._transition(state, reason=reason, values=values, by=by)
        except IllegalTransition:
            log.warning("ignored %s in state %s", state, self.machine.state)
            return
        self.recorder.end(run)
        self._interlocks = None
        self._cycles = None
        self._bath = None

    def _end_figures(self) -> dict[str, float | None]:
        """Bath, ambient and heating figures, and a simulated rig's predicted scar."""
        figures = self._bath.figures() if self._bath is not None else {}
        scar = getattr(self.rig, "wear_scar_um", None)
        result = scar() if callable(scar) else None
        if result:
            figures.update(
                simulated_mwsd_um=result["mwsd_um"],
                simulated_scar_x_um=result["x_um"],
                simulated_scar_y_um=result["y_um"],
            )
        return figures


def _sample_period(block: SampleBlock) -> float:
    t = block.columns["t_s"]
    return float(t[1] - t[0]) if t.size > 1 else 1e-4


def _round(a: np.ndarray, nd: int) -> list[float]:
    out: list[float] = np.round(a, nd).tolist()
    return out


def _state_info(tr: Transition) -> StateInfo:
    return StateInfo.model_validate(tr, from_attributes=True)
