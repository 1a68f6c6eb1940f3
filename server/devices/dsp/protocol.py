"""Binary host <-> DSP protocol, version 2: the one encoder/decoder (spec: docs/dsp-protocol.md).

Wire format of every frame::

    COBS( header(8) | payload(0..1012) | crc32_le(4) ) | 0x00

* header: u8 protocol version, u8 message type, u16 payload length, u32 sequence number;
* CRC-32/ISO-HDLC (the zlib/Ethernet CRC) over header + payload, little-endian;
* COBS (Cheshire & Baker) removes every 0x00 so that 0x00 delimits frames and a receiver
  resynchronises at the next delimiter after any garbage.

All multi-byte fields are little-endian, floats are IEEE-754 binary32. Units are SI (m, V, N,
s, Hz) unless a name says otherwise (``_ms``: milliseconds; ``position_counts``: encoder counts
of 0.5 um). This module does no I/O: it turns messages into bytes and bytes into messages.
"""

from __future__ import annotations

import json
import math
import struct
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum, IntEnum, IntFlag
from pathlib import Path
from types import MappingProxyType
from typing import Any, ClassVar, Final, NamedTuple, Self, TypeAlias

import numpy as np
import numpy.typing as npt

from server.controllers.gains import ControllerKind

# ---------------------------------------------------------------------------------------------
# Wire layouts: the one table of every fixed layout (docs/dsp-protocol.md, sections 5-9)
# ---------------------------------------------------------------------------------------------

#: :mod:`struct` codes a layout may use (little-endian, packed) and their NumPy equivalents.
STRUCT_CODES: Final = {
    "B": "u1",
    "H": "u2",
    "I": "u4",
    "Q": "u8",
    "i": "i4",
    "f": "f4",
    "32s": "S32",
}


class WireField(NamedTuple):
    """One field of a fixed layout: ``code`` is its :data:`STRUCT_CODES` key; ``unit`` an SI
    unit, ``count``, or the enum/flag type of the value; ``offset`` and ``size`` are bytes."""

    name: str
    code: str
    unit: str
    description: str
    offset: int
    size: int

    @property
    def bits(self) -> int:
        """Width in bits."""
        return 8 * self.size


class Layout:
    """A little-endian, packed layout built from rows of (name, struct code, unit, description).

    The struct format, every offset, the size and the NumPy dtype are derived from the rows,
    so they cannot disagree (a C header generator reads :data:`LAYOUTS`).
    """

    def __init__(self, name: str, rows: tuple[tuple[str, str, str, str], ...]) -> None:
        fields: list[WireField] = []
        offset = 0
        for fname, code, unit, description in rows:
            if code not in STRUCT_CODES:
                raise ValueError(f"{name}.{fname}: struct code {code!r} not in STRUCT_CODES")
            size = struct.calcsize("<" + code)
            fields.append(WireField(fname, code, unit, description, offset, size))
            offset += size
        self.name = name
        self.fields: tuple[WireField, ...] = tuple(fields)
        self.struct = struct.Struct("<" + "".join(f.code for f in fields))
        self.size: int = self.struct.size
        self._by_name = {f.name: f for f in fields}

    def __getitem__(self, name: str) -> WireField:
        return self._by_name[name]

    def __repr__(self) -> str:
        return f"Layout({self.name!r}, {self.size} bytes, {len(self.fields)} fields)"

    @property
    def names(self) -> tuple[str, ...]:
        """Field names in wire order."""
        return tuple(f.name for f in self.fields)

    def offset(self, name: str) -> int:
        """Byte offset of field ``name``."""
        return self._by_name[name].offset

    def field_at(self, offset: int) -> str | None:
        """Name of the field that holds byte ``offset`` (None outside the layout)."""
        for f in self.fields:
            if f.offset <= offset < f.offset + f.size:
                return f.name
        return None

    def dtype(self) -> np.dtype[np.void]:
        """The NumPy structured dtype of one record in this layout (packed, little-endian)."""
        return np.dtype([(f.name, "<" + STRUCT_CODES[f.code]) for f in self.fields])


def _load_layouts() -> MappingProxyType[str, Layout]:
    """Every fixed layout of :data:`LAYOUTS_PATH`, by name, in the file's order."""
    table = json.loads(LAYOUTS_PATH.read_text(encoding="utf-8"))
    return MappingProxyType(
        {name: Layout(name, tuple(tuple(row) for row in rows)) for name, rows in table.items()}
    )


#: The one table of every fixed layout: rows of (name, struct code, unit, description) per
#: layout, in wire order (language-neutral data; the C header generator reads it through
#: :data:`LAYOUTS`).
LAYOUTS_PATH: Final = Path(__file__).with_name("layouts.json")
#: Every fixed layout by name, in wire order of the document. START, STOP and START_MOTION
#: have no payload; a SAMPLES payload is SAMPLES_HEAD followed by ``count`` SAMPLE_RECORDs;
#: every frame ends with a u32 CRC-32.
LAYOUTS: Final = _load_layouts()
HEADER_LAYOUT: Final = LAYOUTS["HEADER"]
SAMPLES_HEAD_LAYOUT: Final = LAYOUTS["SAMPLES_HEAD"]
SAMPLE_RECORD_LAYOUT: Final = LAYOUTS["SAMPLE_RECORD"]


# ---------------------------------------------------------------------------------------------
# Constants
# ---------------------------------------------------------------------------------------------

#: Version of this protocol; in every frame header and in HELLO.
PROTOCOL_VERSION: Final = 2
#: Frame header: version u8, type u8, payload length u16, sequence number u32.
HEADER: Final = HEADER_LAYOUT.struct
HEADER_LEN: Final = HEADER.size  # 8 bytes
CRC_LEN: Final = 4
#: Largest decoded frame (header + payload + CRC), bytes. Frozen for all protocol versions.
MAX_RAW_FRAME_LEN: Final = 1024
MAX_PAYLOAD_LEN: Final = MAX_RAW_FRAME_LEN - HEADER_LEN - CRC_LEN  # 1012 bytes
#: Sequence numbers are u32 and wrap from 0xFFFFFFFF to 0.
SEQ_MODULUS: Final = 1 << 32
#: Encoder resolution: one ``position_counts`` count is this many metres (0.5 um).
POSITION_COUNT_M: Final = 5e-7
#: Most sample records in one SAMPLES page (12 + 24 x 40 = 972 <= 1012 payload bytes).
MAX_SAMPLES_PER_PAGE: Final = 40
#: The DSP closes a page early so that its first and last record are less than this apart, ms.
PAGE_FLUSH_MS: Final = 50
#: Bits per byte on an 8N1 UART (start + 8 data + stop).
UART_BITS_PER_BYTE: Final = 10
#: The link's UART rate unless configured otherwise, baud (docs/dsp-protocol.md section 12).
DEFAULT_BAUD: Final = 3_000_000
#: The DSP's watchdog unless CONFIGURE says otherwise: host silence after which it ramps the
#: coil down, ms.
DEFAULT_HEARTBEAT_TIMEOUT_MS: Final = 500


def cobs_max_encoded_len(n: int) -> int:
    """Upper bound of the COBS encoding of ``n`` bytes: n + floor(n / 254) + 1 bytes."""
    return n + n // 254 + 1


#: Largest COBS-encoded frame without its 0x00 delimiter, bytes (1029).
MAX_ENCODED_FRAME_LEN: Final = cobs_max_encoded_len(MAX_RAW_FRAME_LEN)
#: Largest frame on the wire including the delimiter, bytes (1030).
MAX_WIRE_FRAME_LEN: Final = MAX_ENCODED_FRAME_LEN + 1


