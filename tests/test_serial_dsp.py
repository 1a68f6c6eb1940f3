"""The serial DSP link against the DSP emulator, over real pseudo-terminals (and TCP).

Every test starts ``hfrr dsp-emulator`` as a subprocess and talks to it through the
production driver (``SerialDspRig``), either directly or through a real ``hfrr serve``.
Decoder property tests live in tests/test_dsp_protocol.py.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import re
import signal
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from websockets.sync.client import ClientConnection, connect

from server.devices.dsp.emulator import CAPABILITIES
from server.devices.dsp.emulator_io import check_configure
from server.devices.dsp.protocol import Capability, ConfigFlags
from server.devices.dsp.serial_rig import SerialDspRig, build_configure
from server.devices.rig import SAMPLE_COLUMNS, DriveConfig, RigError, RigHealth, SampleBlock
from server.devices.sim.centring import RELAXED_V
from server.devices.sim.options import SimulationOptions
from server.devices.sim.simulated_rig import SimulatedRig
from server.devices.sim.thermal import StabilityDetector
from server.spec import TestSpec
from tests.conftest import Emulator, Server, start_server, wait_for, ws_recv, ws_until

pytestmark = pytest.mark.timeout(120)

DAC_SPEC = {"controller": "dac", "frequency_hz": 50, "amplitude_um": 200, "ramp_s": 0.3}
DAC_CONFIG = TestSpec.model_validate(DAC_SPEC).drive_config()  # as the server builds it
TERMINAL = {"completed", "stopped", "aborted", "tripped", "failed"}


def collect(rig: SerialDspRig | SimulatedRig, duration_s: float) -> list[SampleBlock]:
    """Blocks until ``duration_s`` of sample time has arrived (or a trip ends the run)."""
    blocks: list[SampleBlock] = []
    n = 0
    deadline = time.monotonic() + duration_s + 10.0
    while time.monotonic() < deadline:
        b = rig.poll(0.05)
        if b is None:
            continue
        blocks.append(b)
        n += b.n
        if b.trip is not None or n * 1e-4 >= duration_s:
            break
    return blocks


@contextlib.contextmanager
def connected(url: str, **rig_options: Any) -> Iterator[SerialDspRig]:
    """A driver connected to the DSP at ``url``, closed at the end."""
    rig = SerialDspRig(url, **rig_options)
    rig.connect()
    try:
        yield rig
    finally:
        rig.close()


def drive(rig: SerialDspRig | SimulatedRig, config: DriveConfig) -> None:
    """CONFIGURE, START and START_MOTION: the samples stream and the coil drives."""
    rig.configure(config)
    rig.start()
    rig.start_motion()


def run_dac(url: str, duration_s: float, **rig_options: Any) -> tuple[list[SampleBlock], RigHealth]:
    """Connect a driver to ``url``, run DAC_CONFIG for ``duration_s`` of samples (or until a
    trip), stop; the blocks and the health after the stop."""
    with connected(url, **rig_options) as rig:
        drive(rig, DAC_CONFIG)
        blocks = collect(rig, duration_s)
        rig.stop()
        return blocks, rig.health()


def assert_no_trip(blocks: list[SampleBlock]) -> None:
    assert all(b.trip is None for b in blocks), [(b.trip, b.trip_values) for b in blocks if b.trip]


def column(blocks: list[SampleBlock], name: str) -> np.ndarray:
    return np.concatenate([b.columns[name] for b in blocks])


# ---------------------------------------------------------------------------------------------
# (a) driver level
# ---------------------------------------------------------------------------------------------


def test_driver_dac_reaches_target_and_equals_the_simulated_rig(shared_emu: Emulator) -> None:
    rig = SerialDspRig(shared_emu.path, rig_id="dsp-test")
    info = rig.connect()
    try:
        assert info.kind == "serial-dsp" and info.sample_rate_hz == 10_000
        assert info.firmware.startswith("hfrr-dsp-emulator")
        assert "dac" in info.controllers
        assert rig.connect() == info  # idempotent
        rig.configure(DAC_CONFIG)
        assert not rig.health().driving
        rig.start()
        rig.start_motion()
        blocks = collect(rig, 2.6)
        t_motion = rig.motion_t_s
        rig.stop()
        health = rig.health()
    finally:
        rig.close()
    assert_no_trip(blocks)
    t = column(blocks, "t_s")
    assert t.size >= 24_000
    np.testing.assert_allclose(np.diff(t), 1e-4, rtol=0, atol=1e-9)  # no gap, SI seconds
    assert all(set(b.columns) >= {"position_m", "offset_m", "target_m"} for b in blocks)
    # START streams with the coil off; START_MOTION drives it from the tick the DSP reports
    assert t_motion is not None and t[0] <= t_motion < t[0] + 1.0
    before = t < t_motion - 1e-9
    assert np.all(column(blocks, "voltage_v")[before] == 0.0)
    assert np.all(column(blocks, "target_m")[before] == 0.0)
    assert np.all(np.isnan(column(blocks, "contact_potential_v")))  # no fluid: no channel
    slow = {k: np.concatenate([b.slow[k] for b in blocks]) for k in blocks[0].slow}
    assert slow["t_s"].size >= 25 and np.all(np.diff(slow["t_s"]) >= 0)
    assert np.all(np.abs(slow["fluid_temperature_c"] - 22.0) < 2.0)  # heater off: lab air
    assert np.all(slow["heater_duty"] == 0.0)
    amp = column(blocks, "amplitude_m")[~before]
    late = amp[-5000:]  # the last 0.5 s
    assert abs(late.mean() / 200e-6 - 1.0) < 0.01
    assert np.all(np.abs(late / 200e-6 - 1.0) < 0.01)
    assert column(blocks, "target_m")[-1] == pytest.approx(200e-6, rel=1e-6)
    assert np.max(np.abs(column(blocks, "position_m"))) == pytest.approx(200e-6, rel=0.05)
    assert abs(np.mean(column(blocks, "offset_m")[-5000:])) < 5e-6
    assert not health.driving
    c = health.counters
    assert c["crc_errors"] == c["framing_errors"] == c["samples_lost"] == 0
    assert c["sequence_gaps"] == 0 and c["frames_ok"] > 400

    # the same test on the simulated rig, sample index by sample index
    sim = SimulatedRig(speed=None)
    sim.connect()
    drive(sim, DAC_CONFIG)
    sim_amp = column(collect(sim, 2.5), "amplitude_m")
    sim.close()
    n = min(sim_amp.size, amp.size)
    diff = np.abs(amp[:n] - sim_amp[:n])
    rel_late = abs(late.mean() / sim_amp[n - 5000 : n].mean() - 1.0)
    print(f"serial vs simulated rig: max |da| = {diff.max() * 1e9:.3f} nm, late rel {rel_late:.2e}")
    assert rel_late < 1e-4
    # the set-points travel as float32: the trajectories part only where a position sits on
    # an encoder count boundary (0.5 um), which moves the one-period estimate by nanometres
    assert diff.max() < 0.1e-6


def test_decimated_link_for_a_slower_line(shared_emu: Emulator) -> None:
    """Decimation 4 (what 921600 baud needs): every 4th sample arrives, on its true time."""
    # collect counts samples: 5000 decimated samples = 2 s of test
    blocks, _ = run_dac(shared_emu.path, 0.5, rig_id="dsp-test", decimation=4)
    t = column(blocks, "t_s")
    assert t.size >= 5_000
    assert t[-1] - t[0] == pytest.approx((t.size - 1) * 4e-4, abs=1e-6)
    np.testing.assert_allclose(np.diff(t), 4e-4, rtol=0, atol=1e-9)
    late = column(blocks, "amplitude_m")[-1250:]
    assert np.all(np.abs(late / 200e-6 - 1.0) < 0.01)


def test_nack_names_the_error_and_nothing_starts(shared_emu: Emulator) -> None:
    with connected(shared_emu.path) as rig:
        too_fast = DAC_CONFIG.model_copy(update={"frequency_hz": 3000.0})  # > 10 kHz / 4
        with pytest.raises(RigError, match=r"NACK bad_value .*offset 24: frequency_hz"):
            rig.configure(too_fast)
        with pytest.raises(RigError, match="not configured"):
            rig.start()
        with pytest.raises(RigError, match="not started"):
            rig.start_motion()
        with pytest.raises(RigError, match="gains refused"):
            rig.configure(DAC_CONFIG.model_copy(update={"gains": {"kp": -1.0}}))
        assert rig.health().counters["nacks"] == 1
        assert not rig.health().driving
    assert "NACK CONFIGURE bad_value offset=24" in shared_emu.text()


UNSTABLE = DriveConfig(
    controller="pr",
    gains={"kp": 2e5, "ki": 1e6},
    frequency_hz=50.0,
    amplitude_m=200e-6,
    normal_force_n=6.0,
    ramp_s=0.0,
    travel_limit_m=800e-6,
)


def travel_trip(rig: SerialDspRig) -> list[SampleBlock]:
    """An unstable PR run, until it trips ``travel`` (the coil off); its blocks."""
    drive(rig, UNSTABLE)
    blocks = collect(rig, 5.0)
    assert blocks and blocks[-1].trip == "travel"
    return blocks


def clear_trip(rig: SerialDspRig) -> None:
    """STOP clears the DSP's latch."""
    rig.stop()
    wait_for(lambda: rig.health().counters["dsp_state"] == 0, timeout=2.0)


