"""The real rig: the ``Rig`` contract over the serial link to the DSP (docs/dsp-protocol.md).

The DSP runs the 10 kHz loop and the bath heater; this driver configures it (with the bath
setpoint, protocol v2), starts the test (START: streaming and heating), drives the coil
(START_MOTION), stops it (STOP: coil and heater off) and hands out its samples and slow rows.
It is built of two parts: :mod:`server.devices.dsp.link` (the session: port, reader
and heartbeat threads, commands, reconnect, counters) and :mod:`server.devices.dsp.blocks`
(the pages of a run -> :class:`SampleBlock` s). It speaks only through the one codec,
:mod:`server.devices.dsp.protocol`. ``poll(timeout)`` (the server's control worker) takes
queued pages and returns a block; it waits at most ``timeout`` on a condition variable and
never on the port.

Link loss (a port error or EOF, e.g. the emulator killed): the reader latches a trip
``link_lost`` at once; the next ``poll`` returns it on a block (within one poll, ~20 ms), on a
block of zero rows if no page is left to carry it. The link then reconnects, but never restarts
a run: a DSP found driving without a host run is sent STOP.
"""

from __future__ import annotations

import math
import time
from dataclasses import replace

from server.controllers.gains import ControllerKind, validate_gains
from server.devices.dsp import protocol as P
from server.devices.dsp.blocks import PageStream, StreamLimits, trip_reason
from server.devices.dsp.link import DspLink, LinkDown, LinkSettings, log
from server.devices.rig import DriveConfig, RigError, RigHealth, RigInfo, SampleBlock
from server.devices.sim.thermal import HARD_LIMIT_C, HeaterLoop

#: Heater PI gains sent in CONFIGURE: the defaults of the simulated rig's loop (thermal.py).
_HEATER_DEFAULTS = HeaterLoop()


def build_configure(
    config: DriveConfig,
    *,
    heartbeat_timeout_ms: int = 500,
    decimation: int = 1,
    temperature_limit_c: float = HARD_LIMIT_C,
) -> P.Configure:
    """The CONFIGURE message for ``config``: gains completed with their defaults, SI units;
    ``config.fluid_temperature_c`` (°C, None = heater off) is the heater setpoint, with the
    hard over-temperature limit ``temperature_limit_c`` (°C) and the heater loop's gains.

    Raises :class:`RigError` when the host already knows the DSP would refuse it (gains out of
    range, open loop without a voltage, a field outside the table of section 8.2).
    """
    kind = ControllerKind(config.controller)
    code = P.CONTROLLER_CODES.get(kind)
    if code is None:
        raise RigError(f"controller {kind.value!r} cannot run on the DSP")
    if kind is ControllerKind.OPEN_LOOP and config.voltage_amplitude_v is None:
        raise RigError("open-loop drive needs voltage_amplitude_v")
    try:
        gains: dict[str, float] = validate_gains(
            kind, config.gains, config.voltage_amplitude_v
        ).model_dump()
    except ValueError as exc:
        raise RigError(f"gains refused: {exc}") from exc
    flags = P.ConfigFlags.ANTIWINDUP
    if config.window == "hamming":
        flags |= P.ConfigFlags.HAMMING_WINDOW
    setpoint = config.fluid_temperature_c
    if setpoint is not None:
        flags |= P.ConfigFlags.HEATER
    try:
        return P.Configure(
            controller=code,
            frequency_hz=config.frequency_hz,
            amplitude_m=config.amplitude_m,
            kp=gains.get("kp", 0.0),
            ki=gains.get("ki", 0.0),
            kpb=gains.get("kpb", 0.0),
            kib=gains.get("kib", 0.0),
            voltage_amplitude_v=gains.get("voltage_amplitude_v", 0.0),
            ramp_s=config.ramp_s,
            travel_limit_m=config.travel_limit_m,
            voltage_limit_v=config.bus_voltage_v,
            heartbeat_timeout_ms=heartbeat_timeout_ms,
            decimation=decimation,
            flags=flags,
            heater_setpoint_c=0.0 if setpoint is None else setpoint,
            temperature_limit_c=temperature_limit_c,
            heater_kp_per_k=_HEATER_DEFAULTS.kp_per_k,
            heater_ti_s=_HEATER_DEFAULTS.ti_s,
        )
    except P.ProtocolError as exc:
        raise RigError(f"configuration refused by the host: {exc}") from exc


