"""The DSP binary protocol (server/devices/dsp/protocol.py against docs/dsp-protocol.md)."""

from __future__ import annotations

import itertools
import re
import struct
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from server.devices.dsp import protocol as p

SETTINGS = settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
DOC = Path(__file__).resolve().parents[1] / "docs" / "dsp-protocol.md"

# ---------------------------------------------------------------------------------------------
# Strategies
# ---------------------------------------------------------------------------------------------

u32 = st.integers(0, 2**32 - 1)
printable = st.text(st.characters(min_codepoint=0x20, max_codepoint=0x7E), max_size=32)
gain = st.floats(0.0, 1e12, allow_nan=False, allow_infinity=False)

hellos = st.builds(
    p.Hello,
    protocol_version=st.just(p.PROTOCOL_VERSION),
    firmware_id=printable,
    capabilities=u32.map(p.Capability),
    sample_rate_hz=st.integers(1, 2**32 - 1),
)


@st.composite
def configures(draw: st.DrawFn) -> p.Configure:
    travel = draw(st.floats(1e-6, 1.0))
    vlimit = draw(st.floats(0.1, 1000.0))
    limit = draw(st.floats(1.0, 500.0))
    return p.Configure(
        controller=draw(st.sampled_from(p.ControllerCode)),
        frequency_hz=draw(st.floats(0.01, 2500.0)),
        amplitude_m=draw(st.floats(0.0, travel)),
        kp=draw(gain),
        ki=draw(gain),
        kpb=draw(gain),
        kib=draw(gain),
        voltage_amplitude_v=draw(st.floats(0.0, vlimit)),
        ramp_s=draw(st.floats(0.0, 100.0)),
        travel_limit_m=travel,
        voltage_limit_v=vlimit,
        heartbeat_timeout_ms=draw(st.integers(1, 2**32 - 1)),
        decimation=draw(st.integers(1, 65535)),
        flags=p.ConfigFlags(draw(st.integers(0, 7))),
        heater_setpoint_c=draw(st.floats(0.0, 0.99 * limit)),
        temperature_limit_c=limit,
        heater_kp_per_k=draw(st.floats(1e-6, 100.0)),
        heater_ti_s=draw(st.floats(1e-3, 1e5)),
    )


@st.composite
def samples(draw: st.DrawFn) -> p.Samples:
    n = draw(st.integers(1, p.MAX_SAMPLES_PER_PAGE))
    raw = draw(st.binary(min_size=24 * n, max_size=24 * n))  # any bit pattern, NaN included
    return p.Samples(
        first_sample_index=draw(st.integers(0, 2**64 - 1)),
        decimation=draw(st.integers(1, 65535)),
        records=np.frombuffer(raw, dtype=p.SAMPLE_DTYPE),
    )


@st.composite
def statuses(draw: st.DrawFn) -> p.Status:
    state = draw(st.sampled_from(p.State))
    trips = draw(st.integers(1, p.TRIP_MASK_DEFINED)) if state == p.State.TRIPPED else 0
    return p.Status(
        state=state,
        flags=p.StatusFlags(draw(st.integers(0, 7))),
        trip_mask=p.Trip(trips),
        rx_errors=draw(u32),
        samples_sent=draw(st.integers(0, 2**64 - 1)),
        samples_dropped=draw(u32),
    )


messages: st.SearchStrategy[p.Message] = st.one_of(
    hellos,
    configures(),
    st.just(p.Start()),
    st.just(p.StartMotion()),
    st.just(p.Stop()),
    st.builds(p.Heartbeat, flags=st.integers(0, 3).map(p.HeartbeatFlags)),
    samples(),
    st.builds(
        p.Slow,
        sample_index=st.integers(0, 2**64 - 1),
        fluid_temperature_c=st.floats(width=32),
        heater_duty=st.floats(0.0, 1.0, width=32),
        ambient_temperature_c=st.floats(width=32),
        ambient_rh_pct=st.floats(width=32),
        motion_start_index=st.integers(0, 2**64 - 1),
    ),
    st.builds(
        p.Centring,
        start_index=st.integers(0, 2**40),
        drive_index=st.integers(2**40, 2**64 - 2),
        start_offset_m=st.floats(-0.0009765625, 0.0009765625, width=32),
        offset_m=st.floats(-0.0009765625, 0.0009765625, width=32),
        holding_v=st.floats(-42.0, 42.0, width=32),
        result=st.sampled_from([p.CentringResult.CENTRED, p.CentringResult.TIMEOUT]),
        bursts=st.integers(0, 255),
    ),
    statuses(),
    st.builds(p.Ack, acked_seq=u32, acked_type=st.integers(0, 255)),
    st.builds(
        p.Nack,
        acked_seq=u32,
        acked_type=st.integers(0, 255),
        error=st.sampled_from(p.ErrorCode),
        detail=st.integers(0, 65535),
    ),
)