def test_dsp_travel_trip_arrives_as_block_trip(shared_emu: Emulator) -> None:
    with connected(shared_emu.path) as rig:
        blocks = travel_trip(rig)
        assert blocks[-1].trip_values["dsp_trip_mask"] == 1.0
        assert rig.health().counters["dsp_state"] == 3  # tripped, latched on the DSP
        clear_trip(rig)
        # a new configure + start works after the trip
        drive(rig, DAC_CONFIG)
        assert sum(b.n for b in collect(rig, 0.3)) >= 2900
        rig.stop()
    assert re.search(r"^TRIP travel .*driving=False heater=off$", shared_emu.text(), re.M)


def trip_off_centre(rig: SerialDspRig) -> None:
    """A travel trip, cleared: friction holds the plate far off centre."""
    travel_trip(rig)
    clear_trip(rig)


def centred_drive(rig: SerialDspRig, duration_s: float) -> tuple[list[SampleBlock], float]:
    """DAC_CONFIG after a travel trip: its blocks (centring move and drive) and the drive's
    start (rig s, from the DSP)."""
    trip_off_centre(rig)
    drive(rig, DAC_CONFIG)
    blocks = collect(rig, duration_s)
    t_motion = rig.motion_t_s
    rig.stop()
    assert t_motion is not None
    return blocks, t_motion