# ---------------------------------------------------------------------------------------------
# Enumerations (wire codes)
# ---------------------------------------------------------------------------------------------


class MsgType(IntEnum):
    """Message type byte. Bit 7 set = host -> DSP, clear = DSP -> host; 0x00 is never valid."""

    HELLO = 0x01
    STATUS = 0x02
    SAMPLES = 0x03
    ACK = 0x04
    NACK = 0x05
    SLOW = 0x06
    CENTRING = 0x07  # v2 addition: only to a host that set ConfigFlags.CENTRE
    CONFIGURE = 0x81
    START = 0x82
    STOP = 0x83
    HEARTBEAT = 0x84
    START_MOTION = 0x85


class Direction(Enum):
    """Who sends a message; each direction has its own sequence counter."""

    DSP_TO_HOST = "dsp->host"
    HOST_TO_DSP = "host->dsp"


def direction_of(msg_type: int) -> Direction:
    """Direction of a message type code (bit 7)."""
    return Direction.HOST_TO_DSP if msg_type & 0x80 else Direction.DSP_TO_HOST


class ErrorCode(IntEnum):
    """NACK error codes (u8 on the wire) and the ``code`` of every :class:`ProtocolError`."""

    BAD_CRC = 1  # CRC-32 mismatch
    BAD_VERSION = 2  # header version is not PROTOCOL_VERSION
    BAD_LENGTH = 3  # frame or payload length wrong for the message type
    UNKNOWN_TYPE = 4  # message type code not defined in this version
    BAD_VALUE = 5  # a field is out of range / a reserved bit or byte is not zero
    BUSY = 6  # command not allowed in the current state (e.g. CONFIGURE while running)
    NOT_CONFIGURED = 7  # START before a successful CONFIGURE
    BAD_FRAMING = 8  # COBS decoding failed or frame too long (receiver-local, no NACK)


class ControllerCode(IntEnum):
    """CONFIGURE ``controller`` byte."""

    OPEN_LOOP = 0
    PI = 1
    PR = 2
    DAC = 3


class ConfigFlags(IntFlag):
    """CONFIGURE ``flags`` byte; bits 4..7 reserved (must be 0)."""

    NONE = 0
    ANTIWINDUP = 0x01  # clamp the integrators (coil: voltage limit; heater: duty 0..1)
    HAMMING_WINDOW = 0x02  # Hamming-windowed one-period DFT for the amplitude (else rectangular)
    HEATER = 0x04  # run the heater loop to heater_setpoint_c from START (clear: heater off)
    CENTRE = 0x08  # centre the plate before the drive (Capability.CENTRING; CENTRING message)


class CentringResult(IntEnum):
    """CENTRING ``result`` byte."""

    CENTRED = 0  # within the band, the holding force relaxed
    TIMEOUT = 1  # the move's time limit ended it; the drive started anyway
    MOVING = 2  # the move has started (drive_index = MOTION_NOT_STARTED); its end follows


class State(IntEnum):
    """STATUS ``state`` byte."""

    IDLE = 0
    RUNNING = 1  # streaming and heating since START; the coil is driven from START_MOTION
    STOPPING = 2  # ramping the output down after STOP
    TRIPPED = 3  # a protection fired; output off (or ramping off); cleared by STOP


class StatusFlags(IntFlag):
    """STATUS ``flags`` byte; bits 3..7 reserved (must be 0)."""

    NONE = 0
    CONFIGURED = 0x01  # a CONFIGURE has been accepted since boot
    OUTPUT_ACTIVE = 0x02  # the coil is being driven (commanded voltage not forced to 0)
    HEATER_ACTIVE = 0x04  # the heater loop runs (its duty may be 0)


class Trip(IntFlag):
    """STATUS ``trip_mask`` (u16) bits; bits 8..15 reserved (must be 0)."""

    NONE = 0
    TRAVEL = 0x0001  # |position| > travel_limit_m
    OVERVOLTAGE = 0x0002  # measured coil voltage beyond voltage_limit_v, or bus over its rating
    HEARTBEAT_LOST = 0x0004  # no valid host frame for heartbeat_timeout_ms while driving
    AMPLITUDE_BAND = 0x0008  # estimated amplitude left the band around amplitude_m
    INTERNAL = 0x0010  # firmware fault: loop overrun, ADC/encoder fault, assertion
    OVER_TEMPERATURE = 0x0020  # fluid reading above temperature_limit_c
    HEATER_FAULT = 0x0040  # no rise with the heater on (duty >= 0.9 for 60 s, rise < 1 K)
    TEMPERATURE_SENSOR = 0x0080  # reading outside -20..200 degC (open/short) or frozen 10 s


def defined_bits(flag: type[IntFlag]) -> int:
    """Every bit a flag type defines (its other bits are reserved and must be 0)."""
    bits = 0
    for member in flag:
        bits |= int(member)
    return bits


TRIP_MASK_DEFINED: Final = defined_bits(Trip)  # 0x00FF


class Capability(IntFlag):
    """HELLO ``capabilities`` (u32) bits. Receivers ignore bits they do not know."""

    NONE = 0
    OPEN_LOOP = 1 << 0  # bit n = controller code n supported
    PI = 1 << 1
    PR = 1 << 2
    DAC = 1 << 3
    FRICTION_SENSOR = 1 << 4  # friction_n in SAMPLES is measured (else 0)
    NORMAL_FORCE_SENSOR = 1 << 5  # normal_force_n in SAMPLES is measured (else 0)
    DECIMATION = 1 << 6  # decimation factors > 1 accepted
    TEMPERATURE_SENSOR = 1 << 7  # fluid_temperature_c in SLOW is measured (else NaN)
    HEATER = 1 << 8  # the bath heater loop (CONFIGURE flag HEATER accepted)
    CONTACT_POTENTIAL_SENSOR = 1 << 9  # contact_potential_v in SAMPLES is measured (else NaN)
    AMBIENT_SENSOR = 1 << 10  # ambient_temperature_c / ambient_rh_pct in SLOW are measured
    CENTRING = 1 << 11  # centre before drive (CONFIGURE flag CENTRE accepted)


#: Controller kinds <-> CONFIGURE ``controller`` codes: the one map.
CONTROLLER_CODES: Final = MappingProxyType(
    {
        ControllerKind.OPEN_LOOP: ControllerCode.OPEN_LOOP,
        ControllerKind.PI: ControllerCode.PI,
        ControllerKind.PR: ControllerCode.PR,
        ControllerKind.DAC: ControllerCode.DAC,
    }
)
CONTROLLER_KINDS: Final = MappingProxyType({code: kind for kind, code in CONTROLLER_CODES.items()})


def controller_capability(code: ControllerCode) -> Capability:
    """The HELLO capability bit of a controller code (bit n = code n)."""
    return Capability(1 << int(code))


class HeartbeatFlags(IntFlag):
    """HEARTBEAT ``flags`` byte; bits 2..7 reserved (must be 0)."""

    NONE = 0
    REQUEST_HELLO = 0x01  # DSP answers with a HELLO
    REQUEST_STATUS = 0x02  # DSP answers with a STATUS


# ---------------------------------------------------------------------------------------------
# Errors
# ---------------------------------------------------------------------------------------------