#: DAC at 50 Hz / 100 um with the paper's gains (also the document's CONFIGURE vector).
DAC_CONFIGURE = p.Configure(
    p.ControllerCode.DAC, 50.0, 100e-6, kp=5e4, ki=5e6, kpb=5e4, kib=5e6, ramp_s=0.5
)
# One hand-written example per message type.
EXAMPLES: list[p.Message] = [
    p.Hello(2, "hfrr-dsp 2.0.0", p.Capability.DAC | p.Capability.PI | p.Capability.HEATER, 10_000),
    DAC_CONFIGURE,
    p.Configure(p.ControllerCode.OPEN_LOOP, 30.0, voltage_amplitude_v=10.0, decimation=25),
    p.Configure(
        p.ControllerCode.DAC,
        50.0,
        200e-6,
        kp=5e3,
        ki=7e5,
        flags=p.ConfigFlags.ANTIWINDUP | p.ConfigFlags.HEATER,
        heater_setpoint_c=60.0,
    ),
    p.Start(),
    p.StartMotion(),
    p.Stop(),
    p.Heartbeat(p.HeartbeatFlags.REQUEST_HELLO | p.HeartbeatFlags.REQUEST_STATUS),
    p.Samples.from_arrays(
        12_345,
        2,
        position_counts=np.arange(-20, 20),
        voltage_v=np.linspace(-42, 42, 40),
        friction_n=np.linspace(-3, 3, 40),
        normal_force_n=np.full(40, 6.0),
        amplitude_m=np.full(40, 1e-4),
        contact_potential_v=np.linspace(0.0, 0.015, 40),
    ),
    p.Slow(40_000, 59.875, 0.3125, 22.5, 45.0, motion_start_index=30_000),
    p.Slow(1_000, float("nan"), 0.0, float("nan"), float("nan")),
    p.Centring(30_000, p.MOTION_NOT_STARTED, -690e-6, -690e-6, 0.0, p.CentringResult.MOVING),
    p.Centring(30_000, 33_400, -690e-6, 1e-6, 0.0645, p.CentringResult.CENTRED, bursts=1),
    p.Status(p.State.TRIPPED, p.StatusFlags.CONFIGURED, p.Trip.TRAVEL | p.Trip.HEARTBEAT_LOST),
    p.Status(p.State.TRIPPED, p.StatusFlags.CONFIGURED, p.Trip.OVER_TEMPERATURE),
    p.Ack(7, p.MsgType.CONFIGURE),
    p.Nack(8, p.MsgType.CONFIGURE, p.ErrorCode.BAD_VALUE, detail=28),
]


def raw_frame(
    msg_type: int,
    payload: bytes,
    seq: int = 0,
    *,
    version: int = p.PROTOCOL_VERSION,
    length: int | None = None,
) -> bytes:
    """A hand-built decoded frame with a correct CRC (independent of encode_raw_frame)."""
    n = len(payload) if length is None else length
    body = struct.pack("<BBHI", version, msg_type, n, seq) + payload
    return body + struct.pack("<I", crc32_reference(body))


def crc32_reference(data: bytes) -> int:
    """Bit-by-bit CRC-32 from the document's parameters (poly 0x04C11DB7 reflected)."""
    crc = 0xFFFFFFFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = (crc >> 1) ^ 0xEDB88320 if crc & 1 else crc >> 1
    return crc ^ 0xFFFFFFFF


# ---------------------------------------------------------------------------------------------
# CRC and COBS
# ---------------------------------------------------------------------------------------------


def test_crc_check_value_and_residue() -> None:
    assert p.crc32(b"123456789") == 0xCBF43926
    assert crc32_reference(b"123456789") == 0xCBF43926
    body = b"123456789"
    assert p.crc32(body + p.crc32(body).to_bytes(4, "little")) == 0x2144DF1C


@SETTINGS
@given(st.binary(max_size=300))
def test_crc_matches_bitwise_reference(data: bytes) -> None:
    assert p.crc32(data) == crc32_reference(data)


def _h(s: str) -> bytes:
    return bytes.fromhex(s)


_R254 = bytes(range(1, 255))  # 01 .. FE
COBS_VECTORS = [  # Cheshire & Baker / Wikipedia "Consistent Overhead Byte Stuffing" examples
    (b"", _h("01")),
    (_h("00"), _h("01 01")),
    (_h("00 00"), _h("01 01 01")),
    (_h("00 11 00"), _h("01 02 11 01")),
    (_h("11 22 00 33"), _h("03 11 22 02 33")),
    (_h("11 22 33 44"), _h("05 11 22 33 44")),
    (_h("11 00 00 00"), _h("02 11 01 01 01")),
    (_R254, b"\xff" + _R254),
    (b"\x00" + _R254, b"\x01\xff" + _R254),
    (_R254 + b"\xff", b"\xff" + _R254 + b"\x02\xff"),
    (bytes(range(2, 256)) + b"\x00", b"\xff" + bytes(range(2, 256)) + b"\x01\x01"),
    (bytes(range(3, 256)) + b"\x00\x01", b"\xfe" + bytes(range(3, 256)) + b"\x02\x01"),
]


@pytest.mark.parametrize(("plain", "encoded"), COBS_VECTORS)
def test_cobs_known_vectors(plain: bytes, encoded: bytes) -> None:
    assert p.cobs_encode(plain) == encoded
    assert p.cobs_decode(encoded) == plain


@SETTINGS
@given(st.binary(max_size=2000) | st.lists(st.sampled_from([0, 1, 255]), max_size=800).map(bytes))
def test_cobs_round_trip_no_zero_bounded_overhead(data: bytes) -> None:
    enc = p.cobs_encode(data)
    assert 0 not in enc
    assert len(enc) <= p.cobs_max_encoded_len(len(data))
    assert p.cobs_decode(enc) == data


@pytest.mark.parametrize("bad", [b"", b"\x00", b"\x05\x11\x22", b"\x02\x11\x00\x01", b"\xff"])
def test_cobs_decode_rejects_malformed(bad: bytes) -> None:
    with pytest.raises(p.ProtocolError) as err:
        p.cobs_decode(bad)
    assert err.value.code == p.ErrorCode.BAD_FRAMING


# ---------------------------------------------------------------------------------------------
# Messages and frames
# ---------------------------------------------------------------------------------------------


def test_examples_cover_every_message_type() -> None:
    assert {m.TYPE for m in EXAMPLES} == set(p.MsgType)


@pytest.mark.parametrize("msg", EXAMPLES, ids=lambda m: type(m).__name__)
def test_round_trip_example(msg: p.Message) -> None:
    wire = p.encode_frame(msg, 0xFFFF_FFFF)
    assert wire.endswith(b"\x00") and wire.count(0) == 1
    assert p.decode_frame(wire) == (0xFFFF_FFFF, msg)
    assert p.decode_frame(wire[:-1]) == (0xFFFF_FFFF, msg)


