"""The host's session with the DSP over one serial port: transport, threads, commands, counters.

:class:`DspLink` owns the pyserial port and the one :class:`FrameDecoder`; it knows nothing of
runs or sample blocks (``serial_rig.SerialDspRig`` builds on it through a few hooks).

* the **reader** thread owns ``port.read``: it feeds the decoder, pairs ACK/NACK with the
  commands waiting for them and hands SAMPLES and STATUS to the hooks; on a port error or EOF it
  runs the link-loss path and then reopens the port every 0.2 s .. 2 s (doubling), redoing the
  handshake (HELLO, version check);
* the **heartbeat** thread sends HEARTBEAT every ``heartbeat_timeout_ms / 4`` (125 ms), with
  ``REQUEST_HELLO | REQUEST_STATUS`` while a handshake is pending, and reopens a port that has
  been silent for ``dead_link_s``;
* commands (CONFIGURE, START, START_MOTION, STOP) wait ``ack_timeout_s`` per attempt for
  their ACK.

See docs/dsp-protocol.md, "Serial rig", for the policy, counters and timeouts.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Final

import serial

from server.devices.dsp.protocol import (
    DEFAULT_BAUD,
    DEFAULT_HEARTBEAT_TIMEOUT_MS,
    LAYOUTS,
    Ack,
    Centring,
    Configure,
    ErrorCode,
    FrameDecoder,
    Heartbeat,
    HeartbeatFlags,
    Hello,
    Message,
    MsgType,
    Nack,
    ProtocolError,
    Samples,
    Slow,
    Start,
    StartMotion,
    State,
    Status,
    Stop,
    check_hello,
    encode_frame,
    next_seq,
)
from server.devices.rig import RigError

log = logging.getLogger("hfrr.serial_dsp")

READ_CHUNK: Final = 65536  # bytes asked of one port.read
RECONNECT_MIN_S: Final = 0.2
RECONNECT_MAX_S: Final = 2.0
#: The link's own counters (the decoder's and the page stream's are added in ``health``).
LINK_COUNTERS: Final = (
    "bytes_received",
    "bytes_skipped_at_open",
    "reconnects",
    "link_losses",
    "nacks",
    "ack_timeouts",
    "stop_unacked",
    "heartbeats_sent",
    "unmatched_replies",
    "unexpected_frames",
    "dsp_resets",
    "dsp_rx_errors",
    "dsp_samples_dropped",
    "dsp_stops_forced",
)


@dataclass(frozen=True)
class LinkSettings:
    """Port and timing of the link (s unless named ``_ms``; docs/dsp-protocol.md 15.1).

    ``heartbeat_timeout_ms`` is the DSP's watchdog (sent in CONFIGURE; heartbeats go every
    quarter of it); ``dead_link_s``: no byte at all for that long with the port open -> the
    port is reopened (the DSP sends STATUS at 10 Hz, so silence means a dead adapter or DSP).
    """

    baudrate: int = DEFAULT_BAUD
    heartbeat_timeout_ms: int = DEFAULT_HEARTBEAT_TIMEOUT_MS
    connect_timeout_s: float = 3.0
    ack_timeout_s: float = 0.25
    command_attempts: int = 3
    read_timeout_s: float = 0.01
    dead_link_s: float = 3.0

    def __post_init__(self) -> None:
        if self.heartbeat_timeout_ms < 20:
            raise ValueError("heartbeat_timeout_ms must be >= 20")

    @property
    def heartbeat_period_s(self) -> float:
        """Interval between heartbeats, s."""
        return self.heartbeat_timeout_ms / 4000.0


class LinkDown(Exception):
    """Nothing can be sent: the port is closed (lost, or being reopened) or silenced."""


@dataclass
class _Pending:
    """A command waiting for its ACK or NACK (paired by the header seq it was sent with)."""

    seq: int
    msg_type: MsgType
    on_ack: Callable[[], None] | None = None
    event: threading.Event = field(default_factory=threading.Event)
    reply: Ack | Nack | None = None


def field_at(msg: Message, offset: int) -> str:
    """Name of the payload field at ``offset`` (for NACK bad_value messages)."""
    layout = LAYOUTS.get(msg.TYPE.name)
    name = layout.field_at(offset) if layout is not None else None
    return name or "?"


class DspLink:
    """The session with one DSP on a pyserial URL: a device path, a pty path or
    ``socket://host:port``. Subclasses supply :meth:`stop` and the ``_on_*_locked`` hooks."""

    def __init__(self, url: str, settings: LinkSettings) -> None:
        self.url = url
        self.settings = settings
        self._lock = threading.Lock()
        self._cond = threading.Condition(self._lock)
        self._status_event = threading.Condition(self._lock)
        self._wlock = threading.Lock()  # one writer at a time; owns the host seq counter
        self._closing = threading.Event()
        self._threads: list[threading.Thread] = []
        self._port: serial.SerialBase | None = None
        self._decoder = FrameDecoder()
        self._sync_at_open = True
        self._tx_seq = 0
        self._pending: dict[int, _Pending] = {}
        self._hello: Hello | None = None
        self._hello_event = threading.Event()
        self._handshake_error: str | None = None
        self._awaiting_hello = False
        self._connected = False
        self._silent_until = 0.0
        self._clock0 = time.monotonic()
        self._last_rx = 0.0  # monotonic s of the last byte received
        self._last_frame: float | None = None  # ... of the last good frame
        self._status: Status | None = None
        self._status_at = 0.0
        self._last_stop_sent = 0.0
        self._c: dict[str, int] = dict.fromkeys(LINK_COUNTERS, 0)

    # -- hooks (lock held unless said otherwise) ----------------------------------------
    def stop(self) -> None:
        """Stop the DSP (no lock held); the rig defines it."""
        raise NotImplementedError

    def _run_active_locked(self) -> bool:
        """A host run is being started or streams."""
        return False

    def _on_samples_locked(self, msg: Samples, now: float) -> None:
        """A SAMPLES page arrived."""

    def _on_slow_locked(self, msg: Slow, now: float) -> None:
        """A SLOW message arrived."""

    def _on_run_status_locked(self, msg: Status, now: float) -> None:
        """A STATUS arrived (after the link has recorded it)."""

    def _on_centring_locked(self, msg: Centring) -> None:
        """A CENTRING message arrived (the move before the drive started or ended)."""

    def _on_link_lost_locked(self, now: float) -> None:
        """The port failed; the link state is already down."""

    def _on_dsp_reset_locked(self) -> None:
        """An unsolicited HELLO: the DSP rebooted."""

    def _check_starved_locked(self, now: float) -> bool:
        """True when a running test has had no page for too long (the rig then stops)."""
        return False

    # -- opening and closing ------------------------------------------------------------
    def _open_link(self) -> None:
        """Open the port and start the threads (RigError if the port cannot be opened)."""
        self._closing.clear()
        with self._lock:  # a fresh link: nothing of a previous attempt is carried over
            self._decoder = FrameDecoder()
            self._c = dict.fromkeys(self._c, 0)
            self._hello = None
            self._status = None
            self._last_frame = None
            self._silent_until = 0.0
            self._clock0 = time.monotonic()
        try:
            port = self._open()
        except (serial.SerialException, OSError, ValueError) as exc:
            raise RigError(f"cannot open the DSP port {self.url!r}: {exc}") from exc
        with self._lock:
            self._port = port
            self._begin_handshake()
        self._threads = [
            threading.Thread(target=self._reader, name="hfrr-dsp-reader", daemon=True),
            threading.Thread(target=self._heartbeats, name="hfrr-dsp-heartbeat", daemon=True),
        ]
        for t in self._threads:
            t.start()

    def _handshake(self) -> Hello:
        """Request and wait for the first HELLO, check it; RigError (link closed) if not."""
        self._request_hello()
        timeout = self.settings.connect_timeout_s
        got = self._hello_event.wait(timeout)
        with self._lock:
            hello, error = self._hello, self._handshake_error
            counters = self._decoder.counters()
            nbytes = self._c["bytes_received"]
        if not got or hello is None:
            self.close_link()
            raise RigError(
                f"no HELLO from a DSP on {self.url!r} within {timeout:.1f} s: "
                f"received {nbytes} bytes but no valid frame ({counters['crc_errors']} CRC "
                f"errors, {counters['framing_errors']} framing errors, "
                f"{counters['bytes_discarded']} bytes discarded); is it the DSP's port and "
                f"baud rate ({self.settings.baudrate}), and is the DSP running?"
            )
        if error is not None:
            self.close_link()
            raise RigError(f"the DSP on {self.url!r} is incompatible: {error}")
        self._settle_after_handshake()
        log.info("connected to %s on %s", hello.firmware_id, self.url)
        return hello

    def close_link(self) -> None:
        """Stop the threads and close the port (does not stop the DSP)."""
        self._closing.set()
        with self._wlock, self._lock:
            port, self._port = self._port, None
            self._connected = False
        if port is not None:
            try:
                port.close()
            except Exception:  # closing a dead port may fail; it is closed either way
                log.debug("closing the port failed", exc_info=True)
        for t in self._threads:
            if t is not threading.current_thread():
                t.join(2.0)
        self._threads = []

    def _open(self) -> serial.SerialBase:
        s = self.settings
        port = serial.serial_for_url(
            self.url, baudrate=s.baudrate, timeout=s.read_timeout_s, write_timeout=0.5
        )
        with contextlib.suppress(serial.SerialException, OSError, NotImplementedError):
            port.reset_input_buffer()  # stale bytes queued while nobody listened
        self._decoder.feed(b"\x00")  # end whatever partial frame the previous link left
        self._last_rx = time.monotonic()
        self._sync_at_open = True  # the port may open mid-frame: skip to the first 0x00
        return port

    # -- handshake ----------------------------------------------------------------------
    def _begin_handshake(self) -> None:
        """(lock held) Wait for a HELLO on the freshly opened port."""
        self._hello_event.clear()
        self._handshake_error = None
        self._awaiting_hello = True
        self._connected = False

    def _request_hello(self) -> None:
        with contextlib.suppress(LinkDown):
            self._send(Heartbeat(HeartbeatFlags.REQUEST_HELLO | HeartbeatFlags.REQUEST_STATUS))

    def _wait_status(self, timeout_s: float) -> Status | None:
        """(lock held) Wait up to ``timeout_s`` for a STATUS newer than now; the last one."""
        since = self._status_at
        deadline = time.monotonic() + timeout_s
        while self._status_at == since and time.monotonic() < deadline:
            self._status_event.wait(max(0.0, deadline - time.monotonic()))
        return self._status

    def _settle_after_handshake(self) -> None:
        """After a HELLO: get a STATUS; a DSP that drives without a host run gets STOP."""
        with self._lock:
            st = self._wait_status(0.5)
        if st is not None and st.state in (State.RUNNING, State.STOPPING):
            log.warning("the DSP was %s at connect; stopping it", st.state.name)
            self.stop()

    def _on_hello(self, seq: int, msg: Hello) -> None:
        """(lock held) A HELLO: the answer to a handshake, or the DSP rebooted (seq 0)."""
        if not self._awaiting_hello:
            if seq != 0:
                return  # a second answer to one of our requests
            self._c["dsp_resets"] += 1
            log.warning("unsolicited HELLO from %s: the DSP was reset", msg.firmware_id)
            self._on_dsp_reset_locked()
        self._hello = msg
        self._awaiting_hello = False
        try:
            check_hello(msg)
        except ProtocolError as exc:
            self._handshake_error = str(exc)
            self._connected = False
            log.error("incompatible DSP on %s: %s", self.url, exc)
        else:
            self._handshake_error = None
            if not self._connected and self._c["link_losses"] > 0:
                self._c["reconnects"] += 1
                log.warning("link to the DSP re-established (run not restarted)")
            self._connected = True
        self._hello_event.set()

    # -- threads ------------------------------------------------------------------------
    def _reader(self) -> None:
        delay = RECONNECT_MIN_S
        while not self._closing.is_set():
            port = self._port
            if port is None:
                if self._closing.wait(delay):
                    return
                delay = min(RECONNECT_MAX_S, 2 * delay)
                self._try_reopen()
                continue
            try:
                data = port.read(READ_CHUNK)
            except Exception as exc:  # port error, EOF, closed under us: the link is lost
                if self._closing.is_set():
                    return
                self._on_link_lost(f"{type(exc).__name__}: {exc}")
                delay = RECONNECT_MIN_S
                continue
            if data:
                delay = RECONNECT_MIN_S
                self._on_bytes(data)
            with self._lock:
                # a failed re-handshake drops the port and retries; connect() reports its own
                incompatible = self._handshake_error is not None and self._port is port
                reconnecting = self._c["link_losses"] > 0
            if incompatible and reconnecting:
                self._drop_port(port)

    def _try_reopen(self) -> None:
        try:
            port = self._open()
        except (serial.SerialException, OSError, ValueError) as exc:
            log.debug("reopen of %s failed: %s", self.url, exc)
            return
        with self._wlock, self._lock:
            if self._closing.is_set():
                port.close()
                return
            self._port = port
            self._begin_handshake()
        log.info("port %s reopened; waiting for HELLO", self.url)
        self._request_hello()

    def _drop_port(self, port: serial.SerialBase) -> None:
        with self._wlock, self._lock:
            if self._port is port:
                self._port = None
                self._connected = False
        _close_quietly(port, "closing the port failed")

    def _on_link_lost(self, why: str) -> None:
        now = time.monotonic()
        with self._wlock, self._lock:
            port, self._port = self._port, None
            was_connected = self._connected
            self._connected = False
            self._c["link_losses"] += 1
            self._on_link_lost_locked(now)
            for p in self._pending.values():
                p.event.set()  # wake waiters: no reply will come
            self._cond.notify_all()
        if port is not None:
            _close_quietly(port, "closing the lost port failed")
        if was_connected:
            log.error("link to the DSP on %s lost: %s", self.url, why)

    def _heartbeats(self) -> None:
        while not self._closing.wait(self.settings.heartbeat_period_s):
            now = time.monotonic()
            with self._lock:
                port = self._port
                awaiting = self._awaiting_hello
                stale = port is not None and now - self._last_rx > self.settings.dead_link_s
                starved = self._check_starved_locked(now)
            if starved:
                self.stop()
            if port is None:
                continue
            if stale:
                log.error(
                    "no byte from the DSP for %.1f s; reopening the port", self.settings.dead_link_s
                )
                # the reader's read then fails and runs the link-loss path
                _close_quietly(port, "closing the stale port failed")
                continue
            flags = HeartbeatFlags.NONE
            if awaiting:
                flags = HeartbeatFlags.REQUEST_HELLO | HeartbeatFlags.REQUEST_STATUS
            with contextlib.suppress(LinkDown):
                self._send(Heartbeat(flags))
                with self._lock:
                    self._c["heartbeats_sent"] += 1

    # -- sending and commands -----------------------------------------------------------
    def _send(
        self,
        msg: Message,
        pending: _Pending | None = None,
        guard: Callable[[], bool] | None = None,
    ) -> int:
        """Encode and write one frame; returns its seq. Raises LinkDown.

        ``guard`` is checked with the write lock held (no other frame can be sent between
        the check and the write); False skips the frame.
        """
        with self._wlock:
            port = self._port
            if port is None:
                raise LinkDown("link down")
            if time.monotonic() < self._silent_until:
                raise LinkDown("link silenced after an unacknowledged STOP")
            if guard is not None and not guard():
                raise LinkDown("skipped")
            seq = self._tx_seq
            self._tx_seq = next_seq(seq)
            if pending is not None:
                pending.seq = seq
                with self._lock:
                    self._pending[seq] = pending
            try:
                port.write(encode_frame(msg, seq))
            except Exception as exc:
                if pending is not None:
                    with self._lock:
                        self._pending.pop(seq, None)
                # the reader's read then fails and runs the link-loss path
                _close_quietly(port, "closing the failed port failed")
                raise LinkDown(f"write failed: {exc}") from exc
        return seq

    def _command(
        self,
        msg: Configure | Start | StartMotion | Stop,
        *,
        on_ack: Callable[[], None] | None = None,
        resolve: Callable[[], bool] | None = None,
        guard: Callable[[], bool] | None = None,
    ) -> None:
        """Send a command and wait for its ACK (``on_ack`` runs, lock held, when it comes);
        retry on timeout.

        NACK -> RigError naming the error code (``resolve``, if given, is asked first whether
        the DSP is in the wanted state anyway: a resent START is NACKed ``busy``).
        """
        name = msg.TYPE.name
        s = self.settings
        for _attempt in range(s.command_attempts):
            pend = _Pending(0, msg.TYPE, on_ack)
            try:
                self._send(msg, pend, guard)
            except LinkDown as exc:
                raise RigError(f"{name} not sent: {exc}") from exc
            got = pend.event.wait(s.ack_timeout_s)
            with self._lock:
                self._pending.pop(pend.seq, None)
                link = self._port is not None
            reply = pend.reply
            if isinstance(reply, Ack):
                return
            if isinstance(reply, Nack):
                if resolve is not None and resolve():
                    return
                detail = f", detail {reply.detail}" if reply.detail else ""
                if reply.error == ErrorCode.BAD_VALUE:
                    detail = f" (payload offset {reply.detail}: {field_at(msg, reply.detail)})"
                raise RigError(f"DSP refused {name}: NACK {reply.error.name.lower()}{detail}")
            if not link:
                raise RigError(f"link to the DSP lost while waiting for the ACK of {name}")
            if not got:
                with self._lock:
                    self._c["ack_timeouts"] += 1
                log.warning("no ACK for %s within %.2f s", name, s.ack_timeout_s)
                if resolve is not None and resolve():
                    return
        raise RigError(
            f"no ACK from the DSP for {name} after {s.command_attempts} attempts of "
            f"{s.ack_timeout_s:.2f} s"
        )

    def _forced_stop(self) -> None:
        """STOP a DSP found driving without a host run, unless a run is being started."""

        def no_run() -> bool:
            with self._lock:
                return not self._run_active_locked()

        try:
            self._command(Stop(), guard=no_run)
        except RigError as exc:
            log.error("could not stop a DSP that drives without a run: %s", exc)

    def _require_link(self) -> None:
        """(lock held) RigError unless the link is up and checked."""
        if self._port is None or not self._connected:
            why = self._handshake_error or "link down (reconnecting)"
            raise RigError(f"DSP on {self.url!r} not connected: {why}")
        if time.monotonic() < self._silent_until:
            raise RigError("link silenced after an unacknowledged STOP; retry in a moment")

    # -- receiving ----------------------------------------------------------------------
    def _on_bytes(self, data: bytes) -> None:
        now = time.monotonic()
        with self._lock:
            self._last_rx = now
            self._c["bytes_received"] += len(data)
            if self._sync_at_open:
                z = data.find(0)
                skip = len(data) if z < 0 else z + 1
                self._c["bytes_skipped_at_open"] += skip
                data = data[skip:]
                self._sync_at_open = z < 0
            frames = self._decoder.feed(data)
            for seq, msg in frames:
                self._last_frame = now
                self._dispatch(seq, msg, now)
            if frames:
                self._cond.notify_all()

    def _dispatch(self, seq: int, msg: Message, now: float) -> None:
        """(lock held) Act on one good DSP -> host message."""
        if isinstance(msg, Samples):
            self._on_samples_locked(msg, now)
        elif isinstance(msg, Slow):
            self._on_slow_locked(msg, now)
        elif isinstance(msg, Centring):
            self._on_centring_locked(msg)
        elif isinstance(msg, Status):
            self._on_status(msg, now)
        elif isinstance(msg, Ack | Nack):
            pend = self._pending.get(msg.acked_seq)
            if pend is None or int(pend.msg_type) != msg.acked_type:
                self._c["unmatched_replies"] += 1
                return
            if isinstance(msg, Nack):
                self._c["nacks"] += 1
            elif pend.on_ack is not None:
                pend.on_ack()
            pend.reply = msg
            pend.event.set()
        elif isinstance(msg, Hello):
            self._on_hello(seq, msg)
        else:  # a host -> DSP frame came back: an echoing port (a pty not in raw mode)
            self._c["unexpected_frames"] += 1

    def _on_status(self, msg: Status, now: float) -> None:
        """(lock held) Record a STATUS; STOP a DSP that drives without a host run."""
        self._status = msg
        self._status_at = now
        self._c["dsp_rx_errors"] = msg.rx_errors
        self._status_event.notify_all()
        self._on_run_status_locked(msg, now)
        driving = msg.state in (State.RUNNING, State.STOPPING)
        if (
            driving
            and self._connected
            and not self._run_active_locked()
            and now - self._last_stop_sent > 0.2
        ):
            # the DSP drives but no host run is active (after a reconnect, say): stop it
            log.warning("the DSP reports %s without a host run; sending STOP", msg.state.name)
            self._last_stop_sent = now
            self._c["dsp_stops_forced"] += 1
            threading.Thread(
                target=self._forced_stop, name="hfrr-dsp-forced-stop", daemon=True
            ).start()

    def _link_counters(self) -> dict[str, int]:
        """(lock held) The decoder's counters and the link's."""
        counters = self._decoder.counters()
        counters.update(self._c)
        return counters


def _close_quietly(port: serial.SerialBase, what: str) -> None:
    try:
        port.close()
    except Exception:  # closing a dead port may fail; it is closed either way
        log.debug(what, exc_info=True)
