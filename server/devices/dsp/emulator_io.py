"""Helpers of the DSP emulator: the receiver that remembers what to NACK, the prioritised
transmit queue, and the CONFIGURE checks a DSP makes (docs/dsp-protocol.md 8.2, 10.2, 11)."""

from __future__ import annotations

from collections import deque
from typing import Any, Final

import numpy as np
from pydantic import ValidationError

from server.controllers.gains import ControllerKind, parse_gains
from server.devices.dsp.protocol import (
    CONTROLLER_KINDS,
    CRC_LEN,
    HEADER,
    HEADER_LEN,
    MAX_RAW_FRAME_LEN,
    SAMPLE_RECORD_LEN,
    SAMPLES_HEAD_LEN,
    Capability,
    ConfigFlags,
    Configure,
    ErrorCode,
    FrameDecoder,
    Message,
    ProtocolError,
    Samples,
    cobs_decode,
    controller_capability,
)

#: Wire bytes of a SAMPLES frame before COBS, less its records (header, page head, CRC).
PAGE_OVERHEAD: Final = HEADER_LEN + SAMPLES_HEAD_LEN + CRC_LEN


# ---------------------------------------------------------------------------------------------
# Receiving: the production decoder, plus the header of each rejected frame (for its NACK)
# ---------------------------------------------------------------------------------------------


class HostDecoder(FrameDecoder):
    """:class:`FrameDecoder` that also keeps (seq, type, error) of every rejected frame whose
    header could be read, so that the DSP can NACK it (section 11, from step 3 on)."""

    def __init__(self) -> None:
        super().__init__()
        self.rejected: list[tuple[int, int, ProtocolError]] = []

    def on_rejected(self, frame: bytes, err: ProtocolError) -> None:
        if err.code == ErrorCode.BAD_FRAMING:
            return
        try:
            raw = cobs_decode(frame)
        except ProtocolError:
            return
        if not HEADER_LEN + CRC_LEN <= len(raw) <= MAX_RAW_FRAME_LEN:
            return  # step 2: counted, no NACK
        _version, msg_type, _length, seq = HEADER.unpack_from(raw, 0)
        self.rejected.append((seq, msg_type, err))


class TxQueue:
    """Outgoing messages by priority: ACK/NACK, HELLO, SLOW, STATUS, SAMPLES (SLOW before
    STATUS: the reading that tripped reaches the host before the trip).

    SAMPLES pages are held in a buffer of ``capacity`` bytes; a page that does not fit is
    dropped (never sent, no seq used) and counted by the caller.
    """

    def __init__(self, capacity: int) -> None:
        self.capacity = capacity
        self.replies: deque[Message] = deque(maxlen=64)
        self.hello: deque[Message] = deque(maxlen=2)
        self.status: deque[Message] = deque(maxlen=4)
        self.slow: deque[Message] = deque(maxlen=64)
        self.pages: deque[Samples] = deque()
        self.page_bytes = 0

    def push_page(self, page: Samples) -> bool:
        size = PAGE_OVERHEAD + SAMPLE_RECORD_LEN * page.count
        if self.page_bytes + size > self.capacity:
            return False
        self.pages.append(page)
        self.page_bytes += size
        return True

    def pop(self) -> Message | None:
        for q in (self.replies, self.hello, self.slow, self.status):
            if q:
                return q.popleft()
        if self.pages:
            page = self.pages.popleft()
            self.page_bytes -= PAGE_OVERHEAD + SAMPLE_RECORD_LEN * page.count
            return page
        return None


# ---------------------------------------------------------------------------------------------
# CONFIGURE: what the DSP checks beyond the decoder (section 8.2, the gain bounds)
# ---------------------------------------------------------------------------------------------

MAX_TRAVEL_M: Final = 5e-3  # mechanical travel of the shaft
MAX_RAMP_S: Final = 600.0
MAX_HEARTBEAT_TIMEOUT_MS: Final = 60_000


def _offset(name: str) -> int:
    """CONFIGURE payload offset of field ``name`` (for NACK bad_value details)."""
    return Configure.LAYOUT.offset(name)


def configure_gains(c: Configure) -> Any:
    """The controller gains of a CONFIGURE, validated (pydantic ValidationError if not)."""
    kind = CONTROLLER_KINDS[c.controller]
    if kind is ControllerKind.OPEN_LOOP:
        return parse_gains(kind, {"voltage_amplitude_v": c.voltage_amplitude_v})
    if kind is ControllerKind.DAC:
        return parse_gains(kind, {"kp": c.kp, "ki": c.ki, "kpb": c.kpb, "kib": c.kib})
    return parse_gains(kind, {"kp": c.kp, "ki": c.ki})


def check_configure(c: Configure, caps: Capability, rate_hz: int) -> tuple[int, str] | None:
    """(payload offset, why) of the first field a DSP with ``caps`` refuses, or None."""
    if c.controller not in CONTROLLER_KINDS or not caps & controller_capability(c.controller):
        return _offset("controller"), f"controller {c.controller} not implemented"
    if c.frequency_hz > rate_hz / 4:
        return _offset("frequency_hz"), f"frequency_hz={c.frequency_hz} above sample_rate_hz/4"
    if c.heater_on and not caps & Capability.HEATER:
        return _offset("flags"), "HEATER needs the HEATER capability"
    if c.flags & ConfigFlags.CENTRE and not caps & Capability.CENTRING:
        return _offset("flags"), "CENTRE needs the CENTRING capability"
    if c.decimation > 1 and not caps & Capability.DECIMATION:
        return _offset("decimation"), "decimation needs the DECIMATION capability"
    if c.heartbeat_timeout_ms > MAX_HEARTBEAT_TIMEOUT_MS:
        why = f"heartbeat_timeout_ms={c.heartbeat_timeout_ms} above 60000"
        return _offset("heartbeat_timeout_ms"), why
    if c.ramp_s > MAX_RAMP_S:
        return _offset("ramp_s"), f"ramp_s={c.ramp_s} above {MAX_RAMP_S}"
    if c.travel_limit_m > MAX_TRAVEL_M:
        why = f"travel_limit_m={c.travel_limit_m} beyond the mechanical travel"
        return _offset("travel_limit_m"), why
    try:
        configure_gains(c)
    except ValidationError as exc:
        name = str(exc.errors()[0]["loc"][0])
        return _offset(name), f"{name}: {exc.errors()[0]['msg']}"
    return None


def corrupt(frame: bytes, fraction: float, rng: np.random.Generator) -> bytes:
    """``frame`` with each byte replaced (XOR a random non-zero byte) with ``fraction``."""
    if fraction <= 0:
        return frame
    arr = np.frombuffer(frame, dtype=np.uint8).copy()
    hit = rng.random(arr.size) < fraction
    if np.any(hit):
        arr[hit] ^= rng.integers(1, 256, int(np.count_nonzero(hit)), dtype=np.uint8)
    return arr.tobytes()