@SETTINGS
@given(msg=messages, seq=u32)
def test_round_trip_every_message_type(msg: p.Message, seq: int) -> None:
    wire = p.encode_frame(msg, seq)
    assert wire.count(0) == 1 and wire[-1] == 0
    assert len(wire) <= p.frame_wire_len(len(msg.payload())) <= p.MAX_WIRE_FRAME_LEN
    got_seq, got = p.decode_frame(wire)
    assert got_seq == seq
    assert got == msg
    assert type(got) is type(msg)
    assert p.FrameDecoder().feed(wire) == [(seq, msg)]


@pytest.mark.parametrize(
    ("cls", "payload_len", "wire_len"),
    [
        (p.Hello, 41, 55),
        (p.Configure, 64, 78),
        (p.Start, 0, 14),
        (p.StartMotion, 0, 14),
        (p.Stop, 0, 14),
        (p.Slow, 32, 46),
        (p.Centring, 30, 44),
        (p.Heartbeat, 1, 15),
        (p.Status, 20, 34),
        (p.Ack, 5, 19),
        (p.Nack, 8, 22),
    ],
)
def test_fixed_payload_sizes(cls: Any, payload_len: int, wire_len: int) -> None:
    assert payload_len == cls.PAYLOAD_LEN
    assert p.frame_wire_len(payload_len) == wire_len
    example = next(m for m in EXAMPLES if type(m) is cls)
    assert len(example.payload()) == payload_len


def test_samples_page_layout() -> None:
    assert p.SAMPLE_DTYPE.itemsize == p.SAMPLE_RECORD_LEN == 24
    assert p.SAMPLE_DTYPE.names == (
        "position_counts",
        "voltage_v",
        "friction_n",
        "normal_force_n",
        "amplitude_m",
        "contact_potential_v",
    )
    record = np.array([(-2, 1.5, -0.25, 6.0, 1e-4, 0.015)], dtype=p.SAMPLE_DTYPE)
    assert record.tobytes() == struct.pack("<ifffff", -2, 1.5, -0.25, 6.0, 1e-4, 0.015)
    full = next(m for m in EXAMPLES if isinstance(m, p.Samples))
    assert full.count == p.MAX_SAMPLES_PER_PAGE == 40
    assert len(full.payload()) == 12 + 24 * 40 == 972 <= p.MAX_PAYLOAD_LEN
    assert len(p.encode_raw_frame(full, 0)) == 984 <= p.MAX_RAW_FRAME_LEN == 1024
    assert p.frame_wire_len(972) == 989
    assert p.frame_wire_len(p.MAX_PAYLOAD_LEN) == p.MAX_WIRE_FRAME_LEN == 1030


def test_samples_decode_to_numpy_view() -> None:
    page = p.Samples.from_arrays(
        1000,
        4,
        position_counts=[200, -3, 7],
        voltage_v=[1.5, -2.0, 0.0],
        friction_n=[0.25, -0.25, 1.0],
        normal_force_n=[6.0, 6.0, 6.5],
        amplitude_m=[1e-4, 1e-4, 2e-4],
    )
    _, got = p.decode_frame(p.encode_frame(page, 1))
    assert isinstance(got, p.Samples)
    rec = got.records
    assert rec.dtype == p.SAMPLE_DTYPE
    assert not rec.flags.writeable
    assert rec.base is not None  # a view of the frame bytes, not a Python-built copy
    assert rec["position_counts"].tolist() == [200, -3, 7]
    np.testing.assert_array_equal(rec["voltage_v"], np.array([1.5, -2.0, 0.0], dtype=np.float32))
    np.testing.assert_allclose(got.position_m, [1e-4, -1.5e-6, 3.5e-6])
    assert got.sample_indices.tolist() == [1000, 1004, 1008]
    assert got.next_sample_index == 1012
    np.testing.assert_allclose(got.times_s(10_000), [0.1, 0.1004, 0.1008])


def test_samples_copy_writable_input() -> None:
    rec = np.zeros(3, dtype=p.SAMPLE_DTYPE)
    page = p.Samples(0, 1, rec)
    rec["voltage_v"] = 5.0
    assert page.records["voltage_v"].tolist() == [0.0, 0.0, 0.0]
    assert not page.records.flags.writeable


def test_float_fields_are_float32_on_construction() -> None:
    cfg = p.Configure(p.ControllerCode.PI, 30.1, 1e-4, kp=0.1)
    assert cfg.kp == float(np.float32(0.1)) != 0.1
    assert cfg.frequency_hz == float(np.float32(30.1))
    assert p.decode_frame(p.encode_frame(cfg, 3))[1] == cfg


@pytest.mark.parametrize(
    ("kwargs", "offset"),
    [
        ({"controller": 4}, 0),
        ({"flags": 0x10}, 1),  # 0x08 is CENTRE; bits 4..7 reserved
        ({"decimation": 0}, 2),
        ({"decimation": 65536}, 2),
        ({"heartbeat_timeout_ms": 0}, 4),
        ({"kp": -1.0}, 8),
        ({"kib": float("nan")}, 20),
        ({"frequency_hz": 0.0}, 24),
        ({"frequency_hz": float("inf")}, 24),
        ({"amplitude_m": 2e-3, "travel_limit_m": 1e-3}, 28),
        ({"voltage_amplitude_v": 50.0, "voltage_limit_v": 42.0}, 32),
        ({"ramp_s": -0.1}, 36),
        ({"travel_limit_m": 0.0, "amplitude_m": 0.0}, 40),
        ({"voltage_limit_v": 1e39}, 44),
        ({"heater_setpoint_c": -1.0}, 48),
        ({"heater_setpoint_c": float("nan")}, 48),
        ({"flags": 0x05, "heater_setpoint_c": 80.0}, 48),  # not below the limit
        ({"temperature_limit_c": 0.0}, 52),
        ({"flags": 0x05, "heater_setpoint_c": 60.0, "heater_kp_per_k": 0.0}, 56),
        ({"heater_ti_s": 0.0}, 60),
    ],
)
def test_configure_rejects_bad_values(kwargs: dict[str, object], offset: int) -> None:
    args: dict[str, object] = {"controller": p.ControllerCode.DAC, "frequency_hz": 50.0}
    args.update(kwargs)
    with pytest.raises(p.ProtocolError) as err:
        p.Configure(**args)  # type: ignore[arg-type]
    assert err.value.code == p.ErrorCode.BAD_VALUE
    assert err.value.detail == offset
    assert isinstance(err.value, ValueError)


