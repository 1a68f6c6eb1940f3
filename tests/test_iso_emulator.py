"""The ISO 12156-1 recipe through two real servers: the simulated rig, and the serial driver
over a pseudo-terminal to ``hfrr dsp-emulator`` with the same fluid and seed.

Both runs are queued with the same request (recipe, fluid, checklist, overrides) and judged
by the same code; they must reach the same conformance, item by item, the same fluid
temperature series from motion start within the sensor's noise, and the same heating time
within the host's block granularity. This test shortens the test phase (``duration_s``
override) so it fits the default suite: a whole 4500 s run takes minutes over the emulator
here; ``bench/iso_emulator.py`` runs the full-length comparison with the same helpers.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest

from server.devices.sim.thermal import ThermalParams
from server.devices.sim.tribology import AmbientParams
from tests.conftest import Emulator, Server, wait_for

pytestmark = pytest.mark.timeout(400)

FLUID = "reference-high"
SEED = 3
#: ISO 12156-1 load (200 g): the emulator's dead weight, which sets the contact pressure.
NORMAL_FORCE_N = "1.96133"
#: 50 Hz at 10 kHz / 10 = 20 samples a cycle: the cycle analyzer's 4-harmonic fit needs >= 9.
DECIMATION = 10
#: The bath sensor's noise (docs/model.md), °C: the bound on the two series' difference.
SENSOR_NOISE_C = ThermalParams().sensor_noise_c
#: Motion starts at the first host block after the settle time; blocks differ between the
#: two rigs (a poll of the simulated rig, decimated pages from the DSP) and START_MOTION
#: travels the link, so the motion start (and heating time) may differ by a few slow rows.
HEATING_TOLERANCE_S = 0.5
ACTIVE_QUEUE = {"queued", "awaiting_operator", "confirmed", "running"}


def iso_request(duration_s: float | None = None) -> dict[str, Any]:
    """The queue request of both runs. The operator's checklist is given (the serial server
    has no simulated bench to fill it in); the link timeout is raised from 0.5 s because at
    ``--speed max`` on a loaded 2-core machine a process can stall that long (it is a run
    limit, not a conformance item)."""
    overrides: dict[str, Any] = {
        "simulation": {"seed": SEED},
        "limits": {"link_timeout_s": 5.0},
    }
    if duration_s is not None:
        overrides["duration_s"] = duration_s
    return {
        "recipe": "iso-12156-1",
        "fluid": FLUID,
        "sample_label": "iso-emulator",
        "checklist": {
            "fluid_volume_ml": ThermalParams().fluid_volume_ml,
            "specimens_cleaned": True,
            "specimens_mounted": True,
            "lab_rh_pct": AmbientParams().rh_pct,
        },
        "overrides": overrides,
    }


def emulator_args(speed: str = "max") -> list[str]:
    """``hfrr dsp-emulator`` options for the same bench as the simulated rig's."""
    bench = ["--fluid", FLUID, "--sim-seed", str(SEED), "--normal-force-n", NORMAL_FORCE_N]
    return ["--speed", speed, *bench]


@dataclass
class IsoRun:
    """One run's record from ``GET /api/runs/{id}``, its slow series (``/slow``) and the
    wall time from queueing to the stored end, s."""

    info: dict[str, Any]
    slow: dict[str, np.ndarray]
    wall_s: float

    @property
    def items(self) -> dict[str, str]:
        return {p["parameter"]: p["status"] for p in self.info["conformance"]["parameters"]}


def run_iso(srv: Server, request: dict[str, Any], timeout_s: float = 3600.0) -> IsoRun:
    """Queue ``request``, confirm it if the queue waits for the operator, wait for the run's
    stored end with its conformance; the run and its slow series."""
    t0 = time.monotonic()
    with srv.op() as c:
        r = c.post("/api/queue", json=request)
        assert r.status_code == 200, r.text
        item_id = r.json()["added"][0]["id"]

        def finished() -> dict[str, Any] | None:
            q = c.get("/api/queue").json()
            item = next(i for i in q["items"] if i["id"] == item_id)
            if item["status"] == "awaiting_operator":
                assert c.post(f"/api/queue/{item_id}/confirm").status_code == 200
            return item if item["status"] not in ACTIVE_QUEUE else None

        item = wait_for(finished, timeout=timeout_s, every=0.5)
        run_id = item["run_id"]

        def stored() -> dict[str, Any] | None:
            got = c.get(f"/api/runs/{run_id}")
            info: dict[str, Any] = got.json() if got.status_code == 200 else {}
            return info if info.get("conformance") and not info.get("live") else None

        info = wait_for(stored, timeout=60.0, every=0.2)
        wall = time.monotonic() - t0
        r = c.get(f"/api/runs/{run_id}/slow")
        assert r.status_code == 200, r.text
    slow = {k: np.array(v, dtype=float) for k, v in r.json()["columns"].items()}
    return IsoRun(info, slow, wall)