def check_centred_drive(blocks: list[SampleBlock], t_motion: float) -> dict[str, float]:
    """The move came first, ended in the band with the holding force relaxed, and the drive
    started on centre; returns the move's result."""
    assert_no_trip(blocks)
    results = [b.centred for b in blocks if b.centred]
    assert len(results) == 1, results
    r = results[0]
    assert abs(r["start_offset_um"]) > 100  # the trip left it far off centre
    assert r["centred"] == 1.0 and abs(r["offset_um"]) <= 5.0
    assert abs(r["holding_v"]) <= RELAXED_V and r["relax_bursts"] >= 1
    before = [b for b in blocks if b.before_drive]  # the move, and any rest samples before it
    t_before = column(before, "t_s")
    assert t_before[-1] < t_motion <= t_before[-1] + 1.5e-4  # the drive follows it at once
    in_move = t_before >= t_motion - r["duration_s"] - 1e-9
    assert np.count_nonzero(in_move) == round(r["duration_s"] * 1e4)  # every tick, flagged
    assert np.max(np.abs(column(before, "voltage_v")[in_move])) > 1.0  # the coil moved it
    assert abs(column(before, "position_m")[in_move][0]) > 100e-6
    drive = [b for b in blocks if not b.before_drive and b.columns["t_s"][0] >= t_motion]
    x = column(drive, "position_m")
    assert x.size > 10_000
    first_cycle_mean = float(np.mean(x[:200]))  # one 50 Hz period
    assert abs(first_cycle_mean) <= 10e-6, first_cycle_mean
    late = column(drive, "amplitude_m")[-5000:]
    assert np.all(np.abs(late / 200e-6 - 1.0) < 0.01)
    return r


def centring_before_the_drive(url: str, text: Callable[[], str]) -> dict[str, float]:
    """A travel trip, then a DAC run on the DSP at ``url``: the checks of
    ``check_centred_drive`` and the DSP's CENTRED line (``text``: its log); the move's result."""
    with connected(url) as rig:
        blocks, t_motion = centred_drive(rig, 2.4)
    r = check_centred_drive(blocks, t_motion)
    assert re.search(r"^CENTRED .*result=centred", text(), re.M)
    return r


def test_plate_left_off_centre_is_centred_before_the_drive(shared_emu: Emulator) -> None:
    r = centring_before_the_drive(shared_emu.path, shared_emu.text)
    print(f"emulator centring: {r}")


def test_a_dsp_without_the_centring_capability_drives_as_before(
    emulators: Callable[..., Emulator],
) -> None:
    """Protocol v2 before the centring addition: no CENTRING capability, so the host sets no
    CENTRE flag, the DSP sends no CENTRING message and the drive starts at START_MOTION, off
    centre; a CONFIGURE with CENTRE is refused at the flags byte. The ticks at rest before
    the drive (the page START_MOTION arrived in) are cut off where SLOW says the drive began:
    the run's clock starts on the drive's first tick (it started 6-10 ms before it)."""
    emu = emulators("--without-centring")
    with connected(emu.path) as rig:
        trip_off_centre(rig)
        drive(rig, DAC_CONFIG)
        blocks = collect(rig, 0.5)
        t_motion = rig.motion_t_s
        rig.stop()
    assert not any(b.centred for b in blocks) and t_motion is not None
    for b in blocks:
        t = b.columns["t_s"]
        assert t[-1] < t_motion or t[0] >= t_motion, (t[0], t_motion, t[-1])  # never mixed
        assert t[-1] < t_motion or not b.before_drive
    first_driven = next(
        b for b in blocks if not b.before_drive and b.columns["t_s"][-1] >= t_motion
    )
    assert first_driven.columns["t_s"][0] == t_motion
    last_cycle = column(blocks, "position_m")[-200:]
    assert abs(np.mean(last_cycle)) > 50e-6  # still off centre after 0.5 s: no move ran
    assert "CENTRING" not in emu.text()
    assert "NACK CONFIGURE" not in emu.text()  # the host did not ask for it
    old_caps = CAPABILITIES & ~Capability.CENTRING
    asked = build_configure(DAC_CONFIG)
    asked = dataclasses.replace(asked, flags=asked.flags | ConfigFlags.CENTRE)
    assert check_configure(asked, old_caps, 10_000) == (1, "CENTRE needs the CENTRING capability")


