"""The simulated rig: the compiled kernel behind the ``Rig`` contract, paced to the clock.

``start`` starts a test with the coil undriven: with a bath setpoint or a fluid, a
:class:`~server.devices.sim.tribology.TriboBench` (bath + heater loop, lab air, the fluid's
contact) is advanced once per block and streams slow rows (10 Hz) and the contact potential;
the fluid's contact friction sets the plant's contact share for the block. ``start_motion``
starts the drive; ``stop`` switches coil and heater off.

The rig's clock runs from ``connect``; the plant is simulated continuously (at rest with the
coil off between tests). ``poll`` produces the samples that are due at wall-clock time x
``speed``, in blocks of at most :data:`MAX_BLOCK_S` of wall time; ``speed=None`` runs as fast
as the kernel goes, in blocks of :data:`MAX_FAST_BLOCK_S` of simulated time
(:data:`MAX_DRIVE_BLOCK_S` once the drive runs: per-block work is then amortised over more
samples; the heating phase and the centring move keep the shorter blocks, so phase changes
happen as promptly as before). While the drive runs at ``speed=None`` the rig computes
:data:`AHEAD_BLOCKS` blocks ahead on a thread of its own (the kernel runs without the GIL,
so it overlaps the caller's work on the block it has); a command (stop, close) drops those
blocks undelivered, so no sample computed after a stop decision is ever seen (the plant has
run on for them: the next samples continue from there, the sample counter jumps, and the
predicted scar stays that of the last delivered sample). Meanwhile the interpreter's thread switch
interval is :data:`AHEAD_SWITCH_INTERVAL_S` (restored by ``close``): with the default 5 ms
the kernel's thread, back from a block, waited up to 5 ms for the GIL while the worker and
the recorder ran Python. A block produced more
than :data:`OVERRUN_S` behind the clock counts as an overrun, and the clock is re-based
(simulated time slows down rather than jumping). Idle, the rig runs at real time.
"""

from __future__ import annotations

import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from server.controllers.base import Controller, make_controller
from server.controllers.gains import ControllerKind, GainsError, OpenLoopGains, validate_gains
from server.controllers.gains import _Gains as Gains
from server.devices.rig import DriveConfig, RigError, RigHealth, RigInfo, SampleBlock
from server.devices.sim import kernel
from server.devices.sim.centring import (
    CENTRE_TOLERANCE_M,
    Centring,
    CentringResult,
    centring_controller,
    run_centring,
)
from server.devices.sim.options import SimulationOptions
from server.devices.sim.simulator import Block, Simulation
from server.devices.sim.tribology import MotionState, TriboBench
from server.fluids import get_fluid
from server.params import LoadSplit, PlantParams, RigParams

#: Thread switch interval while blocks are computed ahead, s (the interpreter's default: 5 ms).
AHEAD_SWITCH_INTERVAL_S = 5e-4
#: Blocks computed ahead at ``speed=None`` (two: the thread starts the next block as soon as
#: one is done, instead of when the caller takes it; each hand-over cost ~1 ms of idle).
AHEAD_BLOCKS = 2
#: Longest paced block, s of wall time.
MAX_BLOCK_S = 0.02
#: Longest block at ``speed=None`` (heating, centring), s of simulated time.
MAX_FAST_BLOCK_S = 0.5
#: Longest block at ``speed=None`` while the drive runs, s of simulated time.
MAX_DRIVE_BLOCK_S = 2.0
#: A paced block produced more than this behind the clock is an overrun, s.
OVERRUN_S = 0.05


def _idle_controller(period_s: float) -> Controller:
    return make_controller(
        ControllerKind.OPEN_LOOP,
        OpenLoopGains(voltage_amplitude_v=0.0),
        frequency_hz=50.0,
        amplitude_m=0.0,
        period_s=period_s,
    )