class ProtocolError(ValueError):
    """Anything wrong with a frame or a message.

    ``code`` is the :class:`ErrorCode` a DSP would NACK with; ``detail`` is the NACK detail
    (for BAD_VALUE the byte offset of the offending field in the payload, for BAD_LENGTH the
    offending length in bytes, else 0).
    """

    def __init__(self, code: ErrorCode, message: str, *, detail: int = 0) -> None:
        super().__init__(f"{code.name.lower()}: {message}")
        self.code = code
        self.detail = detail


def _bad_value(offset: int, message: str) -> ProtocolError:
    return ProtocolError(ErrorCode.BAD_VALUE, message, detail=offset)


# ---------------------------------------------------------------------------------------------
# CRC and COBS
# ---------------------------------------------------------------------------------------------


def crc32(data: bytes | bytearray | memoryview) -> int:
    """CRC-32/ISO-HDLC: poly 0x04C11DB7 (reflected 0xEDB88320), init and xorout 0xFFFFFFFF,
    reflected in and out; check value of b"123456789" is 0xCBF43926."""
    return zlib.crc32(data) & 0xFFFFFFFF


def cobs_encode(data: bytes | bytearray | memoryview) -> bytes:
    """COBS-encode ``data`` (no 0x00 in the result, no delimiter appended).

    Matches the reference encoder of Cheshire & Baker (and Wikipedia's examples): a final
    block of exactly 254 non-zero bytes gets no trailing code byte. Loops per block, not per
    byte. Length of the result is at most ``cobs_max_encoded_len(len(data))``.
    """
    segments = bytes(data).split(b"\x00")
    last = len(segments) - 1
    out = bytearray()
    for k, seg in enumerate(segments):
        pos = 0
        n = len(seg)
        while n - pos >= 254:
            out.append(0xFF)
            out += seg[pos : pos + 254]
            pos += 254
        if k == last and pos > 0 and pos == n:
            break  # the data ended exactly with a full block: no implicit zero to encode
        out.append(n - pos + 1)
        out += seg[pos:]
    return bytes(out)


def cobs_decode(data: bytes | bytearray | memoryview) -> bytes:
    """Decode one COBS frame (without its delimiter); :class:`ProtocolError` BAD_FRAMING if
    it is empty, contains 0x00 or a code byte points past its end."""
    src = bytes(data)
    n = len(src)
    if n == 0:
        raise ProtocolError(ErrorCode.BAD_FRAMING, "empty COBS frame")
    if src.find(0) >= 0:
        raise ProtocolError(ErrorCode.BAD_FRAMING, "0x00 inside a COBS frame")
    out = bytearray()
    i = 0
    while i < n:
        code = src[i]
        end = i + code
        if end > n:
            raise ProtocolError(
                ErrorCode.BAD_FRAMING, f"COBS code {code} at offset {i} runs past the end ({n})"
            )
        out += src[i + 1 : end]
        i = end
        if code != 0xFF and i < n:
            out.append(0)
    return bytes(out)


# ---------------------------------------------------------------------------------------------
# Field helpers
# ---------------------------------------------------------------------------------------------

_F32 = struct.Struct("<f")


def _f32(
    lay: Layout, name: str, value: Any, *, minimum: float | None = None, positive: bool = False
) -> float:
    """``value`` rounded to float32 (as it travels); finite and within the given bound."""
    offset = lay.offset(name)
    try:
        v = float(_F32.unpack(_F32.pack(value))[0])
    except (OverflowError, struct.error, TypeError) as exc:
        raise _bad_value(offset, f"{name}={value!r} is not a float32") from exc
    if not math.isfinite(v):
        raise _bad_value(offset, f"{name}={value!r} is not finite")
    if positive and not v > 0.0:
        raise _bad_value(offset, f"{name}={v!r} must be > 0")
    if minimum is not None and v < minimum:
        raise _bad_value(offset, f"{name}={v!r} must be >= {minimum}")
    return v


def _uint(lay: Layout, name: str, value: Any, *, minimum: int = 0) -> int:
    """``value`` as an unsigned integer that fits field ``name`` of ``lay``."""
    f = lay[name]
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise _bad_value(f.offset, f"{name}={value!r} is not an integer")
    v = int(value)
    if not minimum <= v < (1 << f.bits):
        raise _bad_value(f.offset, f"{name}={v} outside [{minimum}, {(1 << f.bits) - 1}]")
    return v


def _enum_value(enum: type[IntEnum], lay: Layout, name: str, value: Any) -> Any:
    try:
        return enum(value)
    except (ValueError, TypeError) as exc:
        raise _bad_value(
            lay.offset(name), f"{name}={value!r} is not a valid {enum.__name__}"
        ) from exc


def _flags(flag: type[IntFlag], lay: Layout, name: str, value: Any, defined: int) -> Any:
    v = _uint(lay, name, value)
    if v & ~defined:
        raise _bad_value(
            lay.offset(name), f"{name}=0x{v:x} sets reserved bits (defined: 0x{defined:x})"
        )
    return flag(v)


def _set(obj: object, name: str, value: object) -> None:
    object.__setattr__(obj, name, value)


def _expect_len(payload: memoryview, n: int, what: str) -> None:
    if len(payload) != n:
        raise ProtocolError(
            ErrorCode.BAD_LENGTH,
            f"{what} payload is {len(payload)} bytes, expected {n}",
            detail=len(payload),
        )


# ---------------------------------------------------------------------------------------------
# Messages
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class _FixedPayload:
    """A message whose payload is one fixed layout, ``LAYOUT`` = ``LAYOUTS[TYPE.name]``: its
    fields, in wire order, are the attributes of the same names (the generic packer and
    unpacker of every such message). ``PAYLOAD_LEN`` is the layout's size, bytes."""

    TYPE: ClassVar[MsgType]
    LAYOUT: ClassVar[Layout]
    PAYLOAD_LEN: ClassVar[int]
    #: Fields holding a wire code: an enum (the value must be a member) or a flag type (no
    #: reserved bit may be set); converted on construction, before :meth:`_validate`.
    CODES: ClassVar[dict[str, type[IntEnum] | type[IntFlag]]] = {}

    def __init_subclass__(cls) -> None:
        if "TYPE" in cls.__dict__:
            cls.LAYOUT = cls._layout()
            cls.PAYLOAD_LEN = cls.LAYOUT.size

    @classmethod
    def _layout(cls) -> Layout:
        return LAYOUTS[cls.TYPE.name]

    def __post_init__(self) -> None:
        """Each field of ``CODES`` as its enum / flag type, then :meth:`_validate`; BAD_VALUE
        at the offending field's offset."""
        for name, kind in self.CODES.items():
            value = getattr(self, name)
            if issubclass(kind, IntFlag):
                _set(self, name, _flags(kind, self.LAYOUT, name, value, defined_bits(kind)))
            else:
                _set(self, name, _enum_value(kind, self.LAYOUT, name, value))
        self._validate()

    def _validate(self) -> None:
        """The message's other field checks (ranges, float32 rounding, consistency)."""

    def payload(self) -> bytes:
        """The ``PAYLOAD_LEN``-byte payload: the fields of ``LAYOUT``, packed in wire order."""
        return self.LAYOUT.struct.pack(*(getattr(self, name) for name in self.LAYOUT.names))

    @classmethod
    def from_payload(cls, payload: memoryview) -> Self:
        """Parse and validate an exactly ``PAYLOAD_LEN``-byte payload (BAD_LENGTH otherwise)."""
        lay = cls.LAYOUT
        _expect_len(payload, lay.size, lay.name)
        return cls(**dict(zip(lay.names, lay.struct.unpack_from(payload, 0), strict=True)))