@pytest.mark.parametrize(
    "build",
    [
        lambda: p.Hello(0, "x", p.Capability.NONE, 10_000),
        lambda: p.Hello(1, "é", p.Capability.NONE, 10_000),
        lambda: p.Hello(1, "x" * 33, p.Capability.NONE, 10_000),
        lambda: p.Hello(1, "x", p.Capability.NONE, 0),
        lambda: p.Heartbeat(p.HeartbeatFlags(4)),
        lambda: p.Status(p.State.RUNNING, trip_mask=p.Trip.TRAVEL),
        lambda: p.Status(p.State.TRIPPED),
        lambda: p.Status(p.State.TRIPPED, trip_mask=p.Trip(0x100)),
        lambda: p.Status(p.State.IDLE, p.StatusFlags(8)),
        lambda: p.Slow(0, 60.0, 1.5, 22.0, 40.0),
        lambda: p.Slow(0, 60.0, float("nan"), 22.0, 40.0),
        lambda: p.Slow(-1, 60.0, 0.5, 22.0, 40.0),
        lambda: p.Centring(10, 5, 0.0, 0.0, 0.0),  # the drive before the move
        lambda: p.Centring(10, 20, 0.0, 0.0, 0.0, p.CentringResult.MOVING),  # moving: no end
        lambda: p.Centring(10, p.MOTION_NOT_STARTED, 0.0, 0.0, 0.0),  # ended: an end tick
        lambda: p.Centring(0, 0, float("nan"), 0.0, 0.0),
        lambda: p.Centring(0, 0, 0.0, 0.0, 0.0, 3),  # type: ignore[arg-type]
        lambda: p.Status(4),  # type: ignore[arg-type]
        lambda: p.Ack(2**32, 0x82),
        lambda: p.Nack(1, 0x82, 0),  # type: ignore[arg-type]
        lambda: p.Samples(0, 1, np.zeros(41, dtype=p.SAMPLE_DTYPE)),
        lambda: p.Samples(0, 1, np.zeros(0, dtype=p.SAMPLE_DTYPE)),
        lambda: p.Samples(0, 0, np.zeros(1, dtype=p.SAMPLE_DTYPE)),
        lambda: p.Samples(0, 1, np.zeros(3)),  # type: ignore[arg-type]
        lambda: p.Samples.from_arrays(
            0,
            1,
            position_counts=[1, 2],
            voltage_v=[1.0],
            friction_n=[1, 2],
            normal_force_n=[1, 2],
            amplitude_m=[1, 2],
        ),
    ],
)
def test_messages_reject_bad_values(build: object) -> None:
    with pytest.raises(p.ProtocolError) as err:
        build()  # type: ignore[operator]
    assert err.value.code == p.ErrorCode.BAD_VALUE


def test_encode_frame_rejects_bad_seq() -> None:
    with pytest.raises(p.ProtocolError):
        p.encode_frame(p.Start(), 2**32)
    with pytest.raises(p.ProtocolError):
        p.encode_frame(p.Start(), -1)


def _flip_last(raw: bytes) -> bytes:
    return raw[:-1] + bytes((raw[-1] ^ 0x01,))


def _patch(payload: bytes, offset: int, value: int) -> bytes:
    return payload[:offset] + bytes((value,)) + payload[offset + 1 :]


def _hello_payload(
    version: int = p.PROTOCOL_VERSION, fid: bytes = b"fw", rate: int = 10_000
) -> bytes:
    return struct.pack("<B32sII", version, fid, 0, rate)


_CFG = DAC_CONFIGURE.payload()