class SimulatedRig:
    """``Rig`` implementation over :class:`server.devices.sim.simulator.Simulation`."""

    def __init__(
        self,
        *,
        rig_id: str = "sim-1",
        speed: float | None = 1.0,
        plant: PlantParams | None = None,
        rig: RigParams | None = None,
        split: LoadSplit | None = None,
    ) -> None:
        if speed is not None and speed <= 0:
            raise ValueError("speed must be positive (or None for as fast as possible)")
        self.rig_id = rig_id
        self.speed = speed
        self.plant = plant or PlantParams.model_validate({})
        self.rig = rig or RigParams.model_validate({})
        self.split = split or LoadSplit.model_validate({})
        self._lock = threading.Lock()
        self._sim: Simulation | None = None
        self._pending: tuple[DriveConfig, Gains] | None = None
        self._driving = False
        self._started = False
        self._bench: TriboBench | None = None
        self._scar: dict[str, float] | None = None
        #: blocks computed ahead, oldest first: (the scar before the block, the block or None
        #: when the drive had ended before it was due)
        self._ahead: deque[Future[tuple[dict[str, float] | None, SampleBlock | None]]] = deque()
        self._ahead_pool: ThreadPoolExecutor | None = None
        self._potential_pool: ThreadPoolExecutor | None = None
        #: the bench's step for the next drive block, made while the kernel runs this one
        self._bench_ahead: _BenchAhead | None = None
        #: the predicted scar before the block :meth:`_produce` made last
        self._scar_before: dict[str, float] | None = None
        self._scar_pinned = False
        self._switch_interval_s: float | None = None
        self._motion = MotionState(False)
        self._wall0 = 0.0
        self._k_wall0 = 0
        self._blocks = 0
        self._overruns = 0
        self._last_sample_wall: float | None = None
        self._lag_s = 0.0
        self._centring: Centring | None = None
        self._centred: dict[str, float] = {}

    # -- Rig contract -------------------------------------------------------------------
    def connect(self) -> RigInfo:
        with self._lock:
            if self._sim is None:
                self._sim = Simulation(
                    _idle_controller(self.rig.control_period_s),
                    plant=self.plant,
                    rig=self.rig,
                    split=self.split,
                    x_limit_m=float("inf"),
                )
                self._rebase(time.monotonic())
        return self.info()

    def info(self) -> RigInfo:
        return RigInfo(
            kind="sim",
            rig_id=self.rig_id,
            sample_rate_hz=1.0 / self.rig.control_period_s,
            firmware="hfrr-sim-kernel",
            controllers=[k.value for k in ControllerKind if k is not ControllerKind.OFF],
        )

    def configure(self, config: DriveConfig) -> None:
        """Load a test; its ``simulation`` part (scenario, sensor noise) applies from start."""
        if config.controller is ControllerKind.OPEN_LOOP and config.voltage_amplitude_v is None:
            raise RigError("open-loop drive needs voltage_amplitude_v")
        try:
            gains = validate_gains(config.controller, config.gains, config.voltage_amplitude_v)
        except GainsError as exc:
            raise RigError(f"gains refused: {exc}") from exc
        with self._lock:
            if self._driving:
                raise RigError("rig is driving; stop it first")
            self._pending = (config, gains)

    def start(self) -> None:
        """Start the loaded test with the coil undriven (plate at rest, ball loaded): the
        bath (heater on with a setpoint), lab air and the fluid's contact start streaming."""
        with self._lock:
            sim = self._require()
            if self._pending is None:
                raise RigError("not configured")
            if self._driving or self._started:
                raise RigError("already started")
            cfg, _ = self._pending
            options = cfg.simulation or SimulationOptions()
            self._bench = None
            self._scar = None
            sim.contact_mu_factor = 1.0
            sim.contact_mu_factor_max = 1.0
            if options.fluid is not None or cfg.fluid_temperature_c is not None:
                self._bench = TriboBench(
                    options.fluid,
                    cfg.fluid_temperature_c,
                    options.seed,
                    options.thermal_fault,
                    t0_s=sim.t,
                )
            if options.fluid is not None:
                mu_max = get_fluid(options.fluid).mu_metal
                sim.contact_mu_factor_max = mu_max / self.split.contact_mu_ref
            sim.normal_force_n = cfg.normal_force_n
            self._motion = MotionState(False, 0.0, cfg.frequency_hz, cfg.normal_force_n)
            self._started = True
            self._rebase(time.monotonic())

    def start_motion(self) -> None:
        """Start the coil: first the centring move (the plate to within 5 µm of zero, at most
        2 s; none when it is there already), then the drive of the started test."""
        with self._lock:
            sim = self._require()
            if self._pending is None or not self._started:
                raise RigError("not started")
            if self._driving:
                raise RigError("already driving")
            cfg, _ = self._pending
            period = self.rig.control_period_s
            x0 = kernel.quantise(float(sim.xs[0]), self.rig.encoder_resolution_m)
            self._driving = True
            sim.x_limit_m = cfg.travel_limit_m
            if abs(x0) <= CENTRE_TOLERANCE_M:
                self._centred = CentringResult(0.0, x0, x0, True).values()
                self._start_drive(sim)
                return
            self._centring = Centring(period, x0, k0=sim.k)
            bus = min(cfg.bus_voltage_v, self.rig.bus_voltage_v)
            sim.controller = centring_controller(period, bus)
            sim.refresh_substeps()
            self._rebase(time.monotonic())

    def _start_drive(self, sim: Simulation) -> None:
        """The test's controller from the next sample on (its time origin there)."""
        assert self._pending is not None
        cfg, gains = self._pending
        t0 = sim.k * self.rig.control_period_s
        ctrl = make_controller(
            cfg.controller,
            gains,
            frequency_hz=cfg.frequency_hz,
            amplitude_m=cfg.amplitude_m,
            ramp_s=cfg.ramp_s,
            bus_voltage_v=min(cfg.bus_voltage_v, self.rig.bus_voltage_v),
            period_s=self.rig.control_period_s,
            window=cfg.window,
            t0_s=t0,
        )
        options = cfg.simulation or SimulationOptions()
        sim.controller = ctrl
        sim.normal_force_n = cfg.normal_force_n
        sim.scenario = options.scenario
        sim.scenario_t0_s = t0
        sim.sensors.noise = options.sensor_noise()
        sim.x_limit_m = cfg.travel_limit_m
        sim.refresh_substeps()
        self._centring = None
        self._motion = MotionState(True, 0.0, cfg.frequency_hz, cfg.normal_force_n)
        self._rebase(time.monotonic())

    def stop(self) -> None:
        self._drop_ahead()
        with self._lock:
            if self._sim is not None:
                self._sim.controller.stop_drive()
                self._sim.x_limit_m = float("inf")
                if self._driving or self._started:
                    # idle streams at wall-clock pace again from here: a heating phase at
                    # speed max ran the plant far ahead of the wall clock (without a rebase
                    # no sample came until the wall clock caught up: link_lost at the next start)
                    self._driving = False
                    self._rebase(time.monotonic())
            self._driving = False
            self._started = False
            self._centring = None
            self._stop_bench()

    def wear_scar_um(self) -> dict[str, float] | None:
        """The last test's predicted scar of the ball (µm), None without a fluid."""
        with self._lock:
            if self._started and self._bench is not None:
                return self._scar_now()
            return self._scar

    def poll(self, timeout_s: float) -> SampleBlock | None:
        if self._ahead:
            _, ahead = self._ahead.popleft().result()
            if ahead is not None:
                self._compute_ahead()
                return ahead
            self._drop_ahead()  # the drive ended (a trip) before those blocks were due
        deadline = time.monotonic() + max(0.0, timeout_s)
        while True:
            with self._lock:
                sim = self._require()
                n = self._due(sim, time.monotonic())
                if n > 0:
                    block = self._produce(sim, n)
                    break
                wait = self._time_to_next(sim)
            now = time.monotonic()
            if now >= deadline:
                return None
            time.sleep(max(0.0005, min(wait, deadline - now)))
        self._compute_ahead()
        return block

    def _compute_ahead(self) -> None:
        """At ``speed=None`` while the drive runs: keep :data:`AHEAD_BLOCKS` blocks being
        computed (the one thread runs them in order, so it never waits for the caller)."""
        if not (self.speed is None and self._driving and self._centring is None):
            return
        if self._ahead_pool is None:
            self._ahead_pool = ThreadPoolExecutor(1, thread_name_prefix="hfrr-sim-ahead")
            self._switch_interval_s = sys.getswitchinterval()
            sys.setswitchinterval(min(self._switch_interval_s, AHEAD_SWITCH_INTERVAL_S))
        while len(self._ahead) < AHEAD_BLOCKS:
            self._ahead.append(self._ahead_pool.submit(self._produce_ahead))

    def _produce_ahead(self) -> tuple[dict[str, float] | None, SampleBlock | None]:
        with self._lock:
            sim = self._require()
            if not (self._driving and self._centring is None):
                return self._scar_now(), None
            block = self._produce(sim, self._due(sim, time.monotonic()))
            return self._scar_before, block

    def _scar_now(self) -> dict[str, float] | None:
        """The predicted scar as of the samples made so far (a step made ahead for a block
        not yet run does not count)."""
        if self._bench_ahead is not None:
            return self._bench_ahead.result().scar_before
        return self._bench.wear_scar_um() if self._bench is not None else self._scar

    def _drop_ahead(self) -> None:
        """Drop the blocks computed ahead, waiting for the one under way (see the module
        docstring); the scar stays that of the last delivered sample."""
        ahead, self._ahead = self._ahead, deque()
        scar: dict[str, float] | None = None
        ran = False
        for fut in ahead:
            if fut.cancel():
                continue
            if fut.exception() is None and not ran:  # its error, if any, is a dropped block's
                scar, ran = fut.result()[0], True
        if ran:
            with self._lock:
                self._scar = scar
                self._scar_pinned = True

    def health(self) -> RigHealth:
        with self._lock:
            sim = self._sim
            age = None
            if self._last_sample_wall is not None:
                age = time.monotonic() - self._last_sample_wall
            return RigHealth(
                connected=sim is not None,
                driving=self._driving,
                heater_on=self._bench is not None and self._bench.heater_on,
                samples=sim.k if sim else 0,
                blocks=self._blocks,
                overruns=self._overruns,
                last_sample_age_s=age,
                lag_s=self._lag_s,
            )

    def close(self) -> None:
        self.stop()
        with self._lock:
            self._sim = None
        for pool in (self._ahead_pool, self._potential_pool):
            if pool is not None:
                pool.shutdown(wait=True)
        self._ahead_pool = self._potential_pool = None
        if self._switch_interval_s is not None:
            sys.setswitchinterval(self._switch_interval_s)
            self._switch_interval_s = None

    # -- internals ----------------------------------------------------------------------
    def _require(self) -> Simulation:
        if self._sim is None:
            raise RigError("simulated rig not connected")
        return self._sim

    def _rate(self) -> float:
        """Simulated samples per wall second (idle: real time, whatever the speed)."""
        speed = self.speed if (self._started and self.speed is not None) else 1.0
        return speed / self.rig.control_period_s

    def _rebase(self, now: float) -> None:
        sim = self._require()
        self._wall0 = now
        self._k_wall0 = sim.k

    def _due(self, sim: Simulation, now: float) -> int:
        if self._started and self.speed is None:
            drive = self._driving and self._centring is None
            block_s = MAX_DRIVE_BLOCK_S if drive else MAX_FAST_BLOCK_S
            return max(1, round(block_s / self.rig.control_period_s))
        cap = max(1, round(MAX_BLOCK_S * self._rate()))
        due = self._k_wall0 + int((now - self._wall0) * self._rate()) - sim.k
        lag = due / self._rate()
        self._lag_s = max(0.0, lag)
        if lag > OVERRUN_S:
            self._overruns += 1
            self._rebase(now)
            return cap
        min_block = max(1, round(0.004 * self._rate()))
        return min(due, cap) if due >= min_block else 0

    def _time_to_next(self, sim: Simulation) -> float:
        min_block = max(1, round(0.004 * self._rate()))
        target_k = sim.k + min_block
        return self._wall0 + (target_k - self._k_wall0) / self._rate() - time.monotonic()

    def _stop_bench(self) -> None:
        """Heater off and the test's bench dropped (no slow rows while idle)."""
        if self._bench is not None:
            if not self._scar_pinned:
                self._scar = self._scar_now()
            self._bench_ahead = None  # waited for by _scar_now; its block never comes
            self._bench.heater_off()
        self._scar_pinned = False
        self._bench = None
        if self._sim is not None:
            self._sim.contact_mu_factor = 1.0

    def _advance_bench(
        self, sim: Simulation, n: int, *, overlap: bool = False
    ) -> tuple[dict[str, np.ndarray], Callable[[], np.ndarray]]:
        """Slow rows of the next ``n`` samples and a call giving their contact potential; the
        fluid's contact friction for them goes to the plant (per block). ``overlap`` (speed
        max): while the drive runs, the bench's step for the *next* block (slow rows, contact,
        film, wear, potential) is made on a thread of its own while the caller runs the
        kernel on this one, with the motion as of the end of the block before this one (one
        block more of lag than at real time; docs/model.md). A step made ahead for a block
        that never comes (a stop, a trip) is dropped: the scar stays the one before it."""
        bench = self._bench
        if bench is None:
            nan = np.full(n, np.nan)
            self._scar_before = self._scar
            return {}, lambda: nan
        ahead, self._bench_ahead = self._bench_ahead, None
        if overlap and self._potential_pool is None:
            self._potential_pool = ThreadPoolExecutor(1, thread_name_prefix="hfrr-sim-film")
        dt = n * self.rig.control_period_s
        if ahead is not None and (ahead.first, ahead.n) == (sim.k, n):
            step = ahead.result()
        else:
            if ahead is not None:
                ahead.result()  # never while the drive runs (its blocks are all one size)
            step = _bench_step(bench, dt, self._motion, n)
        self._apply_bench(sim, step)
        if overlap and self._driving and self._potential_pool is not None:
            # the next drive block's step, made while the kernel runs this one: with the
            # motion as of the end of the block before this one (docs/model.md)
            fut = self._potential_pool.submit(_bench_step, bench, dt, self._motion, n)
            self._bench_ahead = _BenchAhead(sim.k + n, n, fut)
        return step.slow, lambda: step.potential

    def _apply_bench(self, sim: Simulation, step: _Step) -> None:
        """The step's contact friction to the plant for its block; its scar as the one
        before the block."""
        if step.contact_mu is not None:
            sim.contact_mu_factor = step.contact_mu / self.split.contact_mu_ref
        self._scar_before = step.scar_before

    def _run(self, sim: Simulation, n: int) -> tuple[Block, bool, dict[str, float]]:
        """The next ``n`` samples (fewer when the centring move ends): the block, whether it is
        centring, and the centring result when it ended (or was not needed) here."""
        centring = self._centring
        if centring is None:
            centred, self._centred = self._centred, {}
            return sim.run(n), False, centred
        b = run_centring(sim, centring, n)
        if centring.done and b.trip_code == kernel.TRIP_NONE:
            self._start_drive(sim)
            return b, True, centring.result().values()
        return b, True, {}

    def _produce(self, sim: Simulation, n: int) -> SampleBlock:
        first = sim.k
        was_driving = self._driving
        if self._centring is not None:  # it may end within n: the bench follows the samples
            b, centring, centred = self._run(sim, n)
            slow, made = self._advance_bench(sim, b.n)
        else:
            slow, made = self._advance_bench(sim, n, overlap=self.speed is None)
            b, centring, centred = self._run(sim, n)
        potential = made()
        d = b.data
        if self._driving and not centring:
            m = self._motion
            amp = float(d[kernel.OUT_AMP, -1]) if b.n else 0.0
            self._motion = MotionState(True, amp, m.frequency_hz, m.normal_force_n)
        self._blocks += 1
        self._last_sample_wall = time.monotonic()
        trip = b.trip_reason
        values: dict[str, float] = {}
        if trip is not None and was_driving:
            values = {"position_um": float(sim.xs[0]) * 1e6, "limit_um": sim.x_limit_m * 1e6}
            sim.controller.stop_drive()
            sim.x_limit_m = float("inf")
            self._driving = False
            self._started = False
            self._centring = None
            self._stop_bench()
            self._rebase(time.monotonic())
        return SampleBlock(
            first_index=first,
            columns={  # the kernel's rows (a fresh array per block): views, no copies
                "t_s": np.ascontiguousarray(d[kernel.OUT_T]),
                "position_m": np.ascontiguousarray(d[kernel.OUT_XM]),
                "voltage_v": np.ascontiguousarray(d[kernel.OUT_U]),
                "friction_n": b.friction_sensor_n,
                "normal_force_n": b.normal_force_sensor_n,
                "amplitude_m": np.ascontiguousarray(d[kernel.OUT_AMP]),
                "offset_m": np.ascontiguousarray(d[kernel.OUT_DC]),
                "target_m": np.ascontiguousarray(d[kernel.OUT_AREF]),
                "contact_potential_v": potential[: b.n],
            },
            trip=trip,
            trip_values=values,
            extra={"true_position_m": np.ascontiguousarray(d[kernel.OUT_X])},
            slow=slow,
            before_drive=centring,
            centred=centred,
        )