HELLO_LAYOUT: Final = LAYOUTS["HELLO"]
FIRMWARE_ID_LEN: Final = HELLO_LAYOUT["firmware_id"].size  # 32


@dataclass(frozen=True, slots=True)
class Hello(_FixedPayload):
    """DSP -> host, at boot and on request: who is talking and how fast it samples.

    ``protocol_version`` is the version the DSP speaks; ``firmware_id`` printable ASCII, at most
    32 characters (NUL-padded on the wire); ``capabilities`` a :class:`Capability` mask;
    ``sample_rate_hz`` the control loop rate (10 000 Hz on the rig), Hz. The header and this
    payload's first 41 bytes are frozen across versions so a mismatch is always detectable.
    """

    TYPE: ClassVar[MsgType] = MsgType.HELLO
    protocol_version: int
    firmware_id: str
    capabilities: Capability
    sample_rate_hz: int

    def _validate(self) -> None:
        _uint(HELLO_LAYOUT, "protocol_version", self.protocol_version, minimum=1)
        fid = self.firmware_id
        if (
            not isinstance(fid, str)
            or len(fid) > FIRMWARE_ID_LEN
            or not all(0x20 <= ord(c) <= 0x7E for c in fid)
        ):
            raise _bad_value(
                HELLO_LAYOUT.offset("firmware_id"),
                f"firmware_id={fid!r} must be <= 32 printable ASCII characters",
            )
        caps = _uint(HELLO_LAYOUT, "capabilities", self.capabilities)
        _set(self, "capabilities", Capability(caps))
        _uint(HELLO_LAYOUT, "sample_rate_hz", self.sample_rate_hz, minimum=1)

    def payload(self) -> bytes:
        """The 41-byte payload."""
        return HELLO_LAYOUT.struct.pack(
            self.protocol_version,
            self.firmware_id.encode("ascii"),
            int(self.capabilities),
            self.sample_rate_hz,
        )

    @classmethod
    def from_payload(cls, payload: memoryview, *, header_version: int = PROTOCOL_VERSION) -> Self:
        """Parse; a HELLO of another version may be longer (extra bytes are ignored)."""
        if header_version == PROTOCOL_VERSION:
            _expect_len(payload, HELLO_LAYOUT.size, "HELLO")
        elif len(payload) < HELLO_LAYOUT.size:
            raise ProtocolError(
                ErrorCode.BAD_LENGTH, "HELLO payload too short", detail=len(payload)
            )
        version, raw_id, caps, rate = HELLO_LAYOUT.struct.unpack_from(payload, 0)
        if version != header_version:
            raise _bad_value(
                HELLO_LAYOUT.offset("protocol_version"),
                f"HELLO says version {version}, header says {header_version}",
            )
        text, _, pad = bytes(raw_id).partition(b"\x00")
        if pad.strip(b"\x00"):
            raise _bad_value(
                HELLO_LAYOUT.offset("firmware_id"), "firmware_id has bytes after its NUL padding"
            )
        return cls(version, text.decode("latin-1"), Capability(caps), rate)


_V2_NEWS: Final = " (bath temperature, heater, contact potential, START_MOTION)"


def check_hello(msg: Hello, *, require: Capability = Capability.NONE) -> None:
    """Raise :class:`ProtocolError` unless the DSP speaks our version and has ``require``.

    BAD_VERSION names both versions; BAD_VALUE lists the missing capabilities.
    """
    if msg.protocol_version != PROTOCOL_VERSION:
        raise ProtocolError(
            ErrorCode.BAD_VERSION,
            f"DSP firmware {msg.firmware_id!r} speaks protocol version {msg.protocol_version}, "
            f"this host speaks version {PROTOCOL_VERSION}{_V2_NEWS}; refusing to run it: update "
            f"the {'host software' if msg.protocol_version > PROTOCOL_VERSION else 'DSP firmware'}",
        )
    missing = Capability(int(require) & ~int(msg.capabilities))
    if missing:
        raise _bad_value(
            HELLO_LAYOUT.offset("capabilities"),
            f"DSP firmware {msg.firmware_id!r} lacks capabilities {missing!r}",
        )


#: CONFIGURE float fields that must be > 0; every other float field must be >= 0.
_CONFIGURE_POSITIVE: Final = (
    "frequency_hz",
    "travel_limit_m",
    "voltage_limit_v",
    "temperature_limit_c",
    "heater_ti_s",
)


@dataclass(frozen=True, slots=True)
class Configure(_FixedPayload):
    """Host -> DSP: everything a run needs; accepted only in IDLE or TRIPPED. ACK/NACK.

    Fields, units and offsets: ``LAYOUT`` (:data:`LAYOUTS`). Floats travel as float32 and are
    rounded to float32 on construction, so a message equals its decoded copy. Gains (all >= 0;
    unused ones are ignored by the DSP and should be 0): PI: ``kp`` V/m, ``ki`` V/(m s); PR:
    ``kp`` V/m, ``ki`` V/m (resonant); DAC: ``kp`` V/m, ``ki`` V/(m s) on the amplitude error,
    ``kpb`` V/m, ``kib`` V/(m s) on the offset. Besides the per-field ranges, ``amplitude_m``
    <= ``travel_limit_m`` and ``voltage_amplitude_v`` <= ``voltage_limit_v``.

    Bath (v2): with flag ``HEATER`` the DSP runs the heater PI loop (the law of
    ``server.devices.sim.thermal.HeaterLoop``: duty = clamp(kp e + I, 0, 1), dI/dt = kp e / ti,
    at 10 Hz) to ``heater_setpoint_c`` (°C, < ``temperature_limit_c``, ``heater_kp_per_k`` >
    0) from START; without it the heater stays off and the setpoint is ignored. Whatever the
    flag, a fluid reading above ``temperature_limit_c`` (°C) trips ``over_temperature``.
    """

    TYPE: ClassVar[MsgType] = MsgType.CONFIGURE
    CODES: ClassVar[dict[str, type[IntEnum] | type[IntFlag]]] = {
        "controller": ControllerCode,
        "flags": ConfigFlags,
    }
    controller: ControllerCode
    frequency_hz: float
    amplitude_m: float = 0.0
    kp: float = 0.0
    ki: float = 0.0
    kpb: float = 0.0
    kib: float = 0.0
    voltage_amplitude_v: float = 0.0
    ramp_s: float = 0.0
    travel_limit_m: float = 1e-3
    voltage_limit_v: float = 42.0
    heartbeat_timeout_ms: int = DEFAULT_HEARTBEAT_TIMEOUT_MS
    decimation: int = 1
    flags: ConfigFlags = ConfigFlags.ANTIWINDUP
    heater_setpoint_c: float = 0.0
    temperature_limit_c: float = 80.0
    heater_kp_per_k: float = 0.10
    heater_ti_s: float = 120.0

    def _validate(self) -> None:
        lay = self.LAYOUT
        _uint(lay, "decimation", self.decimation, minimum=1)
        _uint(lay, "heartbeat_timeout_ms", self.heartbeat_timeout_ms, minimum=1)
        for f in lay.fields:
            if f.code == "f":
                positive = f.name in _CONFIGURE_POSITIVE
                value = _f32(lay, f.name, getattr(self, f.name), minimum=0.0, positive=positive)
                _set(self, f.name, value)
        if self.amplitude_m > self.travel_limit_m:
            raise _bad_value(
                lay.offset("amplitude_m"),
                f"amplitude_m={self.amplitude_m} exceeds travel_limit_m={self.travel_limit_m}",
            )
        if self.voltage_amplitude_v > self.voltage_limit_v:
            raise _bad_value(
                lay.offset("voltage_amplitude_v"),
                f"voltage_amplitude_v={self.voltage_amplitude_v} exceeds "
                f"voltage_limit_v={self.voltage_limit_v}",
            )
        if self.heater_on:
            if not self.heater_setpoint_c < self.temperature_limit_c:
                raise _bad_value(
                    lay.offset("heater_setpoint_c"),
                    f"heater_setpoint_c={self.heater_setpoint_c} must be below "
                    f"temperature_limit_c={self.temperature_limit_c}",
                )
            if not self.heater_kp_per_k > 0.0:
                raise _bad_value(
                    lay.offset("heater_kp_per_k"), "heater_kp_per_k must be > 0 with HEATER"
                )

    @property
    def heater_on(self) -> bool:
        """True when the heater loop runs (flag ``HEATER``)."""
        return bool(self.flags & ConfigFlags.HEATER)