@pytest.mark.parametrize(
    ("raw", "code"),
    [
        (b"\x01\x82\x00\x00\x00\x00\x00", p.ErrorCode.BAD_LENGTH),  # < header + CRC
        (raw_frame(0x03, bytes(p.MAX_PAYLOAD_LEN + 1)), p.ErrorCode.BAD_LENGTH),  # > 1024
        (_flip_last(raw_frame(0x82, b"", 5)), p.ErrorCode.BAD_CRC),
        (raw_frame(0x82, b"", version=1), p.ErrorCode.BAD_VERSION),  # a v1 frame
        (
            raw_frame(0x03, struct.pack("<QHH", 0, 1, 1) + bytes(20), version=1),
            p.ErrorCode.BAD_VERSION,
        ),
        (raw_frame(0x82, b"", version=3), p.ErrorCode.BAD_VERSION),
        (raw_frame(0x01, _hello_payload(0), version=0), p.ErrorCode.BAD_VERSION),
        (raw_frame(0x82, b"", length=1), p.ErrorCode.BAD_LENGTH),
        (raw_frame(0x00, b""), p.ErrorCode.UNKNOWN_TYPE),
        (raw_frame(0x86, b""), p.ErrorCode.UNKNOWN_TYPE),
        (raw_frame(0x08, b""), p.ErrorCode.UNKNOWN_TYPE),
        (raw_frame(0x85, b""), None),
        (raw_frame(0x85, b"\x00"), p.ErrorCode.BAD_LENGTH),
        (raw_frame(0x06, struct.pack("<QQffff", 5, 2**64 - 1, 60.0, 0.5, 22.0, 40.0)), None),
        (
            raw_frame(0x06, struct.pack("<QQffff", 5, 0, 60.0, 2.0, 22.0, 40.0)),
            p.ErrorCode.BAD_VALUE,
        ),
        (raw_frame(0x06, bytes(31)), p.ErrorCode.BAD_LENGTH),
        (raw_frame(0x82, b"\x00"), p.ErrorCode.BAD_LENGTH),
        (raw_frame(0x84, b""), p.ErrorCode.BAD_LENGTH),
        (raw_frame(0x84, b"\x80"), p.ErrorCode.BAD_VALUE),
        (raw_frame(0x81, _CFG), None),
        (raw_frame(0x81, _patch(_CFG, 0, 7)), p.ErrorCode.BAD_VALUE),
        (raw_frame(0x81, _patch(_CFG, 1, 0x80)), p.ErrorCode.BAD_VALUE),
        (raw_frame(0x81, _CFG[:-1]), p.ErrorCode.BAD_LENGTH),
        (raw_frame(0x03, struct.pack("<QHH", 0, 1, 1) + bytes(24)), None),
        (raw_frame(0x03, struct.pack("<QHH", 0, 1, 1) + bytes(20)), p.ErrorCode.BAD_LENGTH),  # v1
        (raw_frame(0x03, struct.pack("<QHH", 0, 0, 1)), p.ErrorCode.BAD_VALUE),
        (raw_frame(0x03, struct.pack("<QHH", 0, 1, 0) + bytes(24)), p.ErrorCode.BAD_VALUE),
        (raw_frame(0x03, struct.pack("<QHH", 0, 41, 1) + bytes(48)), p.ErrorCode.BAD_VALUE),
        (raw_frame(0x03, struct.pack("<QHH", 0, 2, 1) + bytes(24)), p.ErrorCode.BAD_LENGTH),
        (raw_frame(0x03, b"\x00" * 11), p.ErrorCode.BAD_LENGTH),
        (raw_frame(0x02, bytes(20)), None),
        (raw_frame(0x02, b"\x03" + bytes(19)), p.ErrorCode.BAD_VALUE),  # tripped, no trip bit
        (raw_frame(0x05, struct.pack("<IBBH", 1, 0x82, 7, 0)), None),
        (raw_frame(0x05, struct.pack("<IBBH", 1, 0x82, 99, 0)), p.ErrorCode.BAD_VALUE),
        (raw_frame(0x01, _hello_payload()), None),
        (raw_frame(0x01, _hello_payload(fid=b"ab\x00c")), p.ErrorCode.BAD_VALUE),
        (raw_frame(0x01, _hello_payload(fid=b"\xe9")), p.ErrorCode.BAD_VALUE),
        (raw_frame(0x01, _hello_payload(rate=0)), p.ErrorCode.BAD_VALUE),
        (raw_frame(0x01, _hello_payload(version=1)), p.ErrorCode.BAD_VALUE),  # header says 2
    ],
)
def test_decode_errors_are_classified(raw: bytes, code: p.ErrorCode | None) -> None:
    if code is None:  # the unmodified control case decodes
        p.decode_frame(p.cobs_encode(raw))
        return
    with pytest.raises(p.ProtocolError) as err:
        p.decode_frame(p.cobs_encode(raw))
    assert err.value.code == code


def test_hand_built_frame_matches_encoder() -> None:
    payload = struct.pack("<IB", 41, 0x83)
    assert p.encode_raw_frame(p.Ack(41, p.MsgType.STOP), 9) == raw_frame(0x04, payload, 9)


def test_decode_frame_rejects_internal_delimiter_and_oversize() -> None:
    wire = p.encode_frame(p.Start(), 1)
    with pytest.raises(p.ProtocolError) as err:
        p.decode_frame(wire + wire)
    assert err.value.code == p.ErrorCode.BAD_FRAMING
    with pytest.raises(p.ProtocolError) as err:
        p.decode_frame(b"\x01" * (p.MAX_ENCODED_FRAME_LEN + 1))
    assert err.value.code == p.ErrorCode.BAD_FRAMING


def test_hello_of_other_version_is_parsed_and_check_hello_reports_it() -> None:
    v2 = p.Hello(2, "fw-a", p.Capability.DAC, 10_000)
    p.check_hello(v2)
    p.check_hello(v2, require=p.Capability.DAC)
    with pytest.raises(p.ProtocolError) as err:
        p.check_hello(v2, require=p.Capability.DAC | p.Capability.HEATER)
    assert err.value.code == p.ErrorCode.BAD_VALUE and "HEATER" in str(err.value)

    # A future DSP: version 3 header, the frozen 41 bytes and then fields v2 does not know.
    future_payload = b"\x03" + v2.payload()[1:] + b"\xaa" * 16
    _, hello = p.decode_frame(p.cobs_encode(raw_frame(0x01, future_payload, 0, version=3)))
    assert isinstance(hello, p.Hello)
    assert hello.protocol_version == 3 and hello.firmware_id == "fw-a"
    with pytest.raises(p.ProtocolError) as err:
        p.check_hello(hello)
    assert err.value.code == p.ErrorCode.BAD_VERSION
    assert "version 3" in str(err.value) and "version 2" in str(err.value)

    # The same from encode_frame (a HELLO carries its own version in the header).
    old = p.Hello(3, "fw-b", p.Capability.NONE, 10_000)
    assert p.encode_raw_frame(old, 0)[0] == 3
    assert p.decode_frame(p.encode_frame(old, 0))[1] == old
    # A v2 HELLO must be exactly 41 bytes.
    with pytest.raises(p.ProtocolError) as err:
        p.decode_frame(p.cobs_encode(raw_frame(0x01, v2.payload() + b"\x00", 0)))
    assert err.value.code == p.ErrorCode.BAD_LENGTH