@dataclass
class Comparison:
    """The emulator run against the simulated rig's: temperatures on the rows both have
    (same 10 Hz grid since the first row) from the later of the two motion starts."""

    rows: int
    max_dt_c: float
    heating_dt_s: float

    @property
    def line(self) -> str:
        return (
            f"{self.rows} slow rows from motion start, max |dT| = {self.max_dt_c:.3g} °C "
            f"(sensor noise {SENSOR_NOISE_C} °C), heating time differs by "
            f"{self.heating_dt_s:+.2f} s"
        )


def _grid(slow: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """(row index on the 10 Hz grid since the first row, mask of the rows on that grid);
    the DSP adds one row off the grid at the START_MOTION tick."""
    since = (slow["t_s"] - slow["t_s"][0]) * 10.0
    on = np.abs(since - np.rint(since)) < 1e-3
    return np.rint(since).astype(int), on


def compare(sim: IsoRun, emu: IsoRun) -> Comparison:
    """Temperatures of both runs on their common rows from motion start (``t_s`` >= 0 in
    both: the slow series' ``t_s`` counts from motion start)."""
    (s_idx, s_on), (e_idx, e_on) = _grid(sim.slow), _grid(emu.slow)
    s_ok = s_on & (sim.slow["t_s"] >= 0)
    e_ok = e_on & (emu.slow["t_s"] >= 0)
    _, si, ei = np.intersect1d(s_idx[s_ok], e_idx[e_ok], return_indices=True)
    s_temp = sim.slow["fluid_temperature_c"][s_ok][si]
    e_temp = emu.slow["fluid_temperature_c"][e_ok][ei]
    heating = emu.info["summary"]["heating_time_s"] - sim.info["summary"]["heating_time_s"]
    return Comparison(int(si.size), float(np.max(np.abs(e_temp - s_temp))), float(heating))


def run_both(
    sim_srv: Server, emu_srv: Server, duration_s: float | None
) -> tuple[IsoRun, IsoRun, Comparison]:
    request = iso_request(duration_s)
    sim = run_iso(sim_srv, request)
    emu = run_iso(emu_srv, request)
    return sim, emu, compare(sim, emu)


def test_iso_run_over_the_emulator_equals_the_simulated_rig(
    emulators: Callable[..., Emulator], server_factory: Callable[..., Server]
) -> None:
    """ISO 12156-1 with 60 s of motion (after the full heating and 60 s settle phase)."""
    duration_s = 60.0
    sim_srv = server_factory("--speed", "max")
    emu = emulators(*emulator_args())
    emu_srv = server_factory(
        "--rig", "serial", "--port-url", emu.path, env={"HFRR_SERIAL_DECIMATION": str(DECIMATION)}
    )
    sim, over, cmp = run_both(sim_srv, emu_srv, duration_s)
    print(f"ISO over the emulator vs the simulated rig: {cmp.line}; wall {over.wall_s:.1f} s")
    assert f"decimation={DECIMATION}" in emu.text()
    for run in (sim, over):
        assert run.info["outcome"] == "completed", run.info
        assert run.info["elapsed_s"] == pytest.approx(duration_s, abs=0.01)
    assert over.info["rig_id"] and over.info["summary"]["samples"] < sim.info["summary"]["samples"]
    # the same verdict, item by item: all in band except the shortened duration
    assert over.info["conformance"]["status"] == sim.info["conformance"]["status"]
    assert over.info["conformance"]["conforming"] is sim.info["conformance"]["conforming"]
    assert over.items == sim.items
    assert sim.items["amplitude_um"] == sim.items["fluid_temperature_c"] == "in_band"
    assert sim.items["frequency_hz"] == sim.items["fluid_volume_ml"] == "in_band"
    assert sim.info["conformance"]["completed"] is False  # 60 s of the planned 4500 s
    assert over.info["conformance"]["duration_observed_s"] == pytest.approx(
        sim.info["conformance"]["duration_observed_s"], abs=0.05
    )
    # the bath: the same series within the sensor noise, the same heating time
    # (a page lost on the pty of a loaded machine takes its slow rows with it: at most 15)
    assert cmp.rows >= 10 * duration_s - 15
    assert cmp.max_dt_c < SENSOR_NOISE_C
    assert abs(cmp.heating_dt_s) <= HEATING_TOLERANCE_S
    assert over.info["summary"]["heating_time_s"] > 60.0
    # min/max are not compared: the two windows are shifted by those few rows, and one noisy
    # extreme row in or out moves them by more than the noise; the mean is 600 rows
    assert over.info["summary"]["fluid_temperature_c_mean"] == pytest.approx(
        sim.info["summary"]["fluid_temperature_c_mean"], abs=SENSOR_NOISE_C / 5
    )