@dataclass(frozen=True, slots=True)
class _EmptyCommand(_FixedPayload):
    """A host -> DSP command without a payload (a layout of no fields)."""

    @classmethod
    def _layout(cls) -> Layout:
        return Layout(cls.TYPE.name, ())


@dataclass(frozen=True, slots=True)
class Start(_EmptyCommand):
    """Host -> DSP: start the test with the last CONFIGURE (empty payload): streaming
    (SAMPLES, SLOW) and the heater loop; the coil is NOT driven until START_MOTION. ACK/NACK."""

    TYPE: ClassVar[MsgType] = MsgType.START


@dataclass(frozen=True, slots=True)
class StartMotion(_EmptyCommand):
    """Host -> DSP: drive the coil (soft ramp from this tick) in a run begun by START. Empty
    payload. ACK (also when already driving); NACK ``busy`` unless RUNNING."""

    TYPE: ClassVar[MsgType] = MsgType.START_MOTION


@dataclass(frozen=True, slots=True)
class Stop(_EmptyCommand):
    """Host -> DSP: ramp the coil down over ``ramp_s`` and switch the heater off at once;
    from TRIPPED: clear the trip. Empty payload. ACK (also when already idle)."""

    TYPE: ClassVar[MsgType] = MsgType.STOP


@dataclass(frozen=True, slots=True)
class Heartbeat(_FixedPayload):
    """Host -> DSP keep-alive (not acknowledged). ``flags`` may request a HELLO / STATUS.

    The DSP ramps the coil down on its own and trips HEARTBEAT_LOST when no valid host frame
    arrives for longer than ``heartbeat_timeout_ms`` while driving.
    """

    TYPE: ClassVar[MsgType] = MsgType.HEARTBEAT
    CODES: ClassVar[dict[str, type[IntEnum] | type[IntFlag]]] = {"flags": HeartbeatFlags}
    flags: HeartbeatFlags = HeartbeatFlags.NONE


#: One SAMPLES record: 24 bytes, little-endian, packed (fields: :data:`SAMPLE_RECORD_LAYOUT`).
SAMPLE_DTYPE: Final = SAMPLE_RECORD_LAYOUT.dtype()
SAMPLE_RECORD_LEN: Final = SAMPLE_DTYPE.itemsize  # 24
_SAMPLES_HEAD: Final = SAMPLES_HEAD_LAYOUT.struct  # first index, count, decimation: 12 bytes
SAMPLES_HEAD_LEN: Final = _SAMPLES_HEAD.size
_COUNT_OFFSET: Final = SAMPLES_HEAD_LAYOUT.offset("count")

SampleArray: TypeAlias = npt.NDArray[np.void]


@dataclass(frozen=True, slots=True, eq=False)
class Samples:
    """DSP -> host page of 1..40 consecutive (decimated) control samples.

    ``first_sample_index``: control-tick index of ``records[0]`` counted from the START that
    began the run (tick k is at k / sample_rate_hz s); record j is tick first + j * decimation.
    ``decimation``: the factor in effect. ``records``: read-only structured array of
    :data:`SAMPLE_DTYPE` (a writable or differently typed input is copied). Decoding is one
    ``np.frombuffer`` over the frame, no per-sample Python.
    """

    TYPE: ClassVar[MsgType] = MsgType.SAMPLES
    first_sample_index: int
    decimation: int
    records: SampleArray

    def __post_init__(self) -> None:
        _uint(SAMPLES_HEAD_LAYOUT, "first_sample_index", self.first_sample_index)
        _uint(SAMPLES_HEAD_LAYOUT, "decimation", self.decimation, minimum=1)
        rec = self.records
        if (
            not isinstance(rec, np.ndarray)
            or rec.ndim != 1
            or rec.dtype.names != SAMPLE_DTYPE.names
        ):
            raise _bad_value(
                SAMPLES_HEAD_LEN, "records must be a 1-D array with the fields of SAMPLE_DTYPE"
            )
        if not 1 <= rec.shape[0] <= MAX_SAMPLES_PER_PAGE:
            raise _bad_value(
                _COUNT_OFFSET, f"count={rec.shape[0]} outside [1, {MAX_SAMPLES_PER_PAGE}]"
            )
        if rec.dtype != SAMPLE_DTYPE or rec.flags.writeable or not rec.flags.c_contiguous:
            rec = np.array(rec, dtype=SAMPLE_DTYPE, order="C", copy=True)
            rec.flags.writeable = False
            _set(self, "records", rec)

    @classmethod
    def from_arrays(
        cls,
        first_sample_index: int,
        decimation: int,
        *,
        position_counts: npt.ArrayLike,
        voltage_v: npt.ArrayLike,
        friction_n: npt.ArrayLike,
        normal_force_n: npt.ArrayLike,
        amplitude_m: npt.ArrayLike,
        contact_potential_v: npt.ArrayLike | None = None,
    ) -> Samples:
        """Build a page from equal-length columns (units as in :data:`SAMPLE_DTYPE`);
        ``contact_potential_v`` defaults to 0 V (metal contact)."""
        cols = {
            "position_counts": position_counts,
            "voltage_v": voltage_v,
            "friction_n": friction_n,
            "normal_force_n": normal_force_n,
            "amplitude_m": amplitude_m,
            "contact_potential_v": (
                np.zeros(np.shape(position_counts))
                if contact_potential_v is None
                else contact_potential_v
            ),
        }
        arrays = {k: np.asarray(v) for k, v in cols.items()}
        n = arrays["position_counts"].shape[0] if arrays["position_counts"].ndim == 1 else -1
        if any(a.ndim != 1 or a.shape[0] != n for a in arrays.values()):
            raise _bad_value(SAMPLES_HEAD_LEN, "sample columns must be 1-D and of equal length")
        rec = np.empty(n, dtype=SAMPLE_DTYPE)
        for k, a in arrays.items():
            rec[k] = a
        return cls(first_sample_index, decimation, rec)

    @property
    def count(self) -> int:
        """Number of records N."""
        return int(self.records.shape[0])

    @property
    def next_sample_index(self) -> int:
        """Tick index the next page's first record will have if nothing is lost."""
        return self.first_sample_index + self.count * self.decimation

    @property
    def sample_indices(self) -> npt.NDArray[np.uint64]:
        """Control-tick index of each record."""
        steps = np.arange(self.count, dtype=np.uint64) * np.uint64(self.decimation)
        return np.uint64(self.first_sample_index) + steps

    def times_s(self, sample_rate_hz: float) -> npt.NDArray[np.float64]:
        """Time of each record since START, s."""
        return self.sample_indices.astype(np.float64) / float(sample_rate_hz)

    @property
    def position_m(self) -> npt.NDArray[np.float64]:
        """Position of each record, m."""
        return self.records["position_counts"].astype(np.float64) * POSITION_COUNT_M

    def payload(self) -> bytes:
        """12-byte page head + 24 bytes per record."""
        head = _SAMPLES_HEAD.pack(self.first_sample_index, self.count, self.decimation)
        return head + self.records.tobytes()

    @classmethod
    def from_payload(cls, payload: memoryview) -> Samples:
        """Parse; the records are a zero-copy read-only view of ``payload``."""
        if len(payload) < SAMPLES_HEAD_LEN:
            raise ProtocolError(
                ErrorCode.BAD_LENGTH, "SAMPLES payload shorter than its head", detail=len(payload)
            )
        first, n, dec = _SAMPLES_HEAD.unpack_from(payload, 0)
        if not 1 <= n <= MAX_SAMPLES_PER_PAGE:
            raise _bad_value(_COUNT_OFFSET, f"count={n} outside [1, {MAX_SAMPLES_PER_PAGE}]")
        _expect_len(payload, SAMPLES_HEAD_LEN + n * SAMPLE_RECORD_LEN, f"SAMPLES with N={n}")
        rec = np.frombuffer(payload, dtype=SAMPLE_DTYPE, count=n, offset=SAMPLES_HEAD_LEN)
        return cls(first, dec, rec)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Samples):
            return NotImplemented
        return (
            self.first_sample_index == other.first_sample_index
            and self.decimation == other.decimation
            and self.records.tobytes() == other.records.tobytes()
        )

    def __hash__(self) -> int:
        return hash((self.first_sample_index, self.decimation, self.records.tobytes()))

    def __repr__(self) -> str:
        return (
            f"Samples(first_sample_index={self.first_sample_index}, "
            f"decimation={self.decimation}, count={self.count})"
        )