def test_v1_dsp_is_recognised_by_its_hello_and_refused_never_misread() -> None:
    """A protocol-v1 DSP (the byte vectors of the v1 document): its HELLO parses, check_hello
    refuses it naming both versions; every other v1 frame is a version error, never data."""
    v1_hello = raw_frame(0x01, _hello_payload(version=1, fid=b"hfrr-dsp 1.0.0"), 0, version=1)
    _, hello = p.decode_frame(p.cobs_encode(v1_hello))
    assert isinstance(hello, p.Hello) and hello.protocol_version == 1
    with pytest.raises(p.ProtocolError) as err:
        p.check_hello(hello)
    text = str(err.value)
    assert err.value.code == p.ErrorCode.BAD_VERSION
    assert "speaks protocol version 1" in text and "version 2" in text
    assert "update the DSP firmware" in text
    # The v1 document's SAMPLES vector (seq 3, N = 2, 20-byte records) and its ACK vector.
    v1_samples = bytes.fromhex(
        "04 01 03 34 02 03 01 01 02 64 01 01 01 01 01 01 02 02 02 01 02 c8 01 01"
        "01 01 03 c0 3f 01 03 80 3e 01 0b c0 40 17 b7 d1 38 fd ff ff ff 01 01 02"
        "c0 01 03 80 be 01 0b c0 40 17 b7 d1 38 4b d4 ff 92 00"
    )
    v1_ack = bytes.fromhex("04 01 04 05 02 01 01 01 02 01 01 01 06 82 c5 d7 1e 89 00")
    dec = p.FrameDecoder()
    assert dec.feed(v1_samples + v1_ack) == []
    assert dec.version_errors == 2 and dec.frames_ok == 0


# ---------------------------------------------------------------------------------------------
# Robustness
# ---------------------------------------------------------------------------------------------


@SETTINGS
@given(st.lists(st.binary(max_size=1500), max_size=5))
def test_random_bytes_never_raise_only_counters_change(chunks: list[bytes]) -> None:
    dec = p.FrameDecoder()
    for chunk in chunks:
        assert dec.feed(chunk) == []
        assert dec.pending <= dec.max_frame_len
    data = b"".join(chunks)
    assert dec.frames_ok == 0
    assert dec.bytes_discarded + dec.pending == len(data) - data.count(0)
    assert dec.resyncs == 0 and dec.sequence_gaps == 0
    if dec.bytes_discarded:
        assert dec.errors >= 1 and dec.last_error is not None


@SETTINGS
@given(msg=messages, seq=u32, data=st.data())
def test_truncated_frames_raise_protocol_error(
    msg: p.Message, seq: int, data: st.DataObject
) -> None:
    enc = p.encode_frame(msg, seq)[:-1]
    cut = data.draw(st.integers(0, len(enc) - 1))
    with pytest.raises(p.ProtocolError):
        p.decode_frame(enc[:cut])
    with pytest.raises(p.ProtocolError):
        p.decode_frame(enc[cut + 1 :] if cut + 1 < len(enc) else b"")


@SETTINGS
@given(a=messages, b=messages, sa=u32, sb=u32, data=st.data())
def test_spliced_frames_raise_only_protocol_error(
    a: p.Message, b: p.Message, sa: int, sb: int, data: st.DataObject
) -> None:
    wa, wb = p.encode_frame(a, sa), p.encode_frame(b, sb)
    i = data.draw(st.integers(0, len(wa)))
    j = data.draw(st.integers(0, len(wb)))
    spliced = wa[:i] + wb[j:]
    try:
        got = p.decode_frame(spliced)
    except p.ProtocolError:
        return
    assert got in ((sa, a), (sb, b))


@SETTINGS
@given(garbage=st.binary(max_size=3000), msg=messages, seq=u32)
def test_sync_after_garbage_and_delimiter(garbage: bytes, msg: p.Message, seq: int) -> None:
    dec = p.FrameDecoder()
    assert dec.feed(garbage + b"\x00" + p.encode_frame(msg, seq)) == [(seq, msg)]
    assert dec.frames_ok == 1
    discarded = len(garbage) - garbage.count(0)
    assert dec.bytes_discarded == discarded
    assert dec.resyncs == (1 if discarded else 0)


@SETTINGS
@given(garbage=st.binary(max_size=3000), m1=messages, m2=messages)
def test_sync_returns_within_one_frame(garbage: bytes, m1: p.Message, m2: p.Message) -> None:
    # No delimiter after the garbage: at worst the first frame is lost, never the second.
    out = p.FrameDecoder().feed(garbage + p.encode_frame(m1, 1) + p.encode_frame(m2, 2))
    assert out[-1] == (2, m2)
    assert out in ([(2, m2)], [(1, m1), (2, m2)])
    if not garbage or garbage.endswith(b"\x00"):
        assert out == [(1, m1), (2, m2)]


def test_oversized_garbage_is_dropped_with_bounded_memory() -> None:
    dec = p.FrameDecoder()
    frame = p.encode_frame(p.Status(p.State.IDLE), 4)
    for _ in range(20):
        assert dec.feed(b"\x55" * 500) == []
        assert dec.pending <= p.MAX_ENCODED_FRAME_LEN
    assert dec.feed(b"\x00" + frame) == [(4, p.Status(p.State.IDLE))]
    assert dec.framing_errors == 1
    assert dec.bytes_discarded == 10_000
    assert dec.resyncs == 1


def test_empty_frames_are_idle_fill() -> None:
    dec = p.FrameDecoder()
    assert dec.feed(b"\x00\x00\x00" + p.encode_frame(p.Stop(), 0) + b"\x00\x00") == [(0, p.Stop())]
    assert dec.counters() == {**dict.fromkeys(dec.counters(), 0), "frames_ok": 1}


def _corrupt(wire: bytes, pos: int, xor: int) -> bytes:
    return wire[:pos] + bytes((wire[pos] ^ xor,)) + wire[pos + 1 :]


@SETTINGS
@given(msg=messages, seq=u32, data=st.data())
def test_single_byte_corruption_is_detected(msg: p.Message, seq: int, data: st.DataObject) -> None:
    wire = p.encode_frame(msg, seq)
    pos = data.draw(st.integers(0, len(wire) - 1))
    xor = data.draw(st.integers(1, 255))
    dec = p.FrameDecoder()
    assert dec.feed(_corrupt(wire, pos, xor) + b"\x00") == []
    assert dec.crc_errors + dec.framing_errors + dec.value_errors + dec.version_errors >= 1