def stop_during_centring(rig: SerialDspRig) -> SampleBlock:
    """A travel trip, then a DAC run stopped while its centring move runs; the last block."""
    trip_off_centre(rig)
    drive(rig, DAC_CONFIG)
    deadline = time.monotonic() + 5.0
    block: SampleBlock | None = None
    while time.monotonic() < deadline and (block is None or not block.before_drive):
        block = rig.poll(0.05)
    assert block is not None and block.before_drive and not block.centred
    rig.stop()
    assert not rig.health().driving
    wait_for(lambda: rig.health().counters["dsp_state"] == 0, timeout=2.0)
    return block


def check_stop_during_centring(url: str, text: Callable[[], str]) -> None:
    """``stop_during_centring`` on the DSP at ``url``; its log (``text``) after the move began:
    STOP switched the coil off and the drive never started."""
    with connected(url) as rig:
        stop_during_centring(rig)
    log = text()
    after = log[log.rindex("\nCENTRING ") :]
    assert re.search(r"^STOP .*from=running driving=False$", after, re.M)
    assert "START_MOTION" not in after and "CENTRED" not in after


def test_stop_during_the_centring_move_switches_the_coil_off(shared_emu: Emulator) -> None:
    check_stop_during_centring(shared_emu.path, shared_emu.text)


#: a DSP whose watchdog only commands feed, and times out 200 ms after the last: the move
#: after START_MOTION (0.34 s from a travel trip's rest) outlasts it
DEAF_DSP_ARGS = ("--ignore-heartbeats", "--heartbeat-timeout-ms", "200")


def heartbeat_lost_during_centring(url: str, text: Callable[[], str]) -> None:
    """A travel trip, then a DAC run on the DSP at ``url`` whose centring move the heartbeat
    watchdog ends: the run trips ``heartbeat_lost``, the coil is off and no drive followed
    (``text``: the DSP's log)."""
    with connected(url) as rig:
        trip_off_centre(rig)
        drive(rig, DAC_CONFIG)
        blocks = collect(rig, 3.0)
        assert blocks[-1].trip == "heartbeat_lost"
        assert not any(b.centred for b in blocks)  # the move never ended
        assert not rig.health().driving
    log = text()
    after = log[log.rindex("\nCENTRING ") :]
    assert re.search(r"^HEARTBEAT_LOST .*driving=False", after, re.M)
    assert "START_MOTION" not in after and "CENTRED" not in after


def test_heartbeat_loss_during_the_centring_move_trips_with_the_coil_off(
    emulators: Callable[..., Emulator],
) -> None:
    emu = emulators(*DEAF_DSP_ARGS)
    heartbeat_lost_during_centring(emu.path, emu.text)


def test_heartbeat_lost_on_the_dsp_trips_the_run(emulators: Callable[..., Emulator]) -> None:
    emu = emulators("--ignore-heartbeats")
    blocks, _ = run_dac(emu.path, 3.0)
    assert blocks[-1].trip == "heartbeat_lost"
    t_run = column(blocks, "t_s")
    run_s = t_run[-1] - t_run[0]
    assert 0.45 < run_s < 0.7, run_s  # the DSP's 500 ms watchdog, to within a page or two
    _, line = emu.wait_line(lambda s: s.startswith("HEARTBEAT_LOST"))
    assert line.endswith("driving=False")


def test_light_corruption_is_counted_and_the_run_continues(
    emulators: Callable[..., Emulator],
) -> None:
    emu = emulators("--corrupt-fraction", "1e-5", "--seed", "1")
    blocks, health = run_dac(emu.path, 2.5)
    c = health.counters
    assert_no_trip(blocks)
    lost_pages = c["crc_errors"] + c["framing_errors"]
    print(f"1e-5 corruption: {c['crc_errors']} CRC errors, {c['samples_lost']} samples lost")
    assert lost_pages > 0 and c["samples_lost"] > 0 and c["resyncs"] > 0
    assert c["bytes_discarded"] > 0 and c["sequence_gaps"] > 0
    for b in blocks:  # each block is consecutive; gaps fall between blocks
        np.testing.assert_allclose(np.diff(b.columns["t_s"]), 1e-4, atol=1e-9)
    t = column(blocks, "t_s")
    assert round((t[-1] - t[0]) * 1e4) + 1 - t.size == c["samples_lost"]
    assert abs(column(blocks, "amplitude_m")[-2000:].mean() / 200e-6 - 1) < 0.01


