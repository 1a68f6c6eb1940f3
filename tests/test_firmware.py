"""The C firmware core (firmware/) against the Python side of the link.

The firmware is compiled for this module (``make -C firmware BUILD=<tmp>``: the optimised
host binary and the ASan + UBSan one). Then: the generated protocol header is current; the
core's COBS and CRC reproduce the byte vectors of docs/dsp-protocol.md; every frame the DSP
sends equals what the Python codec encodes; CONFIGURE is refused at the same payload offset
as the Python codec and emulator; the C controllers give the Python controllers' voltages for
the same encoder sequence; random and corrupted frames never upset the sanitizer build and
are all counted; and ``hfrr serve --rig serial`` runs a DAC test on the host firmware over a
pty, stops, aborts, trips on travel and loses the host's heartbeat.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import struct
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from server.controllers.base import make_controller
from server.controllers.gains import ControllerKind
from server.devices.dsp import protocol as P
from server.devices.dsp.emulator_io import HostDecoder
from server.devices.dsp.serial_rig import SerialDspRig
from server.devices.sim.centring import (
    Centring,
    apply_reference,
    centring_controller,
    holding_voltage_v,
    run_centring,
)
from server.devices.sim.kernel import OUT_XM, quantise
from server.devices.sim.simulator import Simulation
from tests.conftest import UNSTABLE_PR_RUN, Emulator, Server, start_server, wait_for, ws_until
from tests.test_serial_dsp import (
    DAC_CONFIG,
    DAC_SPEC,
    DEAF_DSP_ARGS,
    centring_before_the_drive,
    check_stop_during_centring,
    cycles_until_end,
    heartbeat_lost_during_centring,
    is_end,
    ws_connect,
)

pytestmark = pytest.mark.timeout(180)

ROOT = Path(__file__).resolve().parents[1]
FIRMWARE = ROOT / "firmware"
DOC = ROOT / "docs" / "dsp-protocol.md"


@pytest.fixture(scope="module")
def build(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Both host binaries, compiled from the working tree into a fresh directory."""
    if not (shutil.which("make") and shutil.which("gcc")):
        pytest.skip("no C compiler (gcc, make): scripts/test installs them")
    out = tmp_path_factory.mktemp("firmware-build")
    r = subprocess.run(
        ["make", "-s", "-C", str(FIRMWARE), f"BUILD={out}"], capture_output=True, text=True
    )
    assert r.returncode == 0, r.stdout + r.stderr
    assert (out / "hfrr-dsp-host").exists() and (out / "asan" / "hfrr-dsp-host").exists()
    return out


def host_bin(build: Path) -> str:
    return str(build / "hfrr-dsp-host")


def asan_bin(build: Path) -> str:
    return str(build / "asan" / "hfrr-dsp-host")


SAN_ENV = {
    **os.environ,
    "ASAN_OPTIONS": "abort_on_error=0:halt_on_error=1:detect_leaks=1",
    "UBSAN_OPTIONS": "halt_on_error=1:print_stacktrace=1",
}


def assert_clean(stderr: str) -> None:
    """No sanitizer report of any kind."""
    assert "runtime error" not in stderr and "Sanitizer" not in stderr, stderr[-4000:]


# ---------------------------------------------------------------------------------------------
# Protocol: header, byte vectors, frames
# ---------------------------------------------------------------------------------------------