@pytest.mark.parametrize(
    "msg", [p.Start(), p.Heartbeat(p.HeartbeatFlags.REQUEST_STATUS), p.Ack(1, 0x82)], ids=repr
)
def test_every_single_byte_corruption_is_detected_exhaustively(msg: p.Message) -> None:
    wire = p.encode_frame(msg, 0x01020304)
    raw = p.encode_raw_frame(msg, 0x01020304)
    for pos in range(len(raw)):  # CRC-32 catches every error burst <= 32 bits
        for xor in range(1, 256):
            with pytest.raises(p.ProtocolError):
                p.decode_raw_frame(_corrupt(raw, pos, xor))
    dec = p.FrameDecoder()
    for pos in range(len(wire)):
        for xor in range(1, 256):
            assert dec.feed(_corrupt(wire, pos, xor) + b"\x00") == []
    assert dec.frames_ok == 0
    assert dec.errors >= len(wire) * 255


# ---------------------------------------------------------------------------------------------
# Sequence numbers and chunking
# ---------------------------------------------------------------------------------------------


def test_sequence_gaps_per_direction_with_wrap_and_hello_reset() -> None:
    status = p.Status(p.State.IDLE)
    beat = p.Heartbeat()
    hello = p.Hello(1, "fw", p.Capability.NONE, 10_000)
    stream: list[tuple[p.Message, int]] = [
        (status, 0),
        (beat, 100),
        (status, 1),
        (beat, 101),
        (status, 2),
        (status, 5),  # gap 1 (dsp->host)
        (beat, 102),
        (status, 0xFFFF_FFFF),  # gap 2
        (status, 0),  # wrap: no gap
        (beat, 0),  # gap (host->dsp)
        (hello, 0),  # DSP rebooted: no gap, restarts the count
        (status, 1),
        (status, 1),  # repeated seq: gap 3
    ]
    dec = p.FrameDecoder()
    out = dec.feed(b"".join(p.encode_frame(m, s) for m, s in stream))
    assert [(s, m) for m, s in stream] == out
    assert dec.gaps_by_direction == {p.Direction.DSP_TO_HOST: 3, p.Direction.HOST_TO_DSP: 1}
    assert dec.sequence_gaps == 4
    assert p.next_seq(0xFFFF_FFFF) == 0


@SETTINGS
@given(st.lists(u32, min_size=1, max_size=30))
def test_sequence_gap_count_property(seqs: list[int]) -> None:
    dec = p.FrameDecoder()
    dec.feed(b"".join(p.encode_frame(p.Stop(), s) for s in seqs))
    expected = sum(1 for a, b in itertools.pairwise(seqs) if b != (a + 1) % 2**32)
    assert dec.gaps_by_direction[p.Direction.HOST_TO_DSP] == expected
    assert dec.gaps_by_direction[p.Direction.DSP_TO_HOST] == 0


stream_items = st.lists(
    st.one_of(
        st.builds(p.encode_frame, messages, u32),
        st.binary(max_size=200),
    ),
    max_size=8,
)


@SETTINGS
@given(items=stream_items, data=st.data())
def test_chunk_splits_give_the_same_frames(items: list[bytes], data: st.DataObject) -> None:
    stream = b"".join(items)
    whole = p.FrameDecoder()
    expected = whole.feed(stream)
    cuts = sorted(data.draw(st.lists(st.integers(0, len(stream)), max_size=20)))
    split = p.FrameDecoder()
    got: list[tuple[int, p.Message]] = []
    for a, b in zip([0, *cuts], [*cuts, len(stream)], strict=True):
        got += split.feed(stream[a:b])
    assert got == expected
    assert split.counters() == whole.counters()
    assert split.pending == whole.pending


@SETTINGS
@given(items=stream_items)
def test_byte_by_byte_feed_gives_the_same_frames(items: list[bytes]) -> None:
    stream = b"".join(items)
    assume(len(stream) < 3000)
    whole = p.FrameDecoder()
    expected = whole.feed(stream)
    single = p.FrameDecoder()
    got = [f for i in range(len(stream)) for f in single.feed(stream[i : i + 1])]
    assert got == expected
    assert single.counters() == whole.counters()


# ---------------------------------------------------------------------------------------------
# Bandwidth arithmetic and the document
# ---------------------------------------------------------------------------------------------


def test_bandwidth_arithmetic() -> None:
    assert p.samples_per_page(1) == 40
    assert p.samples_per_page(25) == 20  # 400 S/s: a page per 50 ms
    # 250 pages of 40 records (989 B on the wire), STATUS and SLOW at 10 Hz (34 B, 46 B)
    assert p.dsp_to_host_bytes_per_s(1) == pytest.approx(250 * 989 + 10 * 34 + 10 * 46)
    assert p.dsp_to_host_bytes_per_s(1) == pytest.approx(248_050)
    # the full 10 kHz fits 3 Mbaud (82.7 %), but above the 80 % margin: D = 2 recommended
    assert p.link_utilisation(3_000_000, 1) == pytest.approx(248_050 / 300_000)
    assert 0.8 < p.link_utilisation(3_000_000, 1) < 1.0
    assert p.link_utilisation(2_000_000, 1) > 1.0  # full rate does not fit 2 Mbaud
    bauds = (115_200, 460_800, 921_600, 2_000_000, 3_000_000, 4_000_000)
    assert {b: p.min_decimation(b) for b in bauds} == {
        115_200: 40,
        460_800: 8,
        921_600: 4,
        2_000_000: 2,
        3_000_000: 2,
        4_000_000: 1,
    }


def _normalised_doc() -> str:
    return re.sub(r"\s+", " ", DOC.read_text(encoding="utf-8").lower())