def test_reconnects_over_tcp_after_the_dsp_dies_and_never_restarts_the_run(
    emulators: Callable[..., Emulator],
) -> None:
    emu = emulators("--url", "socket://127.0.0.1:0", pty=False)
    with connected(emu.url) as rig:
        drive(rig, DAC_CONFIG)
        collect(rig, 0.5)
        t_kill = time.monotonic()
        emu.kill()
        trip_block = None
        while time.monotonic() - t_kill < 2.0:
            b = rig.poll(0.02)
            if b is not None and b.trip is not None:
                trip_block = b
                break
        delay = time.monotonic() - t_kill
        print(f"driver: link_lost {delay * 1000:.1f} ms after SIGKILL of the emulator")
        assert trip_block is not None and trip_block.trip == "link_lost" and delay < 0.2
        # nothing is held back: the trip comes on the last page, or alone on a zero-row block
        assert set(trip_block.columns) == set(SAMPLE_COLUMNS)
        assert not rig.health().connected
        with pytest.raises(RigError, match="not connected"):
            rig.configure(DAC_CONFIG)
        rig.stop()  # never raises, even with the link down
        # the DSP comes back on the same address: the driver reconnects, does not restart
        emu2 = emulators("--url", emu.url, pty=False)
        wait_for(lambda: rig.health().connected, timeout=10.0)
        health = rig.health()
        assert health.counters["reconnects"] == 1 and health.counters["link_losses"] == 1
        assert not health.driving
        time.sleep(0.3)
        assert "START" not in emu2.text()
        rig.configure(DAC_CONFIG)  # the operator starts a new run
        rig.start()
        rig.start_motion()
        assert sum(b.n for b in collect(rig, 0.3)) >= 2900
        rig.stop()


def test_version_mismatch_and_garbage_are_refused_at_connect(
    emulators: Callable[..., Emulator], tmp_path: Path
) -> None:
    late = emulators("--garbage-at-connect", "1.0")
    # garbage before the HELLO only: resynchronised and counted
    rig = SerialDspRig(late.path)
    rig.connect()
    c = rig.health().counters
    rig.close()
    assert c["bytes_discarded"] > 0 and c["resyncs"] >= 1
    v1 = emulators("--protocol-version", "1")
    garbage = emulators("--garbage-at-connect")
    rig = SerialDspRig(v1.path)
    with pytest.raises(RigError) as refused:
        rig.connect()
    text = str(refused.value)
    assert "speaks protocol version 1, this host speaks version 2" in text, text
    assert "refusing to run it: update the DSP firmware" in text
    assert not rig.health().connected
    with pytest.raises(RigError, match="protocol version 1"):
        rig.configure(DAC_CONFIG)  # nothing is ever sent to it
    rig = SerialDspRig(garbage.path, connect_timeout_s=1.0)
    with pytest.raises(RigError, match=r"no HELLO from a DSP .* no valid frame"):
        rig.connect()
    # the server refuses to start on the mismatched DSP, saying why in its output
    with pytest.raises(AssertionError, match=r"speaks protocol version 1"):
        start_server(tmp_path / "v1", "--rig", "serial", "--port-url", v1.path)
    for emu in (v1, garbage):
        assert not re.search(r"^(CONFIGURE|START)", emu.text(), re.M), emu.text()


# ---------------------------------------------------------------------------------------------
# End to end: hfrr serve --rig serial --port-url <pty>
# ---------------------------------------------------------------------------------------------


@contextlib.contextmanager
def ws_connect(s: Server) -> Iterator[ClientConnection]:
    """A websocket client as the operator, past its hello."""
    with connect(s.ws_url, additional_headers={"Authorization": f"Bearer {s.operator}"}) as ws:
        assert ws_recv(ws)["type"] == "hello"
        yield ws


def is_end(m: dict[str, Any]) -> bool:
    return m["type"] == "state" and m["state"]["state"] in TERMINAL


def cycles_until_end(ws: ClientConnection) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """The cycle metrics the websocket sends until the run ends, and the ending message."""
    cycles: list[dict[str, Any]] = []
    while True:
        m = ws_recv(ws)
        if m["type"] == "cycles":
            cycles.extend(m["metrics"])
        if is_end(m):
            return cycles, m


def start_run(s: Server, spec: dict[str, Any]) -> str:
    with s.op() as c:
        r = c.post("/api/rig/start", json=spec)
    assert r.status_code == 200, r.text
    run_id: str = r.json()["run"]["run_id"]
    return run_id


def start_on_lossy_link(s: Server, spec: dict[str, Any], attempts: int = 4) -> str:
    """Start as an operator would on a lossy line: at 1 % byte corruption an ACK (19 bytes)
    is lost with p = 0.17, so all of the driver's CONFIGURE attempts fail now and then; the
    server then refuses the start (503, nothing driven) and the operator presses Start again."""
    with s.op() as c:
        for _ in range(attempts):
            r = c.post("/api/rig/start", json=spec)
            if r.status_code == 409 and "acknowledge" in r.text:
                # a start that got through CONFIGURE but lost the link after it tripped
                # link_lost: the operator acknowledges and presses Start again
                c.post("/api/rig/acknowledge")
                continue
            if not (r.status_code == 503 and "no ACK" in r.text):
                break
    assert r.status_code == 200, r.text
    run_id: str = r.json()["run"]["run_id"]
    return run_id