#: SLOW ``motion_start_index`` before START_MOTION.
MOTION_NOT_STARTED: Final = (1 << 64) - 1
#: SLOW cadence while a run streams, Hz (the heater loop's rate).
SLOW_RATE_HZ: Final = 10
_SLOW_READINGS: Final = (
    "fluid_temperature_c",
    "heater_duty",
    "ambient_temperature_c",
    "ambient_rh_pct",
)


@dataclass(frozen=True, slots=True, eq=False)
class Slow(_FixedPayload):
    """DSP -> host at 10 Hz while a run streams: the bath and the air (readings, °C, %).

    ``sample_index`` is the control tick (since START, the clock of SAMPLES) at which the
    readings were taken; ``motion_start_index`` the first tick the coil was driven
    (:data:`MOTION_NOT_STARTED` before START_MOTION); ``heater_duty`` the duty the heater loop
    commanded, 0..1.
    The readings are float32 and may be NaN (channel not measured, see the capabilities);
    equality compares the payload bytes, so NaN readings compare equal.
    """

    TYPE: ClassVar[MsgType] = MsgType.SLOW
    sample_index: int
    fluid_temperature_c: float
    heater_duty: float
    ambient_temperature_c: float
    ambient_rh_pct: float
    motion_start_index: int = MOTION_NOT_STARTED

    def _validate(self) -> None:
        lay = self.LAYOUT
        _uint(lay, "sample_index", self.sample_index)
        _uint(lay, "motion_start_index", self.motion_start_index)
        for name in _SLOW_READINGS:
            try:
                v = float(_F32.unpack(_F32.pack(getattr(self, name)))[0])
            except (OverflowError, struct.error, TypeError) as exc:
                raise _bad_value(lay.offset(name), f"{name} is not a float32") from exc
            _set(self, name, v)
        if not 0.0 <= self.heater_duty <= 1.0:
            raise _bad_value(
                lay.offset("heater_duty"), f"heater_duty={self.heater_duty} outside [0, 1]"
            )

    @property
    def motion_started(self) -> bool:
        """True once the coil has been driven in this run."""
        return self.motion_start_index != MOTION_NOT_STARTED

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Slow):
            return NotImplemented
        return self.payload() == other.payload()

    def __hash__(self) -> int:
        return hash(self.payload())


@dataclass(frozen=True, slots=True)
class Centring(_FixedPayload):
    """DSP -> host after START_MOTION of a run configured with ``ConfigFlags.CENTRE``: the
    centring move before the drive (section 8.5b), once as it starts (``result`` MOVING,
    ``drive_index`` :data:`MOTION_NOT_STARTED`) and once as it ends (CENTRED or TIMEOUT);
    only the second when no move was needed (``drive_index`` = ``start_index``).

    ``start_index`` / ``drive_index`` are control ticks since START (the clock of SAMPLES):
    the move's first tick and the drive's first tick; the samples in between are the move's.
    Offsets are measured positions (m) at the move's start and (so far) end, ``holding_v``
    the centring PI's integral share (V), ``bursts`` the relaxation bursts run.
    """

    TYPE: ClassVar[MsgType] = MsgType.CENTRING
    CODES: ClassVar[dict[str, type[IntEnum] | type[IntFlag]]] = {"result": CentringResult}
    start_index: int
    drive_index: int
    start_offset_m: float
    offset_m: float
    holding_v: float
    result: CentringResult = CentringResult.CENTRED
    bursts: int = 0

    def _validate(self) -> None:
        lay = self.LAYOUT
        _uint(lay, "start_index", self.start_index)
        _uint(lay, "drive_index", self.drive_index)
        if self.drive_index < self.start_index:
            raise _bad_value(lay.offset("drive_index"), "drive_index before start_index")
        for name in ("start_offset_m", "offset_m", "holding_v"):
            _set(self, name, _f32(lay, name, getattr(self, name)))
        if (self.result == CentringResult.MOVING) != (self.drive_index == MOTION_NOT_STARTED):
            raise _bad_value(
                lay.offset("result"), f"{self.result!r} with drive_index {self.drive_index}"
            )
        _uint(lay, "bursts", self.bursts)

    @property
    def centred(self) -> bool:
        """True when the move reached the band with the holding force relaxed."""
        return self.result == CentringResult.CENTRED

    @property
    def ended(self) -> bool:
        """True for the message of the move's end (the drive starts at ``drive_index``)."""
        return self.result != CentringResult.MOVING

    def duration_s(self, sample_rate_hz: float) -> float:
        """The ended move's length, s (0 while it moves)."""
        return (self.drive_index - self.start_index) / sample_rate_hz if self.ended else 0.0


@dataclass(frozen=True, slots=True)
class Status(_FixedPayload):
    """DSP -> host at 10 Hz, on every state/trip change and on request.

    ``state`` :class:`State`; ``flags`` :class:`StatusFlags`; ``trip_mask`` :class:`Trip`
    bits latched since the trip (non-zero exactly when TRIPPED); ``rx_errors`` host frames the
    DSP rejected since boot (saturates at 2^32-1); ``samples_sent`` records sent in SAMPLES
    pages since the last START; ``samples_dropped`` records produced but not sent (TX full).
    """

    TYPE: ClassVar[MsgType] = MsgType.STATUS
    CODES: ClassVar[dict[str, type[IntEnum] | type[IntFlag]]] = {
        "state": State,
        "flags": StatusFlags,
        "trip_mask": Trip,
    }
    state: State
    flags: StatusFlags = StatusFlags.NONE
    trip_mask: Trip = Trip.NONE
    rx_errors: int = 0
    samples_sent: int = 0
    samples_dropped: int = 0

    def _validate(self) -> None:
        lay = self.LAYOUT
        if (self.state == State.TRIPPED) != bool(self.trip_mask):
            raise _bad_value(
                lay.offset("trip_mask"),
                f"trip_mask=0x{int(self.trip_mask):x} inconsistent with {self.state!r}",
            )
        for name in ("rx_errors", "samples_sent", "samples_dropped"):
            _uint(lay, name, getattr(self, name))