DOC_VECTORS: list[tuple[p.Message, int]] = [
    (p.Start(), 1),
    (p.Heartbeat(p.HeartbeatFlags.REQUEST_STATUS), 2),
    (p.Ack(1, p.MsgType.START), 1),
    (
        replace(
            DAC_CONFIGURE,
            flags=p.ConfigFlags.ANTIWINDUP | p.ConfigFlags.HEATER,
            heater_setpoint_c=60.0,
        ),
        0,
    ),
    (
        p.Samples.from_arrays(
            100,
            1,
            position_counts=[200, -3],
            voltage_v=[1.5, -2.0],
            friction_n=[0.25, -0.25],
            normal_force_n=[6.0, 6.0],
            amplitude_m=[1e-4, 1e-4],
            contact_potential_v=[0.015, 0.0],
        ),
        3,
    ),
    (p.StartMotion(), 4),
    (p.Slow(20_000, 59.5, 0.25, 22.0, 45.0, motion_start_index=15_000), 5),
    (p.Slow(1_000, 22.0, 1.0, 22.0, 45.0), 6),
    (p.Status(p.State.TRIPPED, p.StatusFlags.CONFIGURED, p.Trip.OVER_TEMPERATURE), 7),
]


@pytest.mark.parametrize(("msg", "seq"), DOC_VECTORS, ids=lambda v: type(v).__name__)
def test_document_test_vectors_match_the_encoder(msg: p.Message, seq: int) -> None:
    doc = _normalised_doc()
    for blob in (p.encode_raw_frame(msg, seq), p.encode_frame(msg, seq)):
        assert " ".join(f"{b:02x}" for b in blob) in doc


def test_document_states_the_constants() -> None:
    doc = _normalised_doc()
    for text in ("0x04c11db7", "0xffffffff", "0xcbf43926", "0x2144df1c", "protocol_version"):
        assert text in doc
    for t in p.MsgType:
        assert f"0x{t.value:02x}" in doc and t.name.lower() in doc
    for e in p.ErrorCode:
        assert e.name.lower() in doc


# ---------------------------------------------------------------------------------------------
# The layout table (the one source of offsets; a C header generator reads it)
# ---------------------------------------------------------------------------------------------

_DOC_TYPES = {
    "B": "u8",
    "H": "u16",
    "I": "u32",
    "Q": "u64",
    "i": "i32",
    "f": "f32",
    "32s": "char[32]",
}


@pytest.mark.parametrize("layout", list(p.LAYOUTS.values()), ids=lambda lay: lay.name)
def test_every_layout_field_is_a_row_of_the_document(layout: p.Layout) -> None:
    doc = DOC.read_text()
    for f in layout.fields:
        row = f"| {f.offset} | {_DOC_TYPES[f.code]} | `{f.name}` |"
        assert row in doc, row
    assert layout.struct.size == sum(f.size for f in layout.fields) == layout.size


@pytest.mark.parametrize(
    ("layout", "size"),
    [
        (p.HEADER_LAYOUT, p.HEADER_LEN),
        (p.Hello.LAYOUT, 41),
        (p.Configure.LAYOUT, 64),
        (p.Heartbeat.LAYOUT, 1),
        (p.SAMPLES_HEAD_LAYOUT, p.SAMPLES_HEAD_LEN),
        (p.SAMPLE_RECORD_LAYOUT, p.SAMPLE_RECORD_LEN),
        (p.Slow.LAYOUT, 32),
        (p.Centring.LAYOUT, 30),
        (p.Status.LAYOUT, 20),
        (p.Ack.LAYOUT, 5),
        (p.Nack.LAYOUT, 8),
    ],
    ids=lambda v: getattr(v, "name", str(v)),
)
def test_messages_are_sized_by_their_layout(layout: p.Layout, size: int) -> None:
    assert layout.size == size
    assert p.LAYOUTS[layout.name] is layout
    assert all(f.code in p.STRUCT_CODES and f.unit and f.description for f in layout.fields)


@pytest.mark.parametrize(
    "cls",
    [p.Hello, p.Configure, p.Heartbeat, p.Slow, p.Centring, p.Status, p.Ack, p.Nack],
    ids=lambda c: c.__name__,
)
def test_fixed_messages_take_the_layout_of_their_type(cls: type) -> None:
    assert cls.LAYOUT is p.LAYOUTS[cls.TYPE.name]
    assert cls.LAYOUT.size == cls.PAYLOAD_LEN


def test_field_at_names_every_byte_of_configure() -> None:
    lay = p.Configure.LAYOUT
    assert [lay.field_at(b) for b in (0, 1, 2, 3, 24, 27, 44, 47, 48, 52, 56, 63)] == [
        "controller",
        "flags",
        "decimation",
        "decimation",
        "frequency_hz",
        "frequency_hz",
        "voltage_limit_v",
        "voltage_limit_v",
        "heater_setpoint_c",
        "temperature_limit_c",
        "heater_kp_per_k",
        "heater_ti_s",
    ]
    assert lay.field_at(64) is None
    assert p.SAMPLE_RECORD_LAYOUT.dtype() == p.SAMPLE_DTYPE


def test_configure_nacks_name_the_offset_of_the_layout() -> None:
    for name in ("frequency_hz", "travel_limit_m", "voltage_limit_v", "temperature_limit_c"):
        with pytest.raises(p.ProtocolError) as err:
            p.Configure(**{"controller": p.ControllerCode.DAC, "frequency_hz": 50.0, name: -1.0})
        assert err.value.detail == p.Configure.LAYOUT.offset(name)


def test_controller_map_is_one_to_one_and_matches_the_capability_bits() -> None:
    assert set(p.CONTROLLER_CODES.values()) == set(p.ControllerCode)
    for kind, code in p.CONTROLLER_CODES.items():
        assert p.CONTROLLER_KINDS[code] is kind
        assert p.controller_capability(code).name == code.name