def run_log(s: Server, run_id: str) -> tuple[dict[str, Any], str]:
    """(run record, samples CSV) from the run-log API, once the run has ended there."""
    with s.op() as c:

        def row() -> dict[str, Any] | None:
            runs = c.get("/api/runs").json()["runs"]
            done = [r for r in runs if r.get("run_id", r.get("id")) == run_id]
            return done[0] if done and done[0].get("outcome") in TERMINAL else None

        rec = wait_for(row, timeout=10.0)
        r = c.get(f"/api/runs/{run_id}/samples.csv")
        assert r.status_code == 200, r.text
        return rec, r.text


def csv_times(text: str) -> np.ndarray:
    lines = [ln for ln in text.splitlines() if ln and not ln.startswith("#")]
    head = lines[0].split(",")
    j = head.index("t_s")
    return np.array([float(ln.split(",")[j]) for ln in lines[1:]])


def test_end_to_end_run_logged_then_dsp_killed_trips_link_lost(
    emulated_server: Callable[..., tuple[Emulator, Server]],
) -> None:
    emu, srv = emulated_server()
    try:
        with srv.op() as c:
            rig = c.get("/api/rig").json()
        assert rig["rig"]["kind"] == "serial-dsp" and rig["health"]["connected"]
        # (b) a whole DAC run at 50 Hz / 200 um
        with ws_connect(srv) as ws:
            run_id = start_run(srv, {**DAC_SPEC, "duration_s": 3.0})
            cycles, m = cycles_until_end(ws)
        assert m["state"]["state"] == "completed", m
        assert m["run"]["elapsed_s"] == pytest.approx(3.0, abs=2e-4)
        late = [c for c in cycles if c["t_s"] >= 1.5]
        assert len(late) > 60
        assert all(abs(c["amplitude_um"] / 200.0 - 1.0) < 0.01 for c in late)
        with srv.op() as c:
            health = c.get("/api/rig").json()["health"]
        assert health["counters"]["crc_errors"] == 0 and health["counters"]["frames_ok"] > 500
        assert not health["driving"]
        times = csv_times(run_log(srv, run_id)[1])
        # the drive's 3 s from t = 0; before it, the samples of START_MOTION's way to the DSP
        # (and of a centring move, none here: the plate rests on centre), as on the sim rig
        assert np.count_nonzero(times >= 0.0) == pytest.approx(30_000, abs=2)
        assert np.all(np.diff(times) > 0) and times[0] > -0.5

        # (d) the DSP dies mid-run: link_lost within 200 ms, data up to the loss kept
        with ws_connect(srv) as ws:
            run_id = start_run(srv, {**DAC_SPEC, "duration_s": 30.0})
            # the run's clock starts with the drive (the DSP's START_MOTION line)
            start_at, _ = emu.wait_line(lambda s: s.startswith("START_MOTION "), nth=2)
            ws_until(ws, lambda m: m["type"] == "cycles" and m["metrics"][-1]["t_s"] >= 1.0)
            t_kill = time.monotonic()
            emu.kill()
            trip = ws_until(ws, lambda m: m["type"] == "trip", timeout=5.0)
            t_trip = time.monotonic()
            end = ws_until(ws, is_end, timeout=5.0)
        delay = t_trip - t_kill
        elapsed = end["run"]["elapsed_s"]
        ran_for = t_kill - start_at
        print(
            f"e2e: trip {trip['reason']} {delay * 1000:.1f} ms after SIGKILL "
            f"(driver: {trip['values']}); last sample at run t={elapsed:.4f} s, "
            f"DSP ran {ran_for:.4f} s"
        )
        assert trip["reason"] == "link_lost" and end["state"]["state"] == "tripped"
        assert delay < 1.0  # measured ~20-40 ms; generous bound on a loaded machine
        assert trip["values"]["no_data_for_s"] < 0.2  # the driver's own measure of the loss
        assert abs(ran_for - elapsed) < 0.15  # the samples up to the loss were kept
        rec, text = run_log(srv, run_id)
        assert rec["outcome"] == "tripped"
        times = csv_times(text)
        assert times.size > 9000
        np.testing.assert_allclose(np.diff(times), 1e-4, atol=2e-6)
        with srv.op() as c:
            snap = c.get("/api/rig").json()
        assert snap["health"]["counters"]["link_losses"] == 1
        assert not snap["health"]["connected"]
        assert httpx.get(f"{srv.base}/healthz").json()["worker_alive"]
    finally:
        srv.stop()


