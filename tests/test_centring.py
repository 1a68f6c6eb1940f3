"""Centre before drive, on the simulated rig behind a real server (``--speed max``).

A travel trip leaves the plate far from centre (friction holds it); the next run's centring
move brings it back before the drive and ends with the holding force relaxed (the LuGre
bristles unloaded), so the run starts within ±10 µm of centre and converges as fast as a run
from rest (the simulated convergence times are compared, not wall time).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import pytest

from server.devices.sim.centring import (
    RELAXED_V,
    Centring,
    centring_controller,
    holding_voltage_v,
    run_centring,
)
from server.devices.sim.plant import X_Z
from server.devices.sim.simulator import Simulation
from server.params import PlantParams
from tests.conftest import UNSTABLE_PR_RUN, Emulator, Server, start_server, wait_for

DAC_50_200 = {"controller": "dac", "frequency_hz": 50, "amplitude_um": 200, "ramp_s": 0.3}
TERMINAL = {"completed", "stopped", "aborted", "tripped", "failed"}


@pytest.fixture(scope="module")
def srv(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    s = start_server(tmp_path_factory.mktemp("centring"), "--speed", "max")
    yield s
    s.stop()


def ended_run(run: dict[str, Any]) -> dict[str, Any] | None:
    """The run's record once its end is stored (summary and a terminal outcome), else None."""
    return run if run.get("summary") and run.get("outcome") in TERMINAL else None


def run_to_end(s: Server, spec: dict[str, Any]) -> dict[str, Any]:
    """Start ``spec``, wait for its end; the run's record (spec, summary, events)."""
    with s.op() as c:
        r = c.post("/api/rig/start", json=spec)
        assert r.status_code == 200, r.text
        run_id = r.json()["run"]["run_id"]
        wait_for(lambda: c.get("/api/rig").json()["state"]["state"] in TERMINAL, timeout=120)
        wait_for(lambda: c.get(f"/api/runs/{run_id}").status_code == 200)
        run: dict[str, Any] = wait_for(lambda: ended_run(c.get(f"/api/runs/{run_id}").json()))
        cycles = c.get(f"/api/runs/{run_id}/cycles").json()["columns"]
    run["cycles"] = cycles
    return run


def trip_off_centre(s: Server, **over: Any) -> None:
    """A travel trip (acknowledged): the plate rests far off centre."""
    tripped = run_to_end(s, {**UNSTABLE_PR_RUN, **over})
    trips = [e for e in tripped["events"] if e["type"] == "trip"]
    assert trips and trips[0]["reason"] == "travel", tripped["events"]
    with s.op() as c:
        assert c.post("/api/rig/acknowledge").json()["state"]["state"] == "idle"


def centring_event(run: dict[str, Any]) -> dict[str, float]:
    events = [e for e in run["events"] if e["type"] == "centring"]
    assert len(events) == 1, run["events"]
    values: dict[str, float] = events[0]["values"]
    return values


def test_after_a_travel_trip_the_next_run_starts_centred_and_converges_as_from_rest(
    srv: Server,
) -> None:
    rest = run_to_end(srv, {**DAC_50_200, "duration_s": 3.0})
    first = centring_event(rest)
    assert first["duration_s"] == 0.0 and first["centred"] == 1.0  # at rest on centre: no move
    t_rest = rest["summary"]["t_converge_s"]
    assert t_rest is not None

    trip_off_centre(srv)

    after = run_to_end(srv, {**DAC_50_200, "duration_s": 3.0})
    move = centring_event(after)
    # the trip left the plate far off centre; the move brought it within the ±5 µm band with
    # the holding voltage relaxed (at least one relaxation burst)
    assert abs(move["start_offset_um"]) > 100
    assert move["centred"] == 1.0 and abs(move["offset_um"]) <= 5.0
    assert abs(move["holding_v"]) <= RELAXED_V and move["relax_bursts"] >= 1
    assert 0 < move["duration_s"] < 2.0
    # the drive starts within ±10 µm of centre: the first cycle's mean position
    first_offset_um = after["cycles"]["offset_um"][0]
    assert abs(first_offset_um) <= 10.0, first_offset_um
    t_after = after["summary"]["t_converge_s"]
    assert t_after is not None
    # as fast as from rest: the convergence time is the end of the first cycle of the final
    # ±1 % stretch, so it moves in whole cycles; one cycle period (20 ms at 50 Hz) is the
    # resolution of the figure, not a slack on the dynamics
    assert t_after <= t_rest + 1.0 / DAC_50_200["frequency_hz"] + 1e-9, (t_after, t_rest)
    print(
        f"centring: start {move['start_offset_um']} um -> {move['offset_um']} um in "
        f"{move['duration_s']} s ({move['relax_bursts']:.0f} relaxation bursts, holding "
        f"{move['holding_v']} V); t_converge after trip {t_after} s, from rest {t_rest} s; "
        f"first cycle offset {first_offset_um:.1f} um, "
        f"from rest {rest['cycles']['offset_um'][0]:.1f} um"
    )


