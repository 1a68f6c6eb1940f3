"""Interlocks on synthetic blocks, and through the control worker with the simulated rig."""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import pytest

from server.devices.rig import RigHealth, SampleBlock
from server.devices.sim.simulated_rig import SimulatedRig
from server.model.cycles import CycleMetrics
from server.model.states import TRANSITIONS, IllegalTransition, RunState
from server.runs.cycles import CycleAnalyzer
from server.runs.interlocks import Interlocks
from server.runs.manager import RigService
from server.runs.state import StateMachine
from server.spec import TestSpec

T = 1e-4


def block(t0: float, n: int, **cols: Any) -> SampleBlock:
    t = t0 + np.arange(n) * T
    base = {
        "t_s": t,
        "position_m": 100e-6 * np.sin(2 * np.pi * 50 * t),
        "voltage_v": np.full(n, 2.0),
        "friction_n": np.zeros(n),
        "normal_force_n": np.full(n, 6.0),
        "amplitude_m": np.full(n, 100e-6),
        "offset_m": np.zeros(n),
        "target_m": np.full(n, 100e-6),
    }
    for k, v in cols.items():
        base[k] = np.broadcast_to(np.asarray(v, dtype=float), (n,)).copy()
    return SampleBlock(first_index=round(t0 / T), columns=base)


def spec(**limits: Any) -> TestSpec:
    return TestSpec(amplitude_um=100, frequency_hz=50, ramp_s=0, limits=limits)


def feed(il: Interlocks, blocks: list[SampleBlock]) -> Any:
    for b in blocks:
        trip = il.check(b)
        if trip:
            return trip
    return None


def test_travel() -> None:
    il = Interlocks(spec(travel_limit_um=150), bus_voltage_v=42, t_start_s=0)
    assert il.check(block(0, 100)) is None
    trip = il.check(block(0.01, 100, position_m=160e-6))
    assert trip is not None and trip.reason == "travel"
    assert trip.values["position_um"] == pytest.approx(160)


def test_voltage_dwell_across_blocks() -> None:
    il = Interlocks(spec(voltage_dwell_s=0.05), bus_voltage_v=42, t_start_s=0)
    at_bus = [block(i * 0.01, 100, voltage_v=42.0) for i in range(5)]
    assert feed(il, at_bus) is None  # 0.05 s, not longer
    trip = il.check(block(0.05, 100, voltage_v=-42.0))
    assert trip is not None and trip.reason == "voltage"
    assert trip.values["at_bus_for_s"] > 0.05
    il2 = Interlocks(spec(voltage_dwell_s=0.05), bus_voltage_v=42, t_start_s=0)
    broken = [block(i * 0.01, 100, voltage_v=42.0 if i % 3 else 1.0) for i in range(30)]
    assert feed(il2, broken) is None  # never continuously at the bus for 0.05 s


def test_amplitude_band_after_settle_only() -> None:
    il = Interlocks(
        spec(amplitude_band_pct=10, amplitude_dwell_s=0.1, settle_s=0.5),
        bus_voltage_v=42,
        t_start_s=0,
    )
    low = [block(i * 0.01, 100, amplitude_m=50e-6) for i in range(50)]  # during settle
    assert feed(il, low) is None
    after = [block(0.5 + i * 0.01, 100, amplitude_m=50e-6) for i in range(12)]
    trip = feed(il, after)
    assert trip is not None and trip.reason == "amplitude_band"
    assert trip.values["amplitude_um"] == pytest.approx(50)


def test_non_finite() -> None:
    il = Interlocks(spec(), bus_voltage_v=42, t_start_s=0)
    b = block(0, 100)
    b.columns["voltage_v"][7] = np.nan
    trip = il.check(b)
    assert trip is not None and trip.reason == "non_finite" and trip.values["column"] == "voltage_v"


def test_link_timeout_and_arming() -> None:
    il = Interlocks(spec(link_timeout_s=0.5), bus_voltage_v=42, t_start_s=0)
    assert il.link_timeout(0.4) is None
    trip = il.link_timeout(0.6)
    assert trip is not None and trip.reason == "link_lost"
    down = RigHealth(connected=False, driving=False)
    armed = Interlocks.arm(spec(), down, 42.0)
    assert armed is not None and armed.reason == "link_lost"
    stale = RigHealth(connected=True, driving=False, last_sample_age_s=3.0)
    assert Interlocks.arm(spec(), stale, 42.0) is not None
    ok = RigHealth(connected=True, driving=False, last_sample_age_s=0.001)
    assert Interlocks.arm(spec(), ok, 42.0) is None


def row(t: float, mu: float) -> CycleMetrics:
    return CycleMetrics(0, t, 100, 100, 0, 0.01, mu * 6, mu, 6.0, 2.0)


def test_friction_cutoffs() -> None:
    il = Interlocks(
        spec(friction_mu_limit=0.2, friction_mu_hold_s=1.0, settle_s=0),
        bus_voltage_v=42,
        t_start_s=0,
    )
    assert il.check_cycles([row(0.02 * i, 0.3) for i in range(50)]) is None  # 0.98 s
    trip = il.check_cycles([row(1.02 + 0.02 * i, 0.3) for i in range(3)])
    assert trip is not None and trip.reason == "friction_cutoff"
    il = Interlocks(
        spec(friction_mu_limit=0.2, friction_mu_hold_s=1.0, settle_s=0),
        bus_voltage_v=42,
        t_start_s=0,
    )
    wobble = [row(0.02 * i, 0.3 if i % 10 else 0.1) for i in range(500)]
    assert il.check_cycles(wobble) is None
    il = Interlocks(spec(friction_mu_spike=0.5, settle_s=0), bus_voltage_v=42, t_start_s=0)
    trip = il.check_cycles([row(0.1, 0.2), row(0.12, 0.6)])
    assert trip is not None and trip.reason == "friction_spike"