def test_end_to_end_one_percent_corruption_trips_by_policy(
    emulated_server: Callable[..., tuple[Emulator, Server]],
) -> None:
    """1 % of the DSP's bytes corrupted: a 1030-byte page survives with p = 0.99^1030 = 3e-5,
    so almost no samples arrive. Policy: the run trips (``link_lost``: no samples for the spec's
    ``link_timeout_s``; the driver's own backstop stops the DSP after 2 s without a page);
    the server does not crash and counts what it discarded."""
    # the handshake survives: HELLO is retried
    emu, srv = emulated_server("--corrupt-fraction", "0.01", "--seed", "3")
    try:
        trip: dict[str, Any] | None = None
        with ws_connect(srv) as ws:
            start_on_lossy_link(srv, {**DAC_SPEC, "duration_s": 20.0})
            t_start = time.monotonic()
            with contextlib.suppress(AssertionError, TimeoutError):
                trip = ws_until(ws, lambda m: m["type"] == "trip", timeout=6.0)
                end = ws_until(ws, is_end, timeout=5.0)
                assert end["state"]["state"] == "tripped"
        # whatever the server did, the coil is off: the driver stopped the DSP
        at, _ = emu.wait_line(lambda s: s.startswith("STOP "), timeout=5.0)
        print(f"1 % corruption: DSP stopped {at - t_start:.2f} s after the start")
        with srv.op() as c:
            snap = c.get("/api/rig").json()
        counters = snap["health"]["counters"]
        print(f"1 % corruption: trip {trip and trip['reason']}; counters {counters}")
        assert counters["crc_errors"] + counters["framing_errors"] > 50
        assert counters["bytes_discarded"] > 10_000
        # a full page is lost, but a short one (a page cut at the drive's start: the move and
        # the drive each begin a page) survives 1 % corruption now and then; the samples
        # between such pages count as lost, never more than the DSP made (20 s at 10 kHz)
        assert 0 <= counters["samples_lost"] < 20 * 10_000
        assert snap["health"]["worker_alive"] and srv.proc.poll() is None
        assert emu.proc.poll() is None and not snap["health"]["driving"]
        assert trip is not None and trip["reason"] in ("link_lost", "link_errors"), trip
        with srv.op() as c:
            assert c.post("/api/rig/acknowledge").json()["state"]["state"] == "idle"
    finally:
        srv.stop()


def test_host_killed_mid_run_the_dsp_stops_driving(
    emulated_server: Callable[..., tuple[Emulator, Server]],
) -> None:
    emu, srv = emulated_server()
    try:
        with ws_connect(srv) as ws:
            start_run(srv, {**DAC_SPEC, "duration_s": 30.0})
            ws_until(ws, lambda m: m["type"] == "cycles" and m["metrics"][-1]["t_s"] >= 0.5)
        t_kill = time.monotonic()
        os.kill(srv.proc.pid, signal.SIGKILL)
        srv.proc.wait(10)
        at, line = emu.wait_line(lambda s: s.startswith("HEARTBEAT_LOST"), timeout=5.0)
    finally:
        srv.stop()
    silent_ms = float(re.search(r"silent_ms=([\d.]+)", line).group(1))  # type: ignore[union-attr]
    print(f"host killed: DSP stopped {(at - t_kill) * 1000:.0f} ms later: {line}")
    assert line.endswith("driving=False")
    # the watchdog's 500 ms plus the emulator's loop latency (printed to 0.1 ms: 500.0 is
    # a trip just past the timeout)
    assert 500 <= silent_ms < 600
    assert at - t_kill < 1.5
    assert emu.proc.poll() is None  # the DSP is still up, waiting for a host
    # the compiled code was loaded before the run, not while the DSP streamed (runs/warmup.py)
    text = srv.log()
    assert text.index("compiled code loaded") < text.index("state idle -> starting")


def test_emulator_records_rejected_frames_for_their_nack() -> None:
    from server.devices.dsp.emulator_io import HostDecoder
    from server.devices.dsp.protocol import ErrorCode, Start, cobs_decode, cobs_encode, encode_frame

    dec = HostDecoder()
    good = encode_frame(Start(), 7)
    raw = bytearray(cobs_decode(good[:-1]))
    raw[-1] ^= 0x5A  # break the CRC, keep the header readable
    bad = cobs_encode(bytes(raw)) + b"\x00"
    out = dec.feed(bad + encode_frame(Start(), 8))
    assert [seq for seq, _ in out] == [8]
    assert [(seq, err.code) for seq, _t, err in dec.rejected] == [(7, ErrorCode.BAD_CRC)]
    assert dec.crc_errors == 1


# ---------------------------------------------------------------------------------------------
# Protocol v2: the bath (heater loop, slow channels, temperature trips) over the pty
# ---------------------------------------------------------------------------------------------

BATH_CONFIG = DriveConfig(
    controller="dac",
    frequency_hz=50.0,
    amplitude_m=500e-6,
    normal_force_n=0.2 * 9.80665,
    ramp_s=0.5,
    travel_limit_m=1e-3,
    fluid_temperature_c=60.0,
    simulation=SimulationOptions(fluid="reference-high", seed=3),
)


def slow_series(blocks: list[SampleBlock]) -> dict[str, np.ndarray]:
    keys = [k for k in blocks[0].slow] if blocks and blocks[0].slow else []
    return {k: np.concatenate([b.slow[k] for b in blocks if b.slow]) for k in keys}