def record(config: DriveConfig, duration_s: float) -> dict[str, np.ndarray]:
    """Run ``config`` on a fresh rig as fast as the kernel goes for at least ``duration_s`` s.

    Returns the concatenated :data:`server.devices.rig.SAMPLE_COLUMNS` (SI), from the start.
    """
    rig = SimulatedRig(speed=None)
    rig.connect()
    rig.configure(config)
    rig.start()
    rig.start_motion()
    blocks: list[SampleBlock] = []
    n = 0
    while n * rig.rig.control_period_s < duration_s:
        b = rig.poll(1.0)
        if b is not None:
            blocks.append(b)
            n += b.n
    rig.close()
    return {c: np.concatenate([b.columns[c] for b in blocks]) for c in blocks[0].columns}


@dataclass(frozen=True, slots=True)
class _Step:
    """One bench step for a block: its slow rows, contact friction coefficient (None
    without a fluid), per-sample contact potential (V) and the scar before it (µm)."""

    slow: dict[str, np.ndarray]
    contact_mu: float | None
    potential: np.ndarray
    scar_before: dict[str, float] | None


def _bench_step(bench: TriboBench, dt_s: float, motion: MotionState, n: int) -> _Step:
    scar = bench.wear_scar_um()
    step, samples_open = bench.advance_contact(dt_s, motion, n)
    return _Step(step.slow, step.contact_mu, bench.contact_potential_v(samples_open, n), scar)


@dataclass(frozen=True, slots=True)
class _BenchAhead:
    """A bench step being made for the block of ``n`` samples from sample ``first``."""

    first: int
    n: int
    future: Future[_Step]

    def result(self) -> _Step:
        return self.future.result()
