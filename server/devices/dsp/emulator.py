"""DSP emulator: the rig's firmware side of docs/dsp-protocol.md, on a pty, TCP or serial port.

It runs the same plant and controller kernel as the simulated rig (``Simulation.run`` in
real-time paced chunks of at most 5 ms = 50 ticks; ``--speed`` scales the pace, ``max`` runs
as fast as the link takes the pages) and the same tribology bench (bath, heater loop, lab air,
contact: :mod:`server.devices.dsp.emulator_bath`), behind the protocol, using the production
codec (``encode_frame`` / ``FrameDecoder``) in both directions, so the host driver
(``serial_rig.SerialDspRig``) is tested against the bytes it will see on the real rig.

Protocol v2: START streams (SAMPLES, SLOW) and heats, coil off; START_MOTION drives.

Behaviour (section 10): boot with ``0x00`` + HELLO (seq 0); CONFIGURE checked (section 8.2
and the gain bounds) and ACKed or NACKed; commands by the table of section 10.2; STATUS at
10 Hz and on every change; pages of up to 40 records; replies ahead of HELLO, STATUS/SLOW and
SAMPLES; output paced at ``--baud`` / 10 B/s through a 32 KiB TX buffer (pages that do not
fit are dropped and counted in ``samples_dropped``).

Protections (every path that drives the coil checks them): START only from IDLE with a
configuration; the kernel's travel guard (``travel_limit_m``) -> trip ``travel``; non-finite
state -> ``internal``; closed loop, from ``ramp_s`` + 1 s: amplitude outside
max(0.5 a, 10 um) for 0.5 s -> ``amplitude_band``; no host frame with a good CRC for longer
than the heartbeat timeout while running -> ``heartbeat_lost``; the bath's
``over_temperature``, ``heater_fault`` and ``temperature_sensor`` (``emulator_bath``). A
trip and a STOP switch the coil off at once (no ramp-down over ``ramp_s``: the conservative
reading of section 10.3); there is no voltage sensor, so ``overvoltage`` never fires.

Events go to stdout, one line each, flushed: first the port (``PTY /dev/pts/5``, ``LISTEN
socket://HOST:PORT`` or ``SERIAL <url>``), then e.g. ``START t=1.234``, ``TRIP travel t=...``
(``t``: s since boot); with CONFIGURE flag CENTRE, START_MOTION first runs the centring
move (``emulator_centring``, ``CENTRING`` / ``CENTRED`` lines) and the drive follows it.
"""

from __future__ import annotations

import contextlib
import math
import os
import select
import sys
import time
from typing import Final, TextIO

import numpy as np

from server.controllers.base import Controller, make_controller
from server.controllers.gains import ControllerKind
from server.controllers.layout import CP_KIND, KIND_OFF
from server.devices.dsp.emulator_bath import BathStep, DspBath
from server.devices.dsp.emulator_centring import CentringMove
from server.devices.dsp.emulator_io import (
    HostDecoder,
    TxQueue,
    check_configure,
    configure_gains,
    corrupt,
)
from server.devices.dsp.emulator_options import Bench as Bench
from server.devices.dsp.emulator_options import Faults as Faults
from server.devices.dsp.protocol import (
    CONTROLLER_KINDS,
    CRC_LEN,
    DEFAULT_BAUD,
    MAX_WIRE_FRAME_LEN,
    POSITION_COUNT_M,
    PROTOCOL_VERSION,
    SAMPLE_DTYPE,
    Ack,
    Capability,
    ConfigFlags,
    Configure,
    ControllerCode,
    Direction,
    ErrorCode,
    Heartbeat,
    HeartbeatFlags,
    Hello,
    Message,
    Nack,
    Samples,
    Start,
    StartMotion,
    State,
    Status,
    StatusFlags,
    Stop,
    Trip,
    cobs_encode,
    crc32,
    direction_of,
    encode_frame,
    encode_raw_frame,
    next_seq,
    samples_per_page,
)
from server.devices.dsp.transports import Transport
from server.devices.sim.kernel import OUT_AMP, OUT_U, OUT_XM, TRIP_NONE, TRIP_TRAVEL
from server.devices.sim.simulator import Simulation
from server.devices.sim.tribology import MotionState
from server.fluids import get_fluid
from server.params import RigParams