@dataclass(frozen=True, slots=True)
class Ack(_FixedPayload):
    """DSP -> host: the command with header seq ``acked_seq`` and type ``acked_type`` was
    accepted (CONFIGURE, START, STOP)."""

    TYPE: ClassVar[MsgType] = MsgType.ACK
    acked_seq: int
    acked_type: int

    def _validate(self) -> None:
        _uint(self.LAYOUT, "acked_seq", self.acked_seq)
        _set(self, "acked_type", _uint(self.LAYOUT, "acked_type", self.acked_type))


@dataclass(frozen=True, slots=True)
class Nack(_FixedPayload):
    """DSP -> host: the command ``acked_seq``/``acked_type`` was rejected with ``error``.

    ``detail``: BAD_VALUE -> payload byte offset of the offending field; BAD_LENGTH -> the
    received payload length, bytes; otherwise 0.
    """

    TYPE: ClassVar[MsgType] = MsgType.NACK
    CODES: ClassVar[dict[str, type[IntEnum] | type[IntFlag]]] = {"error": ErrorCode}
    acked_seq: int
    acked_type: int
    error: ErrorCode
    detail: int = 0

    def _validate(self) -> None:
        _uint(self.LAYOUT, "acked_seq", self.acked_seq)
        _set(self, "acked_type", _uint(self.LAYOUT, "acked_type", self.acked_type))
        _uint(self.LAYOUT, "detail", self.detail)


Message: TypeAlias = (
    Hello
    | Configure
    | Start
    | StartMotion
    | Stop
    | Heartbeat
    | Samples
    | Slow
    | Centring
    | Status
    | Ack
    | Nack
)

_DECODERS: Final[dict[int, Callable[[memoryview], Message]]] = {
    MsgType.HELLO: Hello.from_payload,
    MsgType.CONFIGURE: Configure.from_payload,
    MsgType.START: Start.from_payload,
    MsgType.START_MOTION: StartMotion.from_payload,
    MsgType.STOP: Stop.from_payload,
    MsgType.HEARTBEAT: Heartbeat.from_payload,
    MsgType.SAMPLES: Samples.from_payload,
    MsgType.SLOW: Slow.from_payload,
    MsgType.CENTRING: Centring.from_payload,
    MsgType.STATUS: Status.from_payload,
    MsgType.ACK: Ack.from_payload,
    MsgType.NACK: Nack.from_payload,
}


# ---------------------------------------------------------------------------------------------
# Frames
# ---------------------------------------------------------------------------------------------


def next_seq(seq: int) -> int:
    """The sequence number after ``seq`` (u32, wraps to 0)."""
    return (seq + 1) % SEQ_MODULUS


def encode_raw_frame(msg: Message, seq: int) -> bytes:
    """Header + payload + CRC-32 (before COBS). A HELLO carries its own version in the header."""
    _uint(HEADER_LAYOUT, "seq", seq)
    payload = msg.payload()
    version = msg.protocol_version if isinstance(msg, Hello) else PROTOCOL_VERSION
    body = HEADER.pack(version, int(msg.TYPE), len(payload), seq) + payload
    if len(body) + CRC_LEN > MAX_RAW_FRAME_LEN:
        raise ProtocolError(ErrorCode.BAD_LENGTH, "frame too long", detail=len(payload))
    return body + crc32(body).to_bytes(4, "little")


def encode_frame(msg: Message, seq: int) -> bytes:
    """The full wire bytes of ``msg`` with sequence number ``seq``, trailing 0x00 included."""
    return cobs_encode(encode_raw_frame(msg, seq)) + b"\x00"


def decode_raw_frame(raw: bytes) -> tuple[int, Message]:
    """Check and parse a COBS-decoded frame; returns (seq, message).

    Raises :class:`ProtocolError`, checked in this order: BAD_LENGTH (frame shorter than
    header + CRC or longer than 1024), BAD_CRC, BAD_VERSION (except HELLO, which parses at any
    version >= 1 so :func:`check_hello` can report it), BAD_LENGTH (header length field),
    UNKNOWN_TYPE, BAD_LENGTH (payload length for the type), BAD_VALUE.
    """
    n = len(raw)
    if not HEADER_LEN + CRC_LEN <= n <= MAX_RAW_FRAME_LEN:
        raise ProtocolError(ErrorCode.BAD_LENGTH, f"frame of {n} bytes", detail=min(n, 0xFFFF))
    body_len = n - CRC_LEN
    got = int.from_bytes(raw[body_len:], "little")
    want = crc32(memoryview(raw)[:body_len])
    if got != want:
        raise ProtocolError(ErrorCode.BAD_CRC, f"CRC 0x{got:08x}, computed 0x{want:08x}")
    version, msg_type, payload_len, seq = HEADER.unpack_from(raw, 0)
    if version != PROTOCOL_VERSION and not (msg_type == MsgType.HELLO and version >= 1):
        raise ProtocolError(
            ErrorCode.BAD_VERSION, f"frame version {version}, expected {PROTOCOL_VERSION}"
        )
    if payload_len != body_len - HEADER_LEN:
        raise ProtocolError(
            ErrorCode.BAD_LENGTH,
            f"header says {payload_len} payload bytes, frame has {body_len - HEADER_LEN}",
            detail=body_len - HEADER_LEN,
        )
    payload = memoryview(raw)[HEADER_LEN:body_len]
    if msg_type == MsgType.HELLO:
        return seq, Hello.from_payload(payload, header_version=version)
    decoder = _DECODERS.get(msg_type)
    if decoder is None:
        raise ProtocolError(ErrorCode.UNKNOWN_TYPE, f"message type 0x{msg_type:02x}")
    return seq, decoder(payload)


def decode_frame(frame: bytes | bytearray | memoryview) -> tuple[int, Message]:
    """Decode one COBS-encoded frame (one trailing 0x00 delimiter is allowed) to (seq, msg).

    Raises :class:`ProtocolError` (BAD_FRAMING for COBS errors, else see
    :func:`decode_raw_frame`) and nothing else, whatever the input.
    """
    data = bytes(frame)
    if data.endswith(b"\x00"):
        data = data[:-1]
    if len(data) > MAX_ENCODED_FRAME_LEN:
        raise ProtocolError(
            ErrorCode.BAD_FRAMING, f"encoded frame of {len(data)} bytes is too long"
        )
    return decode_raw_frame(cobs_decode(data))


# ---------------------------------------------------------------------------------------------
# Stream decoder
# ---------------------------------------------------------------------------------------------


