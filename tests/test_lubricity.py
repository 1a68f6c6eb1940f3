"""The whole lubricity test on the simulated rig: bath phases, interlocks, film, summary,
conformance, the fluid library on the CLI and REST, and one full ISO 12156-1 run on a real
server.

Headless tests drive the real worker (:class:`RigService`) over the real simulated rig as
fast as it goes, with a recorder that keeps every block (a real in-memory run log, not a mock).
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import pytest

from server.devices.rig import SampleBlock
from server.devices.sim.simulated_rig import SimulatedRig
from server.devices.sim.tribology import MotionState, TriboBench
from server.model.cycles import CycleMetrics
from server.model.record import RunRecord
from server.model.states import ACTIVE, RunState
from server.runs.manager import NullRecorder, RigService
from server.scheduling.conformance import run_conformance
from server.scheduling.plan import QueueRequest, expand
from server.spec import TestSpec
from tests.conftest import Server, wait_for

ISO_SHORT = {
    "frequency_hz": 50,
    "amplitude_um": 500,
    "normal_force_n": 1.96133,
    "duration_s": 20,
    "ramp_s": 0.5,
    "fluid": "reference-high",
    "fluid_temperature_c": 60,
    "temperature_band_c": 2,
    "temperature_settle_s": 60,
}


class KeepBlocks(NullRecorder):
    """A run log in memory: every block and cycle of the runs it is given."""

    def __init__(self) -> None:
        self.blocks: list[SampleBlock] = []
        self.rows: list[CycleMetrics] = []

    def samples(self, run: RunRecord, block: SampleBlock) -> None:
        self.blocks.append(block)

    def cycles(self, run: RunRecord, rows: list[CycleMetrics]) -> None:
        self.rows.extend(rows)


@pytest.fixture
def worker() -> Iterator[tuple[RigService, SimulatedRig, KeepBlocks, list[Any]]]:
    rig = SimulatedRig(speed=None)
    rec = KeepBlocks()
    msgs: list[Any] = []
    svc = RigService(rig, msgs.append, rig_id="sim-1", recorder=rec)
    svc.start_worker()
    yield svc, rig, rec, msgs
    svc.shutdown()


def run_spec(svc: RigService, spec: dict[str, Any], timeout_s: float = 120.0) -> RunRecord:
    svc.command("start", spec=TestSpec.model_validate(spec), by="test").result(60)
    deadline = time.monotonic() + timeout_s
    while svc.machine.state in ACTIVE:
        assert time.monotonic() < deadline, f"still {svc.machine.state}"
        time.sleep(0.02)
    assert svc.run is not None
    return svc.run


def slow_rows(blocks: list[SampleBlock]) -> dict[str, np.ndarray]:
    rows = [b.slow for b in blocks if b.n_slow]
    return {k: np.concatenate([r[k] for r in rows]) for k in rows[0]}


def states(msgs: list[Any]) -> list[tuple[str, str]]:
    return [
        (m.state.state.value, m.state.reason or "") for m in msgs if type(m).__name__ == "State"
    ]


def test_motion_starts_only_after_the_bath_held_its_band_for_the_settle_time(worker: Any) -> None:
    svc, _rig, rec, msgs = worker
    run = run_spec(svc, ISO_SHORT)
    assert run.state is RunState.COMPLETED
    seen = [s for s, _ in states(msgs)]
    assert seen[:4] == ["heating", "stabilising", "starting", "running"]
    # the first driven sample comes after 60 s inside 60 +- 2 °C, on the recorded stream
    t = np.concatenate([b.columns["t_s"] for b in rec.blocks])
    u = np.concatenate([b.columns["voltage_v"] for b in rec.blocks])
    t_drive = float(t[np.flatnonzero(u != 0.0)[0]])
    slow = slow_rows(rec.blocks)
    before = slow["t_s"] <= t_drive
    outside = np.flatnonzero(before & (np.abs(slow["fluid_temperature_c"] - 60.0) > 2.0))
    last_out = float(slow["t_s"][outside[-1]])
    assert t_drive - last_out >= 60.0
    print(f"entered band {last_out:.1f} s, first drive {t_drive:.1f} s after the test start")
    s = run.summary
    assert s is not None and s.heating_time_s is not None
    assert s.heating_time_s == pytest.approx(run.t_start_s - run.t_test_s)
    assert s.heating_time_s >= 60.0
    assert s.fluid_temperature_c_min is not None and s.fluid_temperature_c_max is not None
    assert 58.0 <= s.fluid_temperature_c_min <= s.fluid_temperature_c_max <= 62.0
    assert s.film_pct_mean is not None and 0.0 < s.film_pct_mean < 100.0
    assert s.simulated_mwsd_um is not None and s.simulated_mwsd_um > 67.0  # > Hertz diameter
    assert s.ambient_rh_pct_start is not None and 30.0 < s.ambient_rh_pct_start < 60.0
    film = np.array([r.film_pct for r in rec.rows])
    temp = np.array([r.fluid_temperature_c for r in rec.rows])
    assert np.all(np.isfinite(film)) and np.all(np.abs(temp - 60.0) <= 2.0)
    assert rec.rows[0].t_s == pytest.approx(0.02, abs=1e-6)  # cycles count from motion start


def test_stuck_on_heater_trips_over_temperature_below_the_limit_plus_one(worker: Any) -> None:
    svc, rig, _rec, msgs = worker
    spec = {
        **ISO_SHORT,
        "duration_s": 900,
        "simulation": {"thermal_fault": {"kind": "heater-stuck-on", "at_s": 300}},
    }
    run = run_spec(svc, spec)
    assert (run.state, run.reason) == (RunState.TRIPPED, "over_temperature")
    reading = run.values["fluid_temperature_c"]
    assert 80.0 < reading < 81.0
    health = rig.health()
    assert health.driving is False and health.heater_on is False
    # the trip came while the coil was driven: the interlock watches every phase
    assert "running" in [s for s, _ in states(msgs)]


def test_stuck_on_heater_while_heating_trips_and_leaves_coil_undriven(worker: Any) -> None:
    svc, rig, rec, _msgs = worker
    spec = {**ISO_SHORT, "simulation": {"thermal_fault": {"kind": "heater-stuck-on"}}}
    run = run_spec(svc, spec)
    assert (run.state, run.reason) == (RunState.TRIPPED, "over_temperature")
    assert run.values["fluid_temperature_c"] < 81.0
    u = np.concatenate([b.columns["voltage_v"] for b in rec.blocks])
    assert np.all(u == 0.0) and not rig.health().heater_on


def test_failed_sensor_trips(worker: Any) -> None:
    svc, _rig, _rec, _msgs = worker
    spec = {**ISO_SHORT, "simulation": {"thermal_fault": {"kind": "sensor-open", "at_s": 30}}}
    run = run_spec(svc, spec)
    assert (run.state, run.reason) == (RunState.TRIPPED, "temperature_sensor")
    assert run.values["fluid_temperature_c"] == 1000.0
    svc.command("acknowledge", by="test").result(60)
    run = run_spec(
        svc, {**ISO_SHORT, "simulation": {"thermal_fault": {"kind": "heater-open", "at_s": 0}}}
    )
    assert (run.state, run.reason) == (RunState.TRIPPED, "heater_fault")


def test_stop_during_heating(worker: Any) -> None:
    svc, rig, rec, _msgs = worker
    svc.command("start", spec=TestSpec.model_validate(ISO_SHORT), by="test").result(60)
    wait_for(lambda: len(rec.blocks) > 20)
    assert svc.machine.state is RunState.HEATING
    assert svc.run is not None and svc.run.info().time_left_s is None
    svc.command("stop", by="test").result(60)
    assert svc.machine.state is RunState.STOPPED
    health = rig.health()
    assert not health.driving and not health.heater_on
    assert all(np.all(b.columns["voltage_v"] == 0.0) for b in rec.blocks)


def test_temperature_band_policy_trip_and_flag(worker: Any) -> None:
    svc, _rig, _rec, _msgs = worker
    fault = {"thermal_fault": {"kind": "heater-open", "at_s": 320}}
    tight = {**ISO_SHORT, "duration_s": 300, "temperature_band_c": 0.3, "temperature_settle_s": 5}
    run = run_spec(svc, {**tight, "temperature_policy": "trip", "simulation": fault})
    assert (run.state, run.reason) == (RunState.TRIPPED, "temperature_band")


def test_run_without_fluid_or_setpoint_is_as_today(worker: Any) -> None:
    svc, _rig, rec, msgs = worker
    spec = {**ISO_SHORT, "duration_s": 3, "recipe": "iso-12156-1", "recipe_condition": 0}
    del spec["fluid"], spec["fluid_temperature_c"]
    run = run_spec(svc, spec)
    assert run.state is RunState.COMPLETED
    assert [s for s, _ in states(msgs)] == ["starting", "running", "completed"]
    assert all(
        b.n_slow == 0 and np.all(np.isnan(b.columns["contact_potential_v"])) for b in rec.blocks
    )
    assert all(math.isnan(r.film_pct) and math.isnan(r.fluid_temperature_c) for r in rec.rows)
    s = run.summary
    assert s is not None and s.heating_time_s is None and s.simulated_mwsd_um is None
    report = run_conformance(run.spec, rec.rows)
    assert report is not None and report.status == "incomplete"
    temp = next(p for p in report.parameters if p.parameter == "fluid_temperature_c")
    assert temp.status == "not_measured"


def test_checklist_is_judged_and_recipe_sets_the_bath() -> None:
    spec = expand(QueueRequest(recipe="astm-d6079", fluid="ulsd"))[0]
    assert (spec.fluid, spec.fluid_temperature_c, spec.temperature_band_c) == ("ulsd", 60.0, 2.0)
    assert spec.temperature_settle_s == 60.0 and spec.temperature_policy == "flag"
    assert expand(QueueRequest(recipe="iso-12156-1"))[0].fluid == "reference-high"
    t = np.arange(1, 4501) * 1.0
    rows = [
        CycleMetrics(i, float(x), 500.0, 500.0, 0.0, 0.01, 0.3, 0.15, 1.96133, 5.0, 80.0, 60.1)
        for i, x in enumerate(t)
    ]
    ok = {"fluid_volume_ml": 2.0, "specimens_cleaned": True, "specimens_mounted": True}
    for rh, status in ((45.0, "conforming"), (20.0, "non_conforming"), (None, "incomplete")):
        s = TestSpec.model_validate({**spec.model_dump(), "checklist": {**ok, "lab_rh_pct": rh}})
        report = run_conformance(s, rows)
        assert report is not None and report.status == status, (rh, report.notes)
    dirty = TestSpec.model_validate(
        {**spec.model_dump(), "checklist": {**ok, "lab_rh_pct": 45.0, "specimens_cleaned": False}}
    )
    report = run_conformance(dirty, rows)
    assert report is not None and report.status == "non_conforming"


def test_bench_is_reproducible_and_streams_slow_rows_at_10_hz() -> None:
    def series(seed: int) -> np.ndarray:
        bench = TriboBench("ulsd", 60.0, seed=seed)
        out = [bench.advance(0.5, MotionState(False), 5000).slow for _ in range(120)]
        assert all(o["t_s"].size == 5 for o in out)
        return np.concatenate([o["fluid_temperature_c"] for o in out])

    a, b, c = series(1), series(1), series(2)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert a[-1] > a[0] + 1.0  # the heater is on


def test_fluids_cli_and_api_and_unknown_fluid_is_refused(server: Server) -> None:
    out = subprocess.run(
        [sys.executable, "-m", "server.cli", "fluids", "--json"],
        capture_output=True,
        text=True,
        check=True,
    )
    names = [f["name"] for f in json.loads(out.stdout)]
    assert {"reference-high", "reference-low", "ulsd", "ulsd-additive"} <= set(names)
    table = subprocess.run(
        [sys.executable, "-m", "server.cli", "fluids"], capture_output=True, text=True, check=True
    ).stdout
    assert all(n in table for n in names)
    with server.client(server.viewer) as v:
        api = v.get("/api/fluids").json()
    assert [f["name"] for f in api] == names and all(f["description"] for f in api)
    with server.op() as c:
        r = c.post("/api/rig/start", json={**ISO_SHORT, "fluid": "castor-oil"})
    assert r.status_code == 422 and "fluid" in r.text and "castor-oil" in r.text


def test_iso_12156_1_run_with_a_good_fluid_conforms(
    server_factory: Callable[..., Server],
) -> None:
    srv = server_factory("--speed", "max")
    spec = expand(QueueRequest(recipe="iso-12156-1", fluid="reference-high"))[0]
    with srv.op() as c:
        r = c.post("/api/rig/start", json=spec.model_dump(mode="json"))
        assert r.status_code == 200, r.text
        run_id = r.json()["run"]["run_id"]
        active = {s.value for s in ACTIVE}

        def ended() -> dict[str, Any] | None:
            got = c.get(f"/api/runs/{run_id}")
            info = got.json() if got.status_code == 200 else {}
            done = info.get("outcome") not in (None, *active)
            return info if done and info.get("conformance") else None

        info = wait_for(ended, timeout=400.0, every=1.0)
    assert info["outcome"] == "completed", info
    assert info["conformance"]["status"] == "conforming", info["conformance"]
    s = info["summary"]
    assert 58.0 <= s["fluid_temperature_c_min"] <= s["fluid_temperature_c_max"] <= 62.0
    assert s["heating_time_s"] > 60.0 and s["simulated_mwsd_um"] < 460.0
    print({k: s[k] for k in ("friction_coefficient_mean", "film_pct_mean", "simulated_mwsd_um")})