FIRMWARE_ID: Final = "hfrr-dsp-emulator 2.0"
CAPABILITIES: Final = (
    Capability.OPEN_LOOP
    | Capability.PI
    | Capability.PR
    | Capability.DAC
    | Capability.FRICTION_SENSOR
    | Capability.NORMAL_FORCE_SENSOR
    | Capability.DECIMATION
    | Capability.TEMPERATURE_SENSOR
    | Capability.HEATER
    | Capability.AMBIENT_SENSOR
    | Capability.CENTRING
)
CHUNK_TICKS: Final = 50  # control ticks per kernel call (5 ms at 10 kHz)
STATUS_PERIOD_S: Final = 0.1
TX_BUFFER_BYTES: Final = 32 * 1024
BAND_SETTLE_S: Final = 1.0
BAND_DWELL_S: Final = 0.5
BAND_MIN_M: Final = 10e-6
#: ``--speed max``: the simulation waits while this many page bytes wait for the link.
MAX_SPEED_BACKLOG_BYTES: Final = 16 * 1024


class DspEmulator:
    """The DSP side of the protocol over a :class:`Transport`; :meth:`run` loops until
    :meth:`request_exit` (SIGTERM/SIGINT)."""

    def __init__(
        self,
        transport: Transport,
        *,
        faults: Faults | None = None,
        baud: int = DEFAULT_BAUD,
        heartbeat_timeout_ms: int | None = None,
        normal_force_n: float = 6.0,
        seed: int = 0,
        firmware_id: str = FIRMWARE_ID,
        out: TextIO | None = None,
        bench: Bench | None = None,
    ) -> None:
        self.transport = transport
        self.faults = faults or Faults()
        self.bench = bench or Bench()
        self.capabilities = (CAPABILITIES & ~self.faults.hidden_capabilities) | (
            Capability.CONTACT_POTENTIAL_SENSOR if self.bench.fluid else Capability.NONE
        )
        self.baud = baud
        self.heartbeat_override_ms = heartbeat_timeout_ms
        self.normal_force_n = normal_force_n
        self.firmware_id = firmware_id
        self.out = out or sys.stdout
        self.rng = np.random.default_rng(seed)
        self.rig = RigParams()
        self.period_s = self.rig.control_period_s
        self.rate_hz = round(1.0 / self.period_s)
        idle = make_controller(
            ControllerKind.OPEN_LOOP,
            {"voltage_amplitude_v": 0.0},
            frequency_hz=50.0,
            amplitude_m=0.0,
            period_s=self.period_s,
        )
        idle.stop_drive()
        self.sim = Simulation(idle, rig=self.rig, normal_force_n=normal_force_n)
        # compile (or load) the kernel now, before the port is announced: a cold numba cache
        # takes seconds, during which a booted DSP would have said nothing
        self.sim.run(CHUNK_TICKS)
        self.decoder = HostDecoder()
        self.tx = TxQueue(TX_BUFFER_BYTES)
        self.state = State.IDLE
        self.trip_mask = Trip.NONE
        self.config: Configure | None = None
        self.rx_errors = self.overruns = 0
        self.samples_sent = self.samples_dropped = self.frames_sent = self.bytes_sent = 0
        self._seq = 0
        self._inflight = b""
        self._budget = 0.0
        self._running = True
        self._boot = time.monotonic()
        self._booted = False  # HELLO sent (after the garbage phase)
        self._wall0 = self._boot
        self._k0 = 0
        self._tx_last = self._boot
        self._next_status = self._boot
        self._last_host = self._boot
        self._first_start: float | None = None
        self._stalled = False
        self._k_start = 0
        self._acc: list[np.ndarray] = []
        self._acc_n = 0
        self._acc_first = 0
        self._band_since: int | None = None
        self._bath: DspBath | None = None
        self._motion_rel: int | None = None  # run tick of the motion start
        self._centring: CentringMove | None = None  # the move before the drive, while it runs
        self._motion = MotionState(False)

    # -- helpers ------------------------------------------------------------------------
    def say(self, line: str) -> None:
        """One event line on stdout, flushed."""
        print(line, file=self.out, flush=True)

    def now_s(self) -> float:
        """Seconds since boot."""
        return time.monotonic() - self._boot

    @property
    def controller(self) -> Controller:
        return self.sim.controller

    @property
    def driving(self) -> bool:
        """True while the controller's output is on."""
        return int(self.controller.cp[CP_KIND]) != KIND_OFF

    @property
    def heartbeat_timeout_s(self) -> float:
        ms = self.heartbeat_override_ms
        if ms is None:
            ms = self.config.heartbeat_timeout_ms if self.config is not None else 500
        return ms / 1000.0

    @property
    def decimation(self) -> int:
        return self.config.decimation if self.config is not None else 1

    def request_exit(self, *_: object) -> None:
        self._running = False

    def status(self) -> Status:
        flags = StatusFlags.NONE
        if self.config is not None:
            flags |= StatusFlags.CONFIGURED
        if self.driving:
            flags |= StatusFlags.OUTPUT_ACTIVE
        if self._bath is not None and self._bath.heater_on:
            flags |= StatusFlags.HEATER_ACTIVE
        return Status(
            state=self.state,
            flags=flags,
            trip_mask=self.trip_mask,
            rx_errors=min(self.rx_errors, 2**32 - 1),
            samples_sent=self.samples_sent,
            samples_dropped=min(self.samples_dropped, 2**32 - 1),
        )

    def hello(self) -> Hello:
        return Hello(
            self.faults.protocol_version, self.firmware_id, self.capabilities, self.rate_hz
        )

    def queue_status(self) -> None:
        self.tx.status.append(self.status())

    def nack(self, seq: int, msg_type: int, error: ErrorCode, detail: int = 0) -> None:
        self.rx_errors += 1
        self.tx.replies.append(Nack(seq, msg_type, error, min(max(detail, 0), 0xFFFF)))

    # -- main loop ----------------------------------------------------------------------
    def run(self) -> int:
        """Serve until asked to exit; the coil is off on the way out. Returns 0."""
        try:
            while self._running:
                now = time.monotonic()
                self._faults(now)
                self._receive(now)
                self._watchdog(now)
                self._simulate(now)
                if self._booted and now >= self._next_status:
                    self.queue_status()
                    self._next_status = max(self._next_status + STATUS_PERIOD_S, now)
                self._transmit(now)
                self._wait()
        finally:
            self.controller.stop_drive()
            self.say(
                f"EXIT t={self.now_s():.4f} frames_sent={self.frames_sent} "
                f"bytes_sent={self.bytes_sent} rx_errors={self.rx_errors} "
                f"overruns={self.overruns} driving={self.driving}"
            )
        return 0

    @property
    def speed(self) -> float | None:
        """Simulated seconds per wall second while a run streams (None: as fast as the link
        takes the pages); idle is real time."""
        return self.bench.speed if self.state is not State.IDLE else 1.0

    def _wait(self) -> None:
        """Sleep until the next chunk is due or host bytes arrive."""
        speed = self.speed
        if speed is None:
            backlogged = self.tx.page_bytes > MAX_SPEED_BACKLOG_BYTES
            timeout = 0.001 if backlogged else 0.0
        else:
            due = self._wall0 + (self.sim.k - self._k0 + CHUNK_TICKS) * self.period_s / speed
            timeout = min(max(0.0, due - time.monotonic()), 0.005)
        fd = self.transport.fileno()
        if fd is None:
            time.sleep(timeout)
            return
        with contextlib.suppress(InterruptedError, OSError, ValueError):
            select.select([fd], [], [], timeout)

    def _faults(self, now: float) -> None:
        f = self.faults
        if self._first_start is None:
            return
        run_s = now - self._first_start
        if f.die_after_s is not None and run_s >= f.die_after_s:
            self.say(f"DIE t={self.now_s():.4f} run_s={run_s:.4f}")
            os._exit(3)
        if f.stall_after_s is not None and not self._stalled and run_s >= f.stall_after_s:
            self._stalled = True
            self.say(f"STALL t={self.now_s():.4f} for_s={f.stall_for_s}")
            time.sleep(f.stall_for_s)
            self._rebase(time.monotonic())
            self._tx_last = time.monotonic()
            self.say(f"STALL_END t={self.now_s():.4f}")

    def _rebase(self, now: float) -> None:
        self._wall0 = now
        self._k0 = self.sim.k

    # -- receiving ----------------------------------------------------------------------
    def _receive(self, now: float) -> None:
        data = self.transport.read()
        if not data or not self._booted:
            return  # before HELLO (garbage phase) the host is not listened to
        before = self.decoder.errors
        frames = self.decoder.feed(data)
        rejected, self.decoder.rejected = self.decoder.rejected, []
        self.rx_errors += self.decoder.errors - before
        for seq, msg_type, err in rejected:
            if err.code != ErrorCode.BAD_CRC:
                self._last_host = now  # a good CRC: the host is alive
            self.tx.replies.append(Nack(seq, msg_type, err.code, min(err.detail, 0xFFFF)))
        for seq, msg in frames:
            if not (self.faults.ignore_heartbeats and isinstance(msg, Heartbeat)):
                self._last_host = now
            self._handle(seq, msg, now)

    def _handle(self, seq: int, msg: Message, now: float) -> None:
        """Act on one good host -> DSP frame (the firmware's switch on the frame type)."""
        if direction_of(msg.TYPE) is Direction.DSP_TO_HOST:
            self.nack(seq, int(msg.TYPE), ErrorCode.UNKNOWN_TYPE)
            return
        match msg:
            case Heartbeat(flags=flags):
                if flags & HeartbeatFlags.REQUEST_HELLO:
                    self.tx.hello.append(self.hello())
                if flags & HeartbeatFlags.REQUEST_STATUS:
                    self.queue_status()
            case Configure():
                self._on_configure(seq, msg)
            case Start():
                self._on_start(seq, now)
            case StartMotion():
                self._on_start_motion(seq)
            case Stop():
                self._on_stop(seq)

    def _on_configure(self, seq: int, msg: Configure) -> None:
        if self.state in (State.RUNNING, State.STOPPING):
            self.nack(seq, int(msg.TYPE), ErrorCode.BUSY)
            return
        bad = self._check_configure(msg)
        if bad is not None:
            offset, why = bad
            self.say(f"NACK CONFIGURE bad_value offset={offset} {why}")
            self.nack(seq, int(msg.TYPE), ErrorCode.BAD_VALUE, offset)
            return
        self.config = msg
        self.tx.replies.append(Ack(seq, int(msg.TYPE)))
        self.say(
            f"CONFIGURE t={self.now_s():.4f} controller={CONTROLLER_KINDS[msg.controller].value} "
            f"f_hz={msg.frequency_hz:g} a_um={msg.amplitude_m * 1e6:g} ramp_s={msg.ramp_s:g} "
            f"travel_um={msg.travel_limit_m * 1e6:g} heartbeat_ms={msg.heartbeat_timeout_ms} "
            f"decimation={msg.decimation} heater={'on' if msg.heater_on else 'off'} "
            f"setpoint_c={msg.heater_setpoint_c:g} limit_c={msg.temperature_limit_c:g}"
        )
        self.queue_status()

    def _check_configure(self, c: Configure) -> tuple[int, str] | None:
        """What the DSP checks beyond the decoder: (payload offset, why) or None."""
        return check_configure(c, self.capabilities, self.rate_hz)

    def _on_start(self, seq: int, now: float) -> None:
        c = self.config
        if c is None:
            self.nack(seq, int(Start.TYPE), ErrorCode.NOT_CONFIGURED)
            return
        if self.state is not State.IDLE:
            self.nack(seq, int(Start.TYPE), ErrorCode.BUSY)
            return
        sim = self.sim
        self.controller.stop_drive()  # a test starts with the coil off (START_MOTION drives)
        sim.normal_force_n = self.normal_force_n
        sim.refresh_substeps()
        self._k_start = sim.k
        self._motion_rel = None
        self._bath = DspBath(
            c,
            self.rate_hz,
            fluid=self.bench.fluid,
            seed=self.bench.seed,
            fault=self.faults.thermal,
        )
        self._motion = MotionState(False, 0.0, float(c.frequency_hz), self.normal_force_n)
        sim.contact_mu_factor = 1.0
        sim.contact_mu_factor_max = 1.0
        if self.bench.fluid is not None:
            mu_max = get_fluid(self.bench.fluid).mu_metal
            sim.contact_mu_factor_max = mu_max / sim.split.contact_mu_ref
        self.samples_sent = 0
        self.samples_dropped = 0
        self._acc = []
        self._acc_n = 0
        self._acc_first = 0
        self._band_since = None
        self._last_host = now
        self.state = State.RUNNING
        self._rebase(now)  # the pace changes to --speed
        if self._first_start is None:
            self._first_start = now
        self.tx.replies.append(Ack(seq, int(Start.TYPE)))
        self.queue_status()
        self.say(f"START t={self.now_s():.4f} k={sim.k} heater={'on' if c.heater_on else 'off'}")

    def _on_start_motion(self, seq: int) -> None:
        c = self.config
        if self.state is not State.RUNNING or c is None:
            self.nack(seq, int(StartMotion.TYPE), ErrorCode.BUSY)
            return
        self.tx.replies.append(Ack(seq, int(StartMotion.TYPE)))
        if self._motion_rel is not None or self._centring is not None:
            return  # already driving or centring
        self.sim.x_limit_m = c.travel_limit_m
        if c.flags & ConfigFlags.CENTRE:
            self._flush_pages(final=True)  # the move (or the drive) starts on a page of its own
            bus = min(c.voltage_limit_v, self.rig.bus_voltage_v)
            self._centring = CentringMove(self.sim, bus, self.sim.k - self._k_start)
            self.say(f"CENTRING t={self.now_s():.4f} {self._centring.describe(self.rate_hz)}")
            if self._centring.needed:
                self.tx.slow.append(self._centring.message())
                self.queue_status()
                return
        self._start_drive(c)

    def _start_drive(self, c: Configure) -> None:
        """The configured controller drives from the next tick (after the centring move)."""
        sim = self.sim
        move, self._centring = self._centring, None
        if move is not None:
            self._flush_pages(final=True)  # the drive starts on a page of its own
            self.tx.slow.append(move.message())
            self.say(f"CENTRED t={self.now_s():.4f} {move.describe(self.rate_hz)}")
        sim.controller = make_controller(
            CONTROLLER_KINDS[c.controller],
            configure_gains(c),
            frequency_hz=c.frequency_hz,
            amplitude_m=c.amplitude_m,
            ramp_s=c.ramp_s,
            bus_voltage_v=min(c.voltage_limit_v, self.rig.bus_voltage_v),
            period_s=self.period_s,
            window="hamming" if c.flags & ConfigFlags.HAMMING_WINDOW else "rect",
            antiwindup=bool(c.flags & ConfigFlags.ANTIWINDUP),
            t0_s=sim.k * self.period_s,
        )
        sim.refresh_substeps()
        self._motion_rel = sim.k - self._k_start
        self._motion = MotionState(True, 0.0, float(c.frequency_hz), self.normal_force_n)
        self._band_since = None
        if self._bath is not None:
            self.tx.slow.append(self._bath.start_motion(self._motion_rel))
        self.queue_status()
        self.say(f"START_MOTION t={self.now_s():.4f} run_t={self._motion_rel * self.period_s:.4f}")

    def _on_stop(self, seq: int) -> None:
        was = self.state
        if self._bath is not None:
            self._bath.heater_off()
        if was in (State.RUNNING, State.STOPPING):
            self._coil_off()
        self.trip_mask = Trip.NONE
        self.state = State.IDLE
        self._rebase(time.monotonic())  # back to real time
        self.tx.replies.append(Ack(seq, int(Stop.TYPE)))
        if was is not State.IDLE:
            self.queue_status()
            self.say(f"STOP t={self.now_s():.4f} from={was.name.lower()} driving={self.driving}")

    def _coil_off(self) -> None:
        """Output off now, travel guard disarmed, last partial page sent."""
        self.controller.stop_drive()
        self.sim.x_limit_m = math.inf
        self._centring = None
        self._flush_pages(final=True)

    def _trip(self, bit: Trip, why: str) -> None:
        if self._bath is not None:
            self._bath.heater_off()
        self._coil_off()
        self.trip_mask |= bit
        self.state = State.TRIPPED
        self.queue_status()
        self.say(f"TRIP {why} t={self.now_s():.4f} driving={self.driving} heater=off")

    def _watchdog(self, now: float) -> None:
        if self.state not in (State.RUNNING, State.STOPPING):
            return
        silent = now - self._last_host
        if silent > self.heartbeat_timeout_s:
            run_t = (self.sim.k - self._k_start) * self.period_s
            self._trip(Trip.HEARTBEAT_LOST, "heartbeat_lost")
            self.say(
                f"HEARTBEAT_LOST t={self.now_s():.4f} run_t={run_t:.4f} "
                f"silent_ms={silent * 1000:.1f} timeout_ms={self.heartbeat_timeout_s * 1000:.0f} "
                f"driving={self.driving}"
            )

    # -- simulating and streaming -------------------------------------------------------
    def _simulate(self, now: float) -> None:
        speed = self.speed
        if speed is None:  # as fast as the link drains: 20 chunks a pass, none when backlogged
            self._rebase(now)
            if self.tx.page_bytes <= MAX_SPEED_BACKLOG_BYTES:
                for _ in range(20):
                    self._run_chunk(CHUNK_TICKS)
            return
        rate = self.rate_hz * speed
        due = self._k0 + int((now - self._wall0) * rate) - self.sim.k
        if due > 0.1 * rate:  # more than 100 ms behind: count it and re-base
            self.overruns += 1
            self._rebase(now)
            due = CHUNK_TICKS
        while due > 0:
            n = min(due, CHUNK_TICKS)
            self._run_chunk(n)
            due -= n

    def _run_chunk(self, n: int) -> None:
        sim = self.sim
        k0 = sim.k
        streaming = self.state is State.RUNNING
        bath = self._bath_step(n) if streaming else None  # as the simulated rig: bench, then run
        move = self._centring
        block = move.run(sim, n) if move is not None else sim.run(n)
        if not streaming or bath is None:
            return
        d = block.data
        if self._motion.driving and block.n:
            m = self._motion
            self._motion = MotionState(
                True, float(d[OUT_AMP][-1]), m.frequency_hz, m.normal_force_n
            )
        rel = np.arange(k0, k0 + block.n) - self._k_start
        dec = self.decimation
        keep = rel % dec == 0
        if np.any(keep):
            rec = np.empty(int(np.count_nonzero(keep)), dtype=SAMPLE_DTYPE)
            counts = np.rint(d[OUT_XM][keep] / POSITION_COUNT_M)
            rec["position_counts"] = np.clip(counts, -(2**31), 2**31 - 1)
            rec["voltage_v"] = d[OUT_U][keep]
            rec["friction_n"] = block.friction_sensor_n[keep]
            rec["normal_force_n"] = block.normal_force_sensor_n[keep]
            rec["amplitude_m"] = d[OUT_AMP][keep]
            rec["contact_potential_v"] = bath.contact_potential_v[: block.n][keep]
            if self._acc_n == 0:
                self._acc_first = int(rel[keep][0])
            self._acc.append(rec)
            self._acc_n += rec.shape[0]
        if block.trip_code != TRIP_NONE:
            bit = Trip.TRAVEL if block.trip_code == TRIP_TRAVEL else Trip.INTERNAL
            self._trip(bit, "travel" if bit == Trip.TRAVEL else "internal")
            return
        if bath.trip is not None:
            self._trip(bath.trip, bath.why)
            values = " ".join(f"{k}={v:.4f}" for k, v in bath.values.items())
            self.say(f"BATH_TRIP {bath.why} {values}")
            return
        if self._band_check(rel, d[OUT_AMP]):
            self._trip(Trip.AMPLITUDE_BAND, "amplitude_band")
            return
        if move is not None and move.done and self.config is not None:
            self._start_drive(self.config)
        self._flush_pages(final=False)

    def _bath_step(self, n: int) -> BathStep:
        """Advance the bath over ``n`` ticks (queue its SLOW messages); the fluid's contact
        friction goes to the plant's contact share, as on the simulated rig."""
        bath = self._bath
        if bath is None:
            return BathStep([], np.full(n, np.nan), None)
        step = bath.advance(n, self._motion)
        if step.contact_mu is not None:
            self.sim.contact_mu_factor = step.contact_mu / self.sim.split.contact_mu_ref
        self.tx.slow.extend(step.slow)
        return step

    def _band_check(self, rel: np.ndarray, amp: np.ndarray) -> bool:
        """Closed loop only: True when the amplitude has been out of band for 0.5 s."""
        c = self.config
        if c is None or c.controller == ControllerCode.OPEN_LOOP or self._motion_rel is None:
            return False
        start = self._motion_rel + round((c.ramp_s + BAND_SETTLE_S) * self.rate_hz)
        sel = rel >= start
        if not np.any(sel):
            return False
        band = max(0.5 * c.amplitude_m, BAND_MIN_M)
        out = np.abs(amp[sel] - c.amplitude_m) > band
        ticks = rel[sel]
        if not out[-1]:
            self._band_since = None
            return False
        inside = np.flatnonzero(~out)
        if inside.size:
            self._band_since = int(ticks[inside[-1] + 1])
        elif self._band_since is None:
            self._band_since = int(ticks[0])
        return (int(ticks[-1]) - self._band_since) * self.period_s >= BAND_DWELL_S

    def _flush_pages(self, *, final: bool) -> None:
        """Queue full pages (and, if ``final``, the last partial one)."""
        if self._acc_n == 0:
            return
        per_page = samples_per_page(self.decimation, self.rate_hz)
        if self._acc_n < per_page and not final:
            return
        rec = np.concatenate(self._acc) if len(self._acc) > 1 else self._acc[0]
        first = self._acc_first
        dec = self.decimation
        j = 0
        while rec.shape[0] - j >= per_page or (final and j < rec.shape[0]):
            part = rec[j : j + per_page]
            page = Samples(first + j * dec, dec, part)
            if self.tx.push_page(page):
                self.samples_sent += page.count
            else:
                self.samples_dropped += page.count
            j += part.shape[0]
        rest = rec[j:]
        self._acc = [rest] if rest.shape[0] else []
        self._acc_n = int(rest.shape[0])
        self._acc_first = first + j * dec

    # -- transmitting -------------------------------------------------------------------
    def _encode(self, msg: Message) -> bytes:
        """Wire bytes with the next seq; another ``--protocol-version`` patches the header."""
        seq = self._seq
        self._seq = next_seq(seq)
        version = self.faults.protocol_version
        if version == PROTOCOL_VERSION or isinstance(msg, Hello):
            return encode_frame(msg, seq)
        raw = bytearray(encode_raw_frame(msg, seq)[:-CRC_LEN])
        raw[0] = version & 0xFF
        raw += crc32(raw).to_bytes(4, "little")
        return cobs_encode(raw) + b"\x00"

    def _transmit(self, now: float) -> None:
        speed = self.speed
        rate = self.baud / 10.0 * (1e6 if speed is None else max(1.0, speed))
        cap = max(2.0 * MAX_WIRE_FRAME_LEN, 0.02 * rate)
        self._budget = min(self._budget + (now - self._tx_last) * rate, cap)
        self._budget = max(self._budget, 0.0)
        self._tx_last = now
        if not self._booted:
            garbage_for = self.faults.garbage_at_connect_s
            if now - self._boot < garbage_for:
                n = int(min(self._budget, 4096))
                if n > 0:
                    self.bytes_sent += self.transport.write(self.rng.bytes(n))
                    self._budget -= n
                return
            self._booted = True
            self._inflight = b"\x00"  # a delimiter first: the host discards what it had
            self.tx.hello.append(self.hello())
            self.say(
                f"BOOT t={self.now_s():.4f} firmware={self.firmware_id!r} "
                f"protocol={self.faults.protocol_version} rate_hz={self.rate_hz}"
            )
        while self._budget >= 1.0:
            if not self._inflight:
                msg = self.tx.pop()
                if msg is None:
                    return
                frame = self._encode(msg)
                self.frames_sent += 1
                if self.faults.drop_fraction > 0 and self.rng.random() < self.faults.drop_fraction:
                    continue
                self._inflight = corrupt(frame, self.faults.corrupt_fraction, self.rng)
            n = self.transport.write(self._inflight[: int(self._budget)])
            if n <= 0:
                return
            self.bytes_sent += n
            self._budget -= n
            self._inflight = self._inflight[n:]