@pytest.mark.parametrize("x0_um", [482.0, -300.0, 950.0])
def test_centring_move_reaches_the_band_from_off_centre(x0_um: float) -> None:
    """The move alone, on the compiled kernel at 6 N: in the band well before the timeout."""
    period = 1e-4
    sim = Simulation(centring_controller(period, 42.0), normal_force_n=6.0)
    sim.xs[0] = x0_um * 1e-6
    move = Centring(period, sim.xs[0])
    block = run_centring(sim, move, 30_000)
    res = move.result()
    assert res.centred and abs(res.offset_m) <= 5e-6
    assert abs(res.holding_v) <= RELAXED_V
    # relaxed: what the bristles still hold springs the plate back by less than the band
    z_m = sim.xs[X_Z]
    assert abs(z_m) * PlantParams().sigma0 / (PlantParams().sigma0 + PlantParams().k) <= 5e-6
    assert block.n == move.n and res.duration_s < 0.5
    assert np.max(np.abs(block.data[1])) <= abs(x0_um) * 1e-6 + 1e-6  # no overshoot past start


def test_without_relaxation_the_held_force_springs_the_plate_back() -> None:
    """The cause the relaxation removes: band reached, bursts off, the PI holds the plate
    with the bristles loaded; switching the coil off then moves it by about Ks u_h / (R
    (sigma0 + k)), far beyond the band (the drive started there began ~120 µm off centre)."""
    period = 1e-4
    plant = PlantParams()
    sim = Simulation(centring_controller(period, 42.0), normal_force_n=6.0)
    sim.xs[0] = -690e-6
    move = Centring(period, sim.xs[0], relaxed_v=float("inf"))  # band only, no burst
    run_centring(sim, move, 30_000)
    assert move.centred and move.bursts == 0
    u_h = holding_voltage_v(sim.controller)
    spring_back_m = plant.Ks * u_h / plant.R / (plant.sigma0 + plant.k)
    assert abs(spring_back_m) > 20 * 5e-6
    sim.controller.stop_drive()
    sim.run(2000)
    moved_m = sim.xs[0] - move.result().offset_m
    # elastic to first order; on the way back the bristles also slip (dz/dx = 1 + sigma0 z / S
    # > 1), so the plate moves somewhat less than the elastic figure
    assert -spring_back_m * moved_m > 0 and 0.75 < moved_m / -spring_back_m <= 1.0


def test_over_the_dsp_emulator_the_run_records_the_centring_move(
    emulated_server: Callable[..., tuple[Emulator, Server]],
) -> None:
    """``hfrr serve --rig serial`` on the emulator (a real pty): after a travel trip the DSP
    centres the plate before the drive and the run records the move as on the simulated rig."""
    emu, srv = emulated_server()
    trip_off_centre(srv)
    after = run_to_end(srv, {**DAC_50_200, "duration_s": 1.5})
    move = centring_event(after)
    assert abs(move["start_offset_um"]) > 100
    assert move["centred"] == 1.0 and abs(move["offset_um"]) <= 5.0
    assert abs(move["holding_v"]) <= RELAXED_V and 0 < move["duration_s"] < 2.0
    first_offset_um = after["cycles"]["offset_um"][0]
    assert abs(first_offset_um) <= 10.0, first_offset_um
    assert after["summary"]["t_converge_s"] is not None
    assert "CENTRED" in emu.text()
    t_conv = after["summary"]["t_converge_s"]
    print(
        f"emulator run: centring {move}, first cycle offset {first_offset_um:.1f} um, "
        f"t_converge {t_conv} s"
    )