def test_protocol_header_is_generated_from_the_python_module() -> None:
    r = subprocess.run(
        [sys.executable, str(FIRMWARE / "tools" / "gen_protocol.py"), "--check"],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    header = (FIRMWARE / "include" / "hfrr_protocol.h").read_text()
    assert "#define HFRR_CONFIGURE_FREQUENCY_HZ 24u" in header
    assert f"#define HFRR_MSG_HEARTBEAT {int(P.MsgType.HEARTBEAT)}u" in header


def _hex(text: str) -> bytes:
    return bytes.fromhex(text.replace("\n", " "))


def doc_vectors() -> tuple[list[tuple[bytes, bytes]], list[tuple[bytes, bytes]]]:
    """(COBS examples of section 3, raw/wire frames of section 13) from the document."""
    text = DOC.read_text()
    sec3 = text[text.index("## 3 COBS") : text.index("## 4 CRC")]
    cobs = [
        (_hex(a), _hex(b))
        for a, b in re.findall(r"`([0-9a-f]{2}(?: [0-9a-f]{2})*)`\s*→\s*`([0-9a-f ]+)`", sec3)
    ]
    run = bytes(range(1, 255))
    cobs += [(run, b"\xff" + run), (run + b"\xff", b"\xff" + run + b"\x02\xff")]
    assert "01 02 … fe ff` (255 bytes) → `ff 01 02 … fe 02 ff`" in sec3
    sec13 = text[text.index("## 13 Test vectors") : text.index("## 14 Host API")]
    frames = []
    for block in re.findall(r"```\n(raw :.*?)```", sec13, re.S):
        raw_txt, wire_txt = block.split("wire:")
        frames.append((_hex(raw_txt.replace("raw :", "")), _hex(wire_txt)))
    return cobs, frames


def codec(build: Path, lines: list[str]) -> list[str]:
    r = subprocess.run(
        [asan_bin(build), "--codec"],
        input="\n".join(lines) + "\n",
        capture_output=True,
        text=True,
        env=SAN_ENV,
        timeout=30,
    )
    assert r.returncode == 0, r.stderr
    assert_clean(r.stderr)
    return r.stdout.split()


def test_cobs_and_crc_reproduce_the_document_vectors(build: Path) -> None:
    cobs, frames = doc_vectors()
    assert len(cobs) == 8 and len(frames) == 9
    lines = [f"enc {plain.hex()}" for plain, _ in cobs]
    lines += [f"dec {enc.hex()}" for _, enc in cobs]
    lines += [f"enc {raw.hex()}" for raw, _ in frames]
    lines += [f"dec {wire[:-1].hex()}" for _, wire in frames]
    lines += [f"crc {raw[:-4].hex()}" for raw, _ in frames]
    lines += [f"crc {raw.hex()}" for raw, _ in frames]  # residue over data + CRC
    lines += ["crc " + b"123456789".hex(), "dec 0311000233", "dec 05112233"]
    out = codec(build, lines)
    n, m = len(cobs), len(frames)
    assert out[:n] == [enc.hex() for _, enc in cobs]
    assert out[n : 2 * n] == [plain.hex() for plain, _ in cobs]
    k = 2 * n
    assert out[k : k + m] == [wire[:-1].hex() for _, wire in frames]
    assert out[k + m : k + 2 * m] == [raw.hex() for raw, _ in frames]
    k += 2 * m
    assert out[k : k + m] == [raw[-4:][::-1].hex() for raw, _ in frames]
    assert out[k + m : k + 2 * m] == ["2144df1c"] * m
    assert out[-3:] == ["cbf43926", "ERR", "ERR"]  # check value; zero inside; overrun


def feed(build: Path, data: bytes, *, timeout: float = 60.0) -> tuple[bytes, dict[str, int]]:
    """The sanitizer build's receiver fed ``data``: (its wire output, its counters)."""
    r = subprocess.run(
        [asan_bin(build), "--feed"], input=data, capture_output=True, env=SAN_ENV, timeout=timeout
    )
    err = r.stderr.decode(errors="replace")
    assert r.returncode == 0, err[-4000:]
    assert_clean(err)
    counters: dict[str, int] = json.loads(err.strip().splitlines()[-1])
    return r.stdout, counters


def dsp_frames(wire: bytes) -> list[tuple[int, P.Message, bytes]]:
    """Every frame the DSP sent, decoded by the Python codec: (seq, message, its bytes)."""
    out = []
    for chunk in wire.split(b"\x00"):
        if chunk:
            seq, msg = P.decode_frame(chunk)
            out.append((seq, msg, chunk + b"\x00"))
    return out


def test_document_commands_are_accepted_and_replies_equal_the_python_encoding(
    build: Path,
) -> None:
    _, frames = doc_vectors()
    configure, start, heartbeat = frames[3][1], frames[0][1], frames[1][1]
    start_motion = frames[5][1]
    wire, c = feed(build, configure + start + heartbeat + start_motion)
    assert c["frames_ok"] == 4 and c["rx_errors"] == 0 and c["state"] == int(P.State.RUNNING)
    sent = dsp_frames(wire)
    assert wire.startswith(b"\x00")  # a delimiter after reset
    assert [seq for seq, _, _ in sent] == list(range(len(sent)))
    for seq, msg, raw in sent:
        assert raw == P.encode_frame(msg, seq)  # byte for byte what the Python codec makes
    msgs = [m for _, m, _ in sent]
    assert isinstance(msgs[0], P.Hello) and msgs[0].sample_rate_hz == 10_000
    P.check_hello(msgs[0], require=P.Capability.DAC)
    assert P.Ack(0, 0x81) in msgs and P.Ack(1, 0x82) in msgs and P.Ack(4, 0x85) in msgs
    pages = [m for m in msgs if isinstance(m, P.Samples)]
    assert pages and pages[0].first_sample_index == 0 and pages[0].count == 40
    running = [m for m in msgs if isinstance(m, P.Status) and m.state == P.State.RUNNING]
    assert running and all(m.flags & P.StatusFlags.HEATER_ACTIVE for m in running)
    assert any(m.flags & P.StatusFlags.OUTPUT_ACTIVE for m in running)
    slows = [m for m in msgs if isinstance(m, P.Slow)]
    assert slows and all(m.motion_started for m in slows)  # START_MOTION's, then 10 Hz
    motion = slows[0].motion_start_index
    assert motion == slows[0].sample_index and all(m.motion_start_index == motion for m in slows)
    # the records before START_MOTION have the coil off; the host port has no contact channel
    rec = np.concatenate([p.records for p in pages])
    index = np.concatenate([p.sample_indices for p in pages])
    assert np.all(rec["voltage_v"][index < motion] == 0.0)
    assert np.any(rec["voltage_v"][index >= motion] != 0.0)
    assert np.all(np.isnan(rec["contact_potential_v"]))


def _configure_payload(**over: Any) -> bytes:
    base = P.Configure(
        controller=P.ControllerCode.DAC, frequency_hz=50.0, amplitude_m=100e-6, kp=5e3, ki=7e5
    )
    fields = dict(
        c=int(base.controller), fl=int(base.flags), dec=base.decimation,
        hb=base.heartbeat_timeout_ms, kp=base.kp, ki=base.ki, kpb=base.kpb, kib=base.kib,
        f=base.frequency_hz, a=base.amplitude_m, va=base.voltage_amplitude_v, ramp=base.ramp_s,
        travel=base.travel_limit_m, vlim=base.voltage_limit_v, hsp=base.heater_setpoint_c,
        lim=base.temperature_limit_c, hkp=base.heater_kp_per_k, hti=base.heater_ti_s,
    )  # fmt: skip
    fields.update(over)
    return struct.pack("<BBHI14f", *fields.values())


def test_bad_configure_is_nacked_at_the_offset_the_python_side_names(build: Path) -> None:
    nan = float("nan")
    codec_cases = [
        dict(c=7), dict(fl=16), dict(dec=0), dict(hb=0), dict(kp=-1.0), dict(ki=nan),
        dict(kpb=float("inf")), dict(kib=-2.0), dict(f=0.0), dict(travel=0.0), dict(vlim=-1.0),
        dict(a=-1e-6), dict(va=-1.0), dict(a=2e-3), dict(va=50.0), dict(ramp=-0.1),
        dict(hsp=-1.0), dict(hsp=nan), dict(lim=0.0), dict(hkp=-0.1), dict(hti=0.0),
        dict(fl=5, hsp=80.0), dict(fl=5, hsp=60.0, hkp=0.0),
    ]  # fmt: skip
    emulator_cases = [
        (dict(f=3000.0), 24), (dict(travel=6e-3), 40), (dict(hb=70_000), 4),
        (dict(ramp=700.0), 36), (dict(kp=2e9), 8), (dict(kib=2e12), 20),
        (dict(c=0, va=1001.0, vlim=2000.0), 32), (dict(f=0.5), 24),
    ]  # fmt: skip
    expected = []
    for case in codec_cases:
        with pytest.raises(P.ProtocolError) as err:
            P.Configure.from_payload(memoryview(_configure_payload(**case)))
        assert err.value.code == P.ErrorCode.BAD_VALUE
        expected.append(err.value.detail)
    expected += [off for _, off in emulator_cases]
    payloads = [_configure_payload(**c) for c in codec_cases] + [
        _configure_payload(**c) for c, _ in emulator_cases
    ]
    stream = (
        b"".join(P.cobs_encode(_raw(0x81, i, p)) + b"\x00" for i, p in enumerate(payloads))
        + P.cobs_encode(_raw(0x82, 99, b""))
        + b"\x00"
    )
    wire, c = feed(build, stream)
    nacks = [m for _, m, _ in dsp_frames(wire) if isinstance(m, P.Nack)]
    got = [(n.acked_seq, n.error, n.detail) for n in nacks]
    want = [(i, P.ErrorCode.BAD_VALUE, off) for i, off in enumerate(expected)]
    assert got == [*want, (99, P.ErrorCode.NOT_CONFIGURED, 0)]
    assert c["rx_errors"] == len(payloads) + 1 and c["frames_ok"] == len(payloads) + 1


def _raw(msg_type: int, seq: int, payload: bytes, version: int = P.PROTOCOL_VERSION) -> bytes:
    body = P.HEADER.pack(version, msg_type, len(payload), seq) + payload
    return body + P.crc32(body).to_bytes(4, "little")


# ---------------------------------------------------------------------------------------------
# Controllers: C against Python, same encoder sequence, same voltages
# ---------------------------------------------------------------------------------------------

KIND_OF = {
    P.ControllerCode.OPEN_LOOP: ControllerKind.OPEN_LOOP,
    P.ControllerCode.PI: ControllerKind.PI,
    P.ControllerCode.PR: ControllerKind.PR,
    P.ControllerCode.DAC: ControllerKind.DAC,
}

CASES: dict[str, P.Configure] = {
    "dac": P.Configure(
        controller=P.ControllerCode.DAC, frequency_hz=50.0, amplitude_m=200e-6, kp=5e3, ki=7e5,
        kpb=3e3, kib=3e4, ramp_s=0.3,
    ),
    "dac-hamming-30hz": P.Configure(
        controller=P.ControllerCode.DAC, frequency_hz=30.0, amplitude_m=100e-6, kp=5e3, ki=7e5,
        kpb=3e3, kib=3e4, ramp_s=0.5, flags=P.ConfigFlags.ANTIWINDUP | P.ConfigFlags.HAMMING_WINDOW,
    ),
    "pi": P.Configure(
        controller=P.ControllerCode.PI, frequency_hz=50.0, amplitude_m=200e-6, kp=2e4, ki=3e6,
        ramp_s=0.3,
    ),
    "pr": P.Configure(
        controller=P.ControllerCode.PR, frequency_hz=50.0, amplitude_m=200e-6, kp=10.0, ki=5e4,
        ramp_s=0.3,
    ),
    "open-loop": P.Configure(
        controller=P.ControllerCode.OPEN_LOOP, frequency_hz=50.0, voltage_amplitude_v=10.0,
        ramp_s=0.3,
    ),
    "pi-windup-stuck": P.Configure(
        controller=P.ControllerCode.PI, frequency_hz=40.0, amplitude_m=300e-6, kp=2e4, ki=3e6,
        flags=P.ConfigFlags.NONE,
    ),
}  # fmt: skip


def python_controller(c: P.Configure) -> Any:
    """The server's controller for a CONFIGURE, built as the DSP emulator builds it."""
    kind = KIND_OF[c.controller]
    gains: dict[str, float]
    if kind is ControllerKind.OPEN_LOOP:
        gains = {"voltage_amplitude_v": c.voltage_amplitude_v}
    elif kind is ControllerKind.DAC:
        gains = {"kp": c.kp, "ki": c.ki, "kpb": c.kpb, "kib": c.kib}
    else:
        gains = {"kp": c.kp, "ki": c.ki}
    return make_controller(
        kind,
        gains,
        frequency_hz=c.frequency_hz,
        amplitude_m=c.amplitude_m,
        ramp_s=c.ramp_s,
        bus_voltage_v=min(c.voltage_limit_v, 42.0),
        window="hamming" if c.flags & P.ConfigFlags.HAMMING_WINDOW else "rect",
        antiwindup=bool(c.flags & P.ConfigFlags.ANTIWINDUP),
        t0_s=0.0,
    )


def encoder_sequence(name: str, c: P.Configure, n: int) -> np.ndarray:
    """Encoder counts: the closed loop of the simulated rig, or (stuck) a jammed shaft with
    encoder noise that winds a plain integrator up far past the bus."""
    if name.endswith("stuck"):
        rng = np.random.default_rng(5)
        return rng.integers(-2, 3, n).astype(np.int32)
    sim = Simulation(python_controller(c))
    xm = sim.run_for(n * 1e-4).data[OUT_XM]
    assert xm.size == n
    return np.rint(xm / P.POSITION_COUNT_M).astype(np.int32)


def c_trace(binary: str, c: P.Configure, counts: np.ndarray) -> np.ndarray:
    stdin = c.payload() + struct.pack("<I", counts.size) + counts.astype("<i4").tobytes()
    r = subprocess.run(
        [binary, "--trace"], input=stdin, capture_output=True, timeout=60, env=SAN_ENV
    )
    assert r.returncode == 0, r.stderr.decode()
    assert_clean(r.stderr.decode(errors="replace"))
    return np.frombuffer(r.stdout, dtype="<f8").reshape(-1, 2)


@pytest.mark.parametrize("name", list(CASES))
def test_c_controller_gives_the_python_voltages(build: Path, name: str) -> None:
    c = CASES[name]
    n = 100_000  # 10 s at 10 kHz
    counts = encoder_sequence(name, c, n)
    ctrl = python_controller(c)
    x = counts.astype(np.float64) * P.POSITION_COUNT_M
    u_py = np.empty(n)
    amp_py = np.empty(n)
    for k in range(n):
        u_py[k] = ctrl.step(k, float(x[k]))
        amp_py[k] = ctrl.es[5]
    out = c_trace(host_bin(build), c, counts)
    if name in ("dac", "pi-windup-stuck"):  # the sanitizer build computes the same, cleanly
        np.testing.assert_array_equal(c_trace(asan_bin(build), c, counts), out)
    assert out.shape == (n, 2) and np.all(np.isfinite(out))
    du = np.abs(out[:, 0] - u_py)
    da = np.abs(out[:, 1] - amp_py)
    print(
        f"{name}: max |u_C - u_Py| = {du.max():.3e} V over {n / 1e4:g} s "
        f"(|u| up to {np.abs(u_py).max():.1f} V), max |amp_C - amp_Py| = {da.max():.3e} m"
    )
    assert np.abs(u_py).max() > 1.0  # the sequence really drives the coil
    assert du.max() < 1e-9
    assert da.max() < 1e-12


# ---------------------------------------------------------------------------------------------
# Fuzz: random and corrupted frames through the sanitizer build
# ---------------------------------------------------------------------------------------------


def fuzz_stream(seed: int, n: int) -> tuple[bytes, int]:
    """Random frames of every kind; returns (stream, number of good DSP->host frames in it).

    Good host frames are limited to those that do not start a run (HEARTBEAT, CONFIGURE,
    STOP), so the DSP stays idle and every rejection is a codec rejection."""
    rng = np.random.default_rng(seed)
    good_host = [P.encode_frame(P.Heartbeat(P.HeartbeatFlags(int(f))), 0) for f in range(4)] + [
        P.encode_frame(P.Stop(), 0),
        P.encode_frame(CASES["dac"], 0),
    ]
    good_dsp = [
        P.encode_frame(P.Status(P.State.IDLE), 0),
        P.encode_frame(P.Ack(3, 0x82), 0),
        P.encode_frame(P.Hello(1, "x", P.Capability.DAC, 10_000), 0),
    ]
    parts: list[bytes] = []
    dsp_good = 0
    for i in range(n):
        kind = rng.integers(0, 8)
        if kind == 0:  # random octets, maybe containing delimiters
            parts.append(rng.bytes(int(rng.integers(1, 80))))
        elif kind == 1:  # a random raw frame with a valid CRC (garbage header/payload)
            body = rng.bytes(int(rng.integers(0, 120)))
            raw = body + P.crc32(body).to_bytes(4, "little")
            parts.append(P.cobs_encode(raw) + b"\x00")
        elif kind == 2:  # a random header + payload made consistent, random type/version
            payload = rng.bytes(int(rng.integers(0, 60)))
            raw = _raw(int(rng.integers(0, 256)), i, payload, int(rng.integers(0, 3)))
            parts.append(P.cobs_encode(raw) + b"\x00")
        elif kind == 3:  # over-long frame
            parts.append(bytes(rng.integers(1, 256, int(rng.integers(1030, 3000)), np.uint8)))
            parts.append(b"\x00")
        elif kind == 4:  # valid DSP -> host frame: unknown_type at the DSP
            parts.append(good_dsp[int(rng.integers(len(good_dsp)))])
            dsp_good += 1
        else:  # a good host frame, perhaps corrupted in a few octets
            frame = bytearray(good_host[int(rng.integers(len(good_host)))])
            if kind >= 6:
                for _ in range(int(rng.integers(1, 4))):
                    frame[int(rng.integers(0, len(frame)))] ^= int(rng.integers(1, 256))
            parts.append(bytes(frame))
    return b"".join(parts) + b"\x00", dsp_good


@pytest.mark.parametrize("seed", [1, 2])
def test_fuzzed_frames_never_crash_and_every_bad_frame_is_counted(build: Path, seed: int) -> None:
    n = 20_000
    stream, dsp_good = fuzz_stream(seed, n)
    ref = HostDecoder()
    good = ref.feed(stream)
    good_host = [m for _, m in good if P.direction_of(m.TYPE) is P.Direction.HOST_TO_DSP]
    assert 0 < len(good) - len(good_host) <= dsp_good  # random octets may run into a frame
    dsp_side_rejects = len(good) - len(good_host)  # DSP -> host types: unknown_type
    t0 = time.monotonic()
    wire, c = feed(build, stream)
    took = time.monotonic() - t0
    print(
        f"fuzz seed {seed}: {n} frames ({len(stream)} octets), {ref.errors} bad by the Python "
        f"codec + {dsp_side_rejects} of the wrong direction; C rx_errors {c['rx_errors']}, "
        f"frames_ok {c['frames_ok']}, NACKs {c['nacks_sent']}; 0 sanitizer reports; {took:.1f} s"
    )
    assert c["frames_ok"] == len(good_host)
    assert c["rx_errors"] == ref.errors + dsp_side_rejects
    assert c["bad_crc"] == ref.crc_errors
    assert c["nacks_sent"] == len(ref.rejected) + dsp_side_rejects
    assert c["state"] == int(P.State.IDLE)
    nacks = [m for _, m, _ in dsp_frames(wire) if isinstance(m, P.Nack)]
    assert 0 < len(nacks) <= c["nacks_sent"]  # the reply queue may shed under a flood


# ---------------------------------------------------------------------------------------------
# Centring before drive: the C move against the Python one, same encoder sequence
# ---------------------------------------------------------------------------------------------

CENTRED_DAC = P.Configure(
    controller=P.ControllerCode.DAC, frequency_hz=50.0, amplitude_m=200e-6, kp=5e3, ki=7e5,
    kpb=3e3, kib=3e4, ramp_s=0.3,
    flags=P.ConfigFlags.ANTIWINDUP | P.ConfigFlags.HAMMING_WINDOW | P.ConfigFlags.CENTRE,
)  # fmt: skip


def centring_sequence(c: P.Configure, x0_m: float, drive_s: float) -> np.ndarray:
    """Encoder counts of the Python closed loop: the move from rest at ``x0_m`` (starting at
    tick 0), then ``drive_s`` of ``c``'s drive."""
    sim = Simulation(centring_controller(1e-4, min(c.voltage_limit_v, 42.0)))
    sim.xs[0] = x0_m
    move = Centring(1e-4, float(quantise(x0_m, P.POSITION_COUNT_M)), k0=0)
    parts = [run_centring(sim, move, 30_000).data[OUT_XM]]
    drive = python_controller(c)
    drive.set_start_time(drive.cp, sim.k * 1e-4)
    sim.controller = drive
    parts.append(sim.run_for(drive_s).data[OUT_XM])
    return np.rint(np.concatenate(parts) / P.POSITION_COUNT_M).astype(np.int32)


def python_centring_then_drive(c: P.Configure, x: np.ndarray) -> tuple[np.ndarray, Centring]:
    """The Python move (``server.devices.sim.centring``) sample by sample on the positions
    ``x`` (m), then the drive with its clock from the drive's first tick: the voltages."""
    ctrl = centring_controller(1e-4, min(c.voltage_limit_v, 42.0))
    move = Centring(1e-4, float(x[0]), k0=0)
    u: list[float] = []
    k = 0
    if abs(x[0]) > 5e-6:
        while not move.done:
            apply_reference(ctrl, move)
            step = x[k : k + move.step_left]
            u.extend(ctrl.step(k + j, float(v)) for j, v in enumerate(step))
            k += step.size
            move.feed(step, holding_voltage_v(ctrl))
    drive = python_controller(c)
    u.extend(drive.step(j, float(v)) for j, v in enumerate(x[k:]))
    return np.array(u), move


@pytest.mark.parametrize("x0_um", [-690.0, 482.0])
def test_c_centring_move_gives_the_python_voltages(build: Path, x0_um: float) -> None:
    counts = centring_sequence(CENTRED_DAC, x0_um * 1e-6, 1.0)
    x = counts.astype(np.float64) * P.POSITION_COUNT_M
    u_py, move = python_centring_then_drive(CENTRED_DAC, x)
    out = c_trace(host_bin(build), CENTRED_DAC, counts)
    assert out.shape == (counts.size, 2) and np.all(np.isfinite(out))
    assert move.centred and move.bursts >= 1  # the sequence really runs a relaxation burst
    n = move.n
    du_move = np.abs(out[:n, 0] - u_py[:n])
    du_drive = np.abs(out[n:, 0] - u_py[n:])
    print(
        f"centring from {x0_um} um: {n} ticks, {move.bursts} burst(s), max |u_C - u_Py| = "
        f"{du_move.max():.3e} V over the move (|u| up to {np.abs(u_py[:n]).max():.1f} V), "
        f"{du_drive.max():.3e} V over the drive after it"
    )
    assert np.abs(u_py[:n]).max() > 1.0
    assert du_move.max() < 1e-9 and du_drive.max() < 1e-9


# ---------------------------------------------------------------------------------------------
# End to end: hfrr serve --rig serial --port-url <pty of the host firmware>
# ---------------------------------------------------------------------------------------------


class Firmware(Emulator):
    """``hfrr-dsp-host --pty`` with its stdout lines collected, as the emulator's are."""

    def __init__(self, binary: str, *args: str) -> None:
        super().__init__(*args, command=[binary])


@pytest.fixture
def firmware(build: Path) -> Iterator[Firmware]:
    fw = Firmware(host_bin(build))
    yield fw
    fw.stop()


def post(s: Server, path: str, body: dict[str, Any] | None = None) -> dict[str, Any]:
    with s.op() as c:
        r = c.post(path, json=body) if body is not None else c.post(path)
    assert r.status_code == 200, r.text
    out: dict[str, Any] = r.json()
    return out


def wait_idle_dsp(fw: Firmware, n_off: int) -> None:
    """The DSP's ramp-down after a STOP has ended (a CONFIGURE before that is 'busy')."""
    fw.wait_line(lambda s: s.startswith("OUTPUT_OFF"), timeout=5.0, nth=n_off)


def test_server_runs_dac_on_the_firmware_and_stops_aborts_and_trips(
    firmware: Firmware, tmp_path: Path
) -> None:
    srv = start_server(tmp_path / "srv", "--rig", "serial", "--port-url", firmware.path)
    try:
        with srv.op() as c:
            rig = c.get("/api/rig").json()
        assert rig["rig"]["firmware"].startswith("hfrr-dsp-host")
        # a whole DAC run at 50 Hz / 200 um
        with ws_connect(srv) as ws:
            post(srv, "/api/rig/start", {**DAC_SPEC, "duration_s": 3.0})
            cycles, m = cycles_until_end(ws)
        assert m["state"]["state"] == "completed", m
        late = np.array([c["amplitude_um"] for c in cycles if c["t_s"] >= 1.5])
        err = late / 200.0 - 1.0
        print(
            f"server over the firmware pty: {late.size} cycles after 1.5 s, amplitude error "
            f"mean {err.mean() * 100:+.3f} %, max |err| {np.abs(err).max() * 100:.3f} %"
        )
        assert late.size > 60 and np.all(np.abs(err) < 0.01)
        with srv.op() as c:
            counters = c.get("/api/rig").json()["health"]["counters"]
        print(f"link counters after the DAC run: {counters}")
        assert counters["crc_errors"] == 0
        # a pty has no flow control: a loaded test machine that stalls the server's reader
        # makes the DSP drop pages at its transmit queue, as a real UART's would; they are
        # counted (tests/test_serial_dsp.py checks the count), and the drive on the DSP goes on
        # (the amplitude above). At most 5 % of the run's 3 s x 10 kHz samples.
        assert counters["samples_lost"] <= 0.05 * 3.0 * 10_000
        assert counters["frames_ok"] > 500
        wait_idle_dsp(firmware, 1)  # the end of a run ramps the coil down on the DSP

        # stop, then abort: both end the run and the DSP ramps the coil down to 0
        for i, (action, outcome) in enumerate((("stop", "stopped"), ("abort", "aborted"))):
            with ws_connect(srv) as ws:
                post(srv, "/api/rig/start", {**DAC_SPEC, "duration_s": 30.0})
                ws_until(ws, lambda m: m["type"] == "cycles" and m["metrics"][-1]["t_s"] >= 0.5)
                post(srv, f"/api/rig/{action}")
                end = ws_until(ws, is_end, timeout=10.0)
            assert end["state"]["state"] == outcome, end
            _, line = firmware.wait_line(lambda s: s.startswith("OUTPUT_OFF"), 5.0, nth=i + 2)
            assert line.endswith("driving=False")

        # an unstable PR loop: the DSP's travel interlock switches the coil off
        with ws_connect(srv) as ws:
            post(srv, "/api/rig/start", {**UNSTABLE_PR_RUN, "duration_s": 10.0})
            trip = ws_until(ws, lambda m: m["type"] == "trip", timeout=10.0)
            end = ws_until(ws, is_end, timeout=10.0)
        assert trip["reason"] == "travel" and end["state"]["state"] == "tripped"
        _, line = firmware.wait_line(lambda s: s.startswith("TRIP travel"))
        assert "driving=False heater=off" in line
        assert post(srv, "/api/rig/acknowledge")["state"]["state"] == "idle"
    finally:
        srv.stop()


def test_host_killed_mid_run_the_firmware_watchdog_switches_the_coil_off(
    firmware: Firmware, tmp_path: Path
) -> None:
    srv = start_server(tmp_path / "srv", "--rig", "serial", "--port-url", firmware.path)
    try:
        with ws_connect(srv) as ws:
            post(srv, "/api/rig/start", {**DAC_SPEC, "duration_s": 30.0})
            ws_until(ws, lambda m: m["type"] == "cycles" and m["metrics"][-1]["t_s"] >= 0.5)
        t_kill = time.monotonic()
        os.kill(srv.proc.pid, signal.SIGKILL)
        srv.proc.wait(10)
        at_lost, lost = firmware.wait_line(lambda s: s.startswith("HEARTBEAT_LOST"), 5.0)
        at_off, off = firmware.wait_line(lambda s: s.startswith("OUTPUT_OFF"), 5.0)
    finally:
        srv.stop()
    silent_ms = float(re.search(r"silent_ms=([\d.]+)", lost).group(1))  # type: ignore[union-attr]
    print(
        f"host killed: HEARTBEAT_LOST {(at_lost - t_kill) * 1000:.0f} ms later ({lost}); "
        f"coil off {(at_off - at_lost) * 1000:.0f} ms after that (ramp_s 0.3)"
    )
    assert 500 < silent_ms < 520  # the 500 ms watchdog, checked every 0.1 ms tick
    assert off.endswith("driving=False")
    assert firmware.proc.poll() is None
    wait_for(lambda: "TRIP heartbeat_lost" in firmware.text(), timeout=2.0)
    # the compiled code was loaded before the run, not while the DSP streamed (runs/warmup.py)
    text = srv.log()
    assert text.index("compiled code loaded") < text.index("state idle -> starting")


def test_bus_overvoltage_trips_the_run_at_once(build: Path) -> None:
    """The bus ADC reads 60 V (rating 50 V): the first tick of the run trips ``overvoltage``."""
    fw = Firmware(host_bin(build), "--bus-voltage-v", "60")
    rig = SerialDspRig(fw.path)
    try:
        rig.connect()
        rig.configure(DAC_CONFIG)  # any drive: the first tick trips
        rig.start()
        trip = None
        deadline = time.monotonic() + 5.0
        while trip is None and time.monotonic() < deadline:
            b = rig.poll(0.05)
            trip = b if b is not None and b.trip is not None else None
        rig.stop()
    finally:
        rig.close()
        fw.stop()
    assert trip is not None and trip.trip == "overvoltage"
    assert trip.trip_values["dsp_trip_mask"] == float(P.Trip.OVERVOLTAGE)
    assert re.search(r"^TRIP overvoltage .*driving=False heater=off", fw.text(), re.M)


def test_c_heater_loop_gives_the_python_heater_loop_duties(build: Path) -> None:
    """The firmware's heater PI (heater.c) against thermal.HeaterLoop for the same readings:
    a heat-up from 22 °C through an overshoot, pinned phases (anti-windup) and a NaN."""
    from server.devices.sim.thermal import HeaterLoop

    rng = np.random.default_rng(12)
    t = np.arange(6000) * 0.1
    readings = 22.0 + 40.0 * (1.0 - np.exp(-t / 90.0)) + 3.0 * np.exp(-(((t - 300) / 40) ** 2))
    readings = readings + 0.05 * rng.standard_normal(t.size)
    readings[4000] = np.nan
    for setpoint, kp, ti, antiwindup in ((60.0, 0.10, 120.0, True), (45.0, 0.5, 30.0, False)):
        loop = HeaterLoop(setpoint, kp_per_k=kp, ti_s=ti, antiwindup=antiwindup)
        want = np.array([loop.update(0.1, float(r)) for r in readings])
        head = struct.pack("<dddII", setpoint, kp, ti, int(antiwindup), readings.size)
        for exe in (build / "hfrr-dsp-host", asan_bin(build)):
            r = subprocess.run(
                [exe, "--heater-trace"],
                input=head + readings.astype("<f8").tobytes(),
                capture_output=True,
                env=SAN_ENV,
                timeout=60,
            )
            assert r.returncode == 0, r.stderr.decode()[-2000:]
            got = np.frombuffer(r.stdout, dtype="<f8")
            assert got.size == want.size
            diff = float(np.max(np.abs(got - want)))
            print(f"heater loop sp={setpoint} aw={antiwindup}: max |duty_C - duty_Py| = {diff:.3g}")
            assert diff == 0.0  # the same double arithmetic, statement by statement
            assert want.min() == 0.0 and want.max() == 1.0  # both clamps were exercised


def test_firmware_centres_a_plate_left_off_centre_before_the_drive(firmware: Firmware) -> None:
    r = centring_before_the_drive(firmware.path, firmware.text)
    print(f"firmware centring: {r}")


def test_stop_during_the_firmware_centring_switches_the_coil_off(firmware: Firmware) -> None:
    check_stop_during_centring(firmware.path, firmware.text)


def test_heartbeat_loss_during_the_firmware_centring_trips_with_the_coil_off(
    build: Path,
) -> None:
    fw = Firmware(host_bin(build), *DEAF_DSP_ARGS)
    try:
        heartbeat_lost_during_centring(fw.path, fw.text)
    finally:
        fw.stop()