class SerialDspRig(DspLink):
    """``Rig`` over a pyserial URL: a device path, a pty path or ``socket://host:port``.

    Settings: :class:`LinkSettings` (port, handshake, command and heartbeat timeouts) and
    :class:`StreamLimits` (page queue, loss and no-page limits of a run); ``decimation`` is
    sent in CONFIGURE.
    """

    def __init__(
        self,
        url: str,
        *,
        rig_id: str = "dsp-1",
        decimation: int = 1,
        baudrate: int | None = None,
        heartbeat_timeout_ms: int | None = None,
        connect_timeout_s: float | None = None,
        link: LinkSettings | None = None,
        limits: StreamLimits | None = None,
    ) -> None:
        """``link`` and ``limits`` hold every setting; the three keywords override the most
        used ones (``hfrr serve`` sets the first two from HFRR_SERIAL_*)."""
        base = link or LinkSettings()
        settings = replace(
            base,
            baudrate=base.baudrate if baudrate is None else baudrate,
            heartbeat_timeout_ms=heartbeat_timeout_ms or base.heartbeat_timeout_ms,
            connect_timeout_s=connect_timeout_s or base.connect_timeout_s,
        )
        super().__init__(url, settings)
        self.rig_id = rig_id
        self.decimation = decimation
        self.limits = limits or StreamLimits()
        self._stream = PageStream(self.limits)
        self._config: P.Configure | None = None
        self._start_requested = False
        self._streaming = False
        self._driving = False
        self._driving_unknown_until = 0.0
        self._run_live = False
        self._last_page: float | None = None  # monotonic s of the last SAMPLES page of a run
        self._stop_at = 0.0  # monotonic s of the last STOP ACK

    # -- Rig contract -------------------------------------------------------------------
    def connect(self) -> RigInfo:
        """Open the port, get a HELLO (requesting it), check the version; idempotent.

        Raises :class:`RigError` (and leaves nothing running) when the port cannot be opened,
        no HELLO arrives within ``connect_timeout_s`` (garbage, wrong port or baud rate) or
        the DSP speaks another protocol version.
        """
        with self._lock:
            if self._connected and self._hello is not None:
                return self._info(self._hello)
        self.close()
        with self._lock:
            self._stream.reset_clock()
        self._open_link()
        return self._info(self._handshake())

    def configure(self, config: DriveConfig) -> None:
        """Send CONFIGURE and wait for its ACK (NACK -> RigError naming the error code).

        A trip latched on the DSP (the server's latch has been acknowledged by then) is
        cleared with STOP first; the coil is off in TRIPPED anyway. Simulation options
        (``config.simulation``) mean nothing to a real rig: they are ignored, with a note.
        """
        if config.simulation is not None:
            log.info("serial rig: simulation options ignored (a real rig has no scenario)")
        msg = build_configure(
            config,
            heartbeat_timeout_ms=self.settings.heartbeat_timeout_ms,
            decimation=self.decimation,
        )
        with self._lock:
            self._require_link()
            if self._streaming or self._start_requested:
                raise RigError("rig is driving; stop it first")
            hello = self._hello
            status = self._status
        if hello is not None and not hello.capabilities & P.controller_capability(msg.controller):
            kind = ControllerKind(config.controller)
            raise RigError(f"DSP firmware {hello.firmware_id!r} has no {kind.value} controller")
        if hello is not None and msg.heater_on and not hello.capabilities & P.Capability.HEATER:
            raise RigError(
                f"DSP firmware {hello.firmware_id!r} has no bath heater; "
                f"fluid_temperature_c={config.fluid_temperature_c} cannot be held"
            )
        if hello is not None and hello.capabilities & P.Capability.CENTRING:
            msg = replace(msg, flags=msg.flags | P.ConfigFlags.CENTRE)  # centre before drive
        if status is not None and status.state in (P.State.TRIPPED, P.State.STOPPING):
            log.info("clearing the DSP's latched state %s before CONFIGURE", status.state.name)
            self._command(P.Stop(), on_ack=self._stop_acked)
        self._command(msg)
        with self._lock:
            self._config = msg

    def start(self) -> None:
        """Send START; on ACK the test streams (samples, slow rows) and heats, the coil not
        driven. A lost ACK is settled with a STATUS request."""
        with self._lock:
            self._require_link()
            if self._config is None:
                raise RigError("not configured")
            if self._streaming:
                raise RigError("already started")
            self._start_requested = True
        try:
            self._command(P.Start(), on_ack=self._begin_streaming, resolve=self._resolve_start)
        except BaseException:
            with self._lock:
                self._start_requested = False
            self.stop()  # the DSP may have started after all: make sure it does not drive
            raise
        with self._lock:
            self._start_requested = False

    def start_motion(self) -> None:
        """Send START_MOTION: the DSP drives the coil from its next tick (ACK; RigError on a
        NACK, e.g. ``busy`` when the test is not streaming)."""
        with self._lock:
            self._require_link()
            if not self._streaming:
                raise RigError("not started")
        self._command(P.StartMotion(), on_ack=self._motion_acked)

    def stop(self) -> None:
        """Send STOP and wait for its ACK; never raises, safe in every state.

        Without an ACK after ``command_attempts`` tries, the host goes silent (sends nothing
        at all) for 1.5 x the DSP's heartbeat timeout, so that the DSP's watchdog switches
        the coil off on its own; ``stop_unacked`` counts it.
        """
        with self._lock:
            self._start_requested = False
            link = self._port is not None and self._connected
            silenced = time.monotonic() < self._silent_until
            if not link or silenced:
                # no link: the DSP's watchdog stops the coil (it gets no heartbeats either)
                self._end_streaming()
                return
        log.info("sending STOP to the DSP")
        try:
            self._command(P.Stop(), on_ack=self._stop_acked)
        except RigError as exc:
            with self._lock:
                self._end_streaming()
                if self._port is None:
                    return  # lost meanwhile: the watchdog takes over
                self._c["stop_unacked"] += 1
                silence_s = 1.5 * self.settings.heartbeat_timeout_ms / 1000
                self._silent_until = time.monotonic() + silence_s
            log.error(
                "STOP not acknowledged (%s); silencing the link so that the DSP's watchdog "
                "switches the coil off",
                exc,
            )

    def poll(self, timeout_s: float) -> SampleBlock | None:
        """The next block of consecutive samples (SI), or None after ``timeout_s``."""
        deadline = time.monotonic() + max(0.0, timeout_s)
        with self._cond:
            while True:
                block = self._stream.take_block()
                if block is not None:
                    return block
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return None
                self._cond.wait(remaining)

    def health(self) -> RigHealth:
        """Link state, samples, and every counter (decoder + link + pages + DSP STATUS)."""
        now = time.monotonic()
        with self._lock:
            ref = self._last_page if self._streaming else self._last_frame
            age = None if ref is None else now - ref
            fresh = self._last_frame is not None and now - self._last_frame < 1.0
            connected = self._connected and self._port is not None and fresh
            counters = self._link_counters()
            stream = self._stream
            counters["samples_lost"] = stream.samples_lost
            counters["pages_dropped"] = stream.pages_dropped
            counters["queued_pages"] = stream.queued
            counters["slow_rows"] = stream.slow_rows
            st = self._status
            counters["dsp_state"] = int(st.state) if st is not None else -1
            counters["dsp_trip_mask"] = int(st.trip_mask) if st is not None else 0
            driving = self._driving or now < self._driving_unknown_until
            if st is not None and now - self._status_at < 0.5 and self._status_at > self._stop_at:
                driving = driving or bool(st.flags & P.StatusFlags.OUTPUT_ACTIVE)
            return RigHealth(
                connected=connected,
                driving=driving,
                samples=stream.samples,
                blocks=stream.blocks,
                overruns=stream.pages_dropped,
                last_sample_age_s=age,
                lag_s=stream.lag_s,
                counters=counters,
            )

    def close(self) -> None:
        """Stop the DSP, stop the threads, close the port."""
        if self._threads:
            self.stop()
        self.close_link()

    def info(self) -> RigInfo:
        """Identity from the last HELLO (RigError before the first one)."""
        with self._lock:
            hello = self._hello
        if hello is None:
            raise RigError("not connected")
        return self._info(hello)

    def _info(self, hello: P.Hello) -> RigInfo:
        return RigInfo(
            kind="serial-dsp",
            rig_id=self.rig_id,
            sample_rate_hz=float(hello.sample_rate_hz),
            firmware=hello.firmware_id,
            controllers=[
                kind.value
                for kind, code in P.CONTROLLER_CODES.items()
                if hello.capabilities & P.controller_capability(code)
            ],
        )

    # -- run state (lock held) ----------------------------------------------------------
    def _rate(self) -> float:
        return float(self._hello.sample_rate_hz) if self._hello is not None else 10_000.0

    def _begin_streaming(self) -> None:
        now = time.monotonic()
        rate = self._rate()
        self._stream.begin(self._config, rate, math.ceil((now - self._clock0) * rate))
        self._streaming = True
        self._driving = False
        self._run_live = False
        self._last_page = now
        self._cond.notify_all()

    def _motion_acked(self) -> None:
        self._driving = True
        self._stream.motion_acked()

    @property
    def motion_t_s(self) -> float | None:
        """Rig time ``t_s`` of this run's motion start, from the DSP's SLOW (None before)."""
        with self._lock:
            return self._stream.motion_t_s

    def _stop_acked(self) -> None:
        self._stop_at = time.monotonic()
        self._end_streaming()

    def _end_streaming(self) -> None:
        self._streaming = False
        self._driving = False
        self._cond.notify_all()

    def _set_trip(self, reason: str, values: dict[str, float]) -> None:
        if self._stream.set_trip(reason, values):
            log.warning("trip %s %s", reason, values)
        self._cond.notify_all()

    def _resolve_start(self) -> bool:
        """(no lock) Ask for a STATUS: True if the DSP is running this START (ACK lost)."""
        try:
            self._send(P.Heartbeat(P.HeartbeatFlags.REQUEST_STATUS))
        except LinkDown:
            return False
        with self._lock:
            self._wait_status(self.settings.ack_timeout_s)
            return self._streaming

    # -- link hooks (lock held) ---------------------------------------------------------
    def _run_active_locked(self) -> bool:
        return self._start_requested or self._streaming

    def _on_samples_locked(self, msg: P.Samples, now: float) -> None:
        if not self._streaming:
            return  # a page of a run that has ended (or not begun): not ours
        self._run_live = True
        self._last_page = now
        self._stream.add(msg, now, self._decoder.crc_errors)
        if self._stream.trip is not None:
            self._cond.notify_all()

    def _on_slow_locked(self, msg: P.Slow, now: float) -> None:
        if self._streaming:
            self._stream.add_slow(msg)

    def _on_centring_locked(self, msg: P.Centring) -> None:
        if self._streaming:
            self._stream.add_centring(msg)
            self._cond.notify_all()

    def _on_run_status_locked(self, msg: P.Status, now: float) -> None:
        if self._streaming:
            self._c["dsp_samples_dropped"] = msg.samples_dropped
        if msg.state == P.State.RUNNING and self._start_requested and not self._streaming:
            self._begin_streaming()  # the START's ACK was lost; the DSP runs it
        if msg.state == P.State.RUNNING:
            self._run_live = True
        if msg.state == P.State.TRIPPED and self._streaming and self._run_live:
            # STATUS overtakes the last page (section 10.2), so no position is quoted here
            self._set_trip(trip_reason(msg.trip_mask), {"dsp_trip_mask": float(int(msg.trip_mask))})
            self._driving = False

    def _on_link_lost_locked(self, now: float) -> None:
        if self._streaming or self._start_requested:
            values = {"no_data_for_s": round(now - self._last_rx, 4)}
            if self._last_page is not None:
                values["last_page_age_s"] = round(now - self._last_page, 4)
            self._set_trip("link_lost", values)
            self._driving_unknown_until = now + self.settings.heartbeat_timeout_ms / 1000.0
        self._end_streaming()

    def _on_dsp_reset_locked(self) -> None:
        if self._streaming:
            self._set_trip("dsp_reset", {})
            self._end_streaming()

    def _check_starved_locked(self, now: float) -> bool:
        last = self._last_page
        if not self._streaming or last is None or now - last <= self.limits.stream_timeout_s:
            return False
        silent = round(now - last, 4)
        self._set_trip("link_lost", {"no_samples_for_s": silent})
        log.error("no samples for %.1f s while running; stopping the DSP", silent)
        return True