class FrameDecoder:
    """Incremental decoder for a byte stream; never raises on bad input.

    Splits the stream at 0x00, decodes each frame and returns the good ones from
    :meth:`feed`. Bad frames only change counters:

    * ``crc_errors``: CRC mismatch;
    * ``framing_errors``: COBS errors, bad lengths, unknown types, oversized frames (more than
      ``max_frame_len`` bytes without a delimiter are dropped as they arrive: memory is bounded);
    * ``version_errors``: frames of another protocol version (HELLO excepted);
    * ``value_errors``: frames with a good CRC but an invalid field;
    * ``bytes_discarded``: non-delimiter bytes that did not end up in a good frame;
    * ``resyncs``: good frames that followed discarded bytes;
    * ``frames_ok``: good frames;
    * ``gaps_by_direction`` / ``sequence_gaps``: good frames whose seq is not the previous
      good frame's seq + 1 (mod 2^32) in the same direction. A HELLO restarts the count
      (the DSP rebooted) and is never a gap.

    Empty frames (consecutive delimiters) are idle fill and are ignored.
    """

    def __init__(self, max_frame_len: int = MAX_ENCODED_FRAME_LEN) -> None:
        if max_frame_len < 1:
            raise ValueError("max_frame_len must be >= 1")
        self.max_frame_len = max_frame_len
        self._buf = bytearray()
        self._overflow = False
        self._garbage = False
        self._last_seq: dict[Direction, int] = {}
        self.crc_errors = self.framing_errors = self.version_errors = self.value_errors = 0
        self.bytes_discarded = self.resyncs = self.frames_ok = 0
        self.gaps_by_direction: dict[Direction, int] = dict.fromkeys(Direction, 0)
        self.last_error: ProtocolError | None = None

    @property
    def sequence_gaps(self) -> int:
        """Sequence gaps over both directions."""
        return sum(self.gaps_by_direction.values())

    @property
    def errors(self) -> int:
        """All rejected frames."""
        return self.crc_errors + self.framing_errors + self.version_errors + self.value_errors

    @property
    def pending(self) -> int:
        """Bytes buffered of a frame whose delimiter has not arrived yet."""
        return len(self._buf)

    def counters(self) -> dict[str, int]:
        """All counters by name (for logs and telemetry)."""
        out = {
            "frames_ok": self.frames_ok,
            "crc_errors": self.crc_errors,
            "framing_errors": self.framing_errors,
            "version_errors": self.version_errors,
            "value_errors": self.value_errors,
            "bytes_discarded": self.bytes_discarded,
            "resyncs": self.resyncs,
            "sequence_gaps": self.sequence_gaps,
        }
        for d, n in self.gaps_by_direction.items():
            out[f"sequence_gaps_{d.name.lower()}"] = n
        return out

    def feed(self, data: bytes | bytearray | memoryview) -> list[tuple[int, Message]]:
        """Consume ``data`` (any chunking); return the good frames completed by it, in order."""
        chunk = bytes(data)
        out: list[tuple[int, Message]] = []
        start = 0
        n = len(chunk)
        while start < n:
            z = chunk.find(0, start)
            if z < 0:
                self._append(chunk[start:])
                break
            if z > start:
                self._append(chunk[start:z])
            self._end_frame(out)
            start = z + 1
        return out

    def _append(self, part: bytes) -> None:
        if self._overflow:
            self.bytes_discarded += len(part)
            return
        if len(self._buf) + len(part) > self.max_frame_len:
            self.bytes_discarded += len(self._buf) + len(part)
            self._buf.clear()
            self._overflow = True
            self._garbage = True
            self.framing_errors += 1
            self.last_error = ProtocolError(
                ErrorCode.BAD_FRAMING, f"more than {self.max_frame_len} bytes without a delimiter"
            )
            return
        self._buf += part

    def on_rejected(self, frame: bytes, error: ProtocolError) -> None:
        """Called with the COBS-encoded bytes of each delimited frame ``decode_frame``
        rejected (after the counters are updated). Does nothing; a DSP side overrides it to
        NACK the frame."""

    def _end_frame(self, out: list[tuple[int, Message]]) -> None:
        if self._overflow:
            self._overflow = False
            return
        if not self._buf:
            return
        frame = bytes(self._buf)
        self._buf.clear()
        try:
            seq, msg = decode_frame(frame)
        except ProtocolError as exc:
            self.last_error = exc
            self.bytes_discarded += len(frame)
            self._garbage = True
            if exc.code == ErrorCode.BAD_CRC:
                self.crc_errors += 1
            elif exc.code == ErrorCode.BAD_VERSION:
                self.version_errors += 1
            elif exc.code == ErrorCode.BAD_VALUE:
                self.value_errors += 1
            else:
                self.framing_errors += 1
            self.on_rejected(frame, exc)
            return
        self.frames_ok += 1
        if self._garbage:
            self.resyncs += 1
            self._garbage = False
        direction = direction_of(msg.TYPE)
        last = self._last_seq.get(direction)
        if last is not None and not isinstance(msg, Hello) and seq != next_seq(last):
            self.gaps_by_direction[direction] += 1
        self._last_seq[direction] = seq
        out.append((seq, msg))


# ---------------------------------------------------------------------------------------------
# Bandwidth arithmetic (docs/dsp-protocol.md, "Bandwidth")
# ---------------------------------------------------------------------------------------------

#: Decimation factors the bandwidth table considers (divisors of 10 000).
DECIMATION_STEPS: Final = (1, 2, 4, 5, 8, 10, 16, 20, 25, 40, 50, 80, 100)
#: STATUS cadence while running, Hz.
STATUS_RATE_HZ: Final = 10


def frame_wire_len(payload_len: int) -> int:
    """Worst-case bytes on the wire for a payload: header + payload + CRC, COBS, delimiter."""
    return cobs_max_encoded_len(HEADER_LEN + payload_len + CRC_LEN) + 1


def samples_per_page(decimation: int, sample_rate_hz: int = 10_000) -> int:
    """Records per page under the page rule: N <= 40 and span < PAGE_FLUSH_MS."""
    in_window = -(-sample_rate_hz * PAGE_FLUSH_MS // (1000 * decimation))  # ceil
    return max(1, min(MAX_SAMPLES_PER_PAGE, in_window))


def dsp_to_host_bytes_per_s(
    decimation: int,
    sample_rate_hz: int = 10_000,
    status_rate_hz: float = STATUS_RATE_HZ,
    slow_rate_hz: float = SLOW_RATE_HZ,
) -> float:
    """Worst-case DSP -> host load while running, bytes/s: SAMPLES pages + periodic STATUS +
    SLOW."""
    n = samples_per_page(decimation, sample_rate_hz)
    pages_per_s = sample_rate_hz / decimation / n
    page = frame_wire_len(SAMPLES_HEAD_LEN + n * SAMPLE_RECORD_LEN)
    status = status_rate_hz * frame_wire_len(Status.PAYLOAD_LEN)
    return pages_per_s * page + status + slow_rate_hz * frame_wire_len(Slow.PAYLOAD_LEN)


def link_utilisation(baud: int, decimation: int, sample_rate_hz: int = 10_000) -> float:
    """Fraction of an 8N1 UART's byte rate (baud / 10) the DSP -> host stream needs."""
    return dsp_to_host_bytes_per_s(decimation, sample_rate_hz) / (baud / UART_BITS_PER_BYTE)


def min_decimation(
    baud: int, max_utilisation: float = 0.8, sample_rate_hz: int = 10_000
) -> int | None:
    """Smallest factor of :data:`DECIMATION_STEPS` that keeps utilisation <= the limit."""
    for d in DECIMATION_STEPS:
        if link_utilisation(baud, d, sample_rate_hz) <= max_utilisation:
            return d
    return None