def heat_then_drive(
    rig: SerialDspRig | SimulatedRig, settle_s: float, motion_s: float
) -> tuple[list[SampleBlock], float]:
    """START, poll until the bath has been within 60 ± 2 °C for ``settle_s``, START_MOTION,
    ``motion_s`` of driven test; (blocks, rig time of the motion start)."""
    rig.configure(BATH_CONFIG)
    rig.start()
    stable = StabilityDetector(60.0, 2.0, settle_s)
    blocks: list[SampleBlock] = []
    t_motion: float | None = None
    deadline = time.monotonic() + 100.0
    while time.monotonic() < deadline:
        b = rig.poll(0.05)
        if b is None:
            continue
        blocks.append(b)
        assert b.trip is None, b.trip
        slow = b.slow or {"t_s": [], "fluid_temperature_c": []}
        for t, temp in zip(slow["t_s"], slow["fluid_temperature_c"], strict=True):
            if t_motion is None and stable.update(float(t), float(temp)):
                rig.start_motion()
                t_motion = float(t)
        if t_motion is not None and b.n and b.columns["t_s"][-1] > t_motion + motion_s:
            break
    rig.stop()
    assert t_motion is not None
    return blocks, t_motion


def test_heated_run_over_the_emulator_equals_the_simulated_rig(
    emulators: Callable[..., Emulator],
) -> None:
    """The same heated test (reference-high fluid, seed 3) on the simulated rig and over the
    emulator's pty at --speed max: the same temperature series within the sensor noise, the
    same verdict on the bath (60 ± 2 °C from motion start), the film channel on both."""
    emu = emulators("--fluid", "reference-high", "--sim-seed", "3", "--speed", "max",
                    "--normal-force-n", str(BATH_CONFIG.normal_force_n))  # fmt: skip
    with connected(emu.path, decimation=50) as rig:
        blocks, t_motion = heat_then_drive(rig, settle_s=20.0, motion_s=10.0)
        t0 = blocks[0].columns["t_s"][0] if blocks[0].n else blocks[0].slow["t_s"][0] - 0.1
    sim = SimulatedRig(speed=None)
    sim.connect()
    try:
        sim_blocks, sim_motion = heat_then_drive(sim, settle_s=20.0, motion_s=10.0)
        sim_t0 = sim_blocks[0].columns["t_s"][0]
    finally:
        sim.close()
    emu_slow, sim_slow = slow_series(blocks), slow_series(sim_blocks)
    # the emulator adds one row at the START_MOTION tick (it carries motion_start_index)
    on_grid = np.abs((emu_slow["t_s"] - t0) * 10 - np.rint((emu_slow["t_s"] - t0) * 10)) < 1e-6
    e_t = np.rint((emu_slow["t_s"][on_grid] - t0) * 10).astype(int)
    s_t = np.rint((sim_slow["t_s"] - sim_t0) * 10).astype(int)
    common, ei, si = np.intersect1d(e_t, s_t, return_indices=True)
    assert common.size > 600  # > 60 s of bath on both
    e_temp = emu_slow["fluid_temperature_c"][on_grid][ei]
    s_temp = sim_slow["fluid_temperature_c"][si]
    diff = np.abs(e_temp - s_temp)
    e_rise = e_temp[-1] - e_temp[0]
    print(
        f"heated run, emulator vs simulated rig: {common.size} slow rows, max |dT| = "
        f"{diff.max():.3g} K (sensor noise 0.05 K), rise {e_rise:.2f} K, motion at "
        f"{t_motion - t0:.1f} s / {sim_motion - sim_t0:.1f} s after START"
    )
    assert diff.max() < 0.05  # within the sensor's noise (float32 gains and readings)
    assert e_rise > 30.0
    for series, tm in ((emu_slow, t_motion), (sim_slow, sim_motion)):
        after = series["fluid_temperature_c"][series["t_s"] >= tm]
        assert after.size >= 90 and np.all(np.abs(after - 60.0) <= 2.0)  # same verdict: in band
    film = column(blocks, "contact_potential_v")
    assert np.all(np.isfinite(film)) and np.nanmax(film) > 0.0075  # the film channel


def test_over_temperature_on_the_emulator_trips_with_coil_and_heater_off(
    emulators: Callable[..., Emulator],
) -> None:
    emu = emulators("--thermal-fault", "heater-stuck-on", "--speed", "max")
    with connected(emu.path, decimation=100) as rig:
        drive(rig, BATH_CONFIG.model_copy(update={"simulation": None}))
        blocks: list[SampleBlock] = []
        deadline = time.monotonic() + 90.0
        while time.monotonic() < deadline and not (blocks and blocks[-1].trip):
            b = rig.poll(0.05)
            if b is not None:
                blocks.append(b)
        health = rig.health()
    assert blocks and blocks[-1].trip == "over_temperature", blocks[-1].trip if blocks else None
    temps = slow_series(blocks)["fluid_temperature_c"]
    print(f"stuck-on heater: tripped at {temps[-1]:.3f} °C, max {temps.max():.3f} °C")
    assert 80.0 < temps[-1] < 81.0 and temps.max() < 81.0  # before the hard limit + 1 °C
    assert not health.driving and health.counters["dsp_state"] == 3
    assert blocks[-1].trip_values["dsp_trip_mask"] == 0x20
    _, line = emu.wait_line(lambda s: s.startswith("TRIP over_temperature"))
    assert "driving=False heater=off" in line