def test_state_machine_table() -> None:
    sm = StateMachine()
    with pytest.raises(IllegalTransition):
        sm.transition(RunState.RUNNING, run_id=None)
    seqs = [
        sm.transition(s, run_id="r").seq
        for s in (RunState.STARTING, RunState.RUNNING, RunState.TRIPPED)
    ]
    assert seqs == [1, 2, 3]
    with pytest.raises(IllegalTransition):
        sm.transition(RunState.STARTING, run_id="r")  # latched until acknowledged
    sm.transition(RunState.IDLE, run_id="r")
    for state in RunState:
        assert state in TRANSITIONS


def test_cycle_analyzer_non_integer_period() -> None:
    f = 30.0
    an = CycleAnalyzer(f, T, t0_s=0.05)
    t = np.arange(0, 1.0, T)
    x = (
        1e-5
        + 120e-6 * np.sin(2 * np.pi * f * (t - 0.05) + 0.3)
        + 6e-6 * np.sin(4 * np.pi * f * (t - 0.05))
    )
    rows: list[CycleMetrics] = []
    for i in range(0, t.size, 137):
        sl = slice(i, i + 137)
        rows += an.feed(
            SampleBlock(
                i,
                {
                    "t_s": t[sl],
                    "position_m": x[sl],
                    "voltage_v": np.ones(t[sl].size),
                    "friction_n": np.full(t[sl].size, 0.6),
                    "normal_force_n": np.full(t[sl].size, 6.0),
                    "amplitude_m": x[sl],
                    "offset_m": x[sl],
                    "target_m": np.full(t[sl].size, 120e-6),
                },
            )
        )
    assert len(rows) == 28  # (1.0 - 0.05) * 30 = 28.5 complete cycles
    assert [r.index for r in rows] == list(range(28))
    for r in rows:
        assert r.amplitude_um == pytest.approx(120, rel=2e-3)
        assert r.offset_um == pytest.approx(10, abs=0.3)
        assert r.thd == pytest.approx(0.05, rel=0.05)
        assert r.friction_coefficient == pytest.approx(0.1)


def wait_end(svc: RigService, timeout: float = 60) -> RunState:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if svc.machine.state not in (RunState.STARTING, RunState.RUNNING):
            return svc.machine.state
        time.sleep(0.02)
    raise AssertionError("run did not end")


def test_cutoff_trips_when_simulated_friction_rises() -> None:
    msgs: list[Any] = []
    svc = RigService(SimulatedRig(speed=None), msgs.append, rig_id="t")
    svc.start_worker()
    try:
        base = {"controller": "dac", "frequency_hz": 50, "amplitude_um": 200, "ramp_s": 0.2}
        calm = TestSpec(
            **base,
            duration_s=3,
            limits={"friction_mu_limit": 0.2, "friction_mu_hold_s": 0.5, "settle_s": 0.5},
        )
        svc.command("start", spec=calm, by="test").result(60)
        assert wait_end(svc) is RunState.COMPLETED
        mu_calm = svc.run.summary.friction_coefficient
        assert mu_calm < 0.2
        rising = TestSpec(
            **base,
            duration_s=20,
            limits={"friction_mu_limit": 0.2, "friction_mu_hold_s": 0.5, "settle_s": 0.5},
            simulation={
                "scenario": {
                    "kind": "film-breakdown",
                    "at_s": 2.0,
                    "rise_s": 1.0,
                    "final_factor": 3.0,
                }
            },
        )
        svc.command("start", spec=rising, by="test").result(60)
        assert wait_end(svc) is RunState.TRIPPED
        assert svc.run.reason == "friction_cutoff"
        assert svc.run.values["friction_coefficient"] > 0.2
        assert 2.0 < svc.run.values["t_s"] < 5.0
    finally:
        svc.shutdown()


def test_cycle_analyzer_skips_cycles_with_missing_samples() -> None:
    f = 50.0
    an = CycleAnalyzer(f, T, t0_s=0.0)
    t = np.arange(0, 0.2, T)
    keep = np.ones(t.size, bool)
    keep[450:500] = False  # a lost page of 50 samples inside cycle 2
    x = 100e-6 * np.sin(2 * np.pi * f * t)
    cols = {
        "t_s": t,
        "position_m": x,
        "voltage_v": np.ones(t.size),
        "friction_n": np.zeros(t.size),
        "normal_force_n": np.full(t.size, 6.0),
        "amplitude_m": x,
        "offset_m": x,
        "target_m": np.full(t.size, 100e-6),
    }
    rows = an.feed(SampleBlock(0, {k: v[keep] for k, v in cols.items()}))
    assert [r.index for r in rows] == [0, 1, 3, 4, 5, 6, 7, 8]
    assert an.skipped == 1
    assert all(r.amplitude_um == pytest.approx(100, rel=1e-3) for r in rows)
