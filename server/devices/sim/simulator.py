"""Simulated HFRR: the compiled kernel with its state, resumable block by block.

:class:`Simulation` owns the plant state, the controller and the sample counter; ``run(n)``
advances n control periods and returns the samples as columns (see ``kernel.OUT_NAMES``),
plus the sensor readings (friction, normal force) with their configured noise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from server.controllers.base import Controller
from server.devices.sim.kernel import (
    OUT_FCONTACT,
    OUT_ROWS,
    TRIP_NONE,
    TRIP_NONFINITE,
    TRIP_TRAVEL,
    run_block,
)
from server.devices.sim.plant import PP_SHARE, X_SIZE, choose_substeps, load_factor, plant_vector
from server.devices.sim.scenarios import Scenario
from server.devices.sim.sensors import SensorNoise, Sensors
from server.params import LoadSplit, PlantParams, RigParams

#: The kernel's trip codes by name ("travel": |x| beyond the limit; "non_finite": NaN state).
TRIP_REASONS = {TRIP_TRAVEL: "travel", TRIP_NONFINITE: "non_finite"}


@dataclass
class Block:
    """One block of samples: ``data[row, j]`` (kernel rows) plus sensor readings."""

    data: np.ndarray
    friction_sensor_n: np.ndarray
    normal_force_sensor_n: np.ndarray
    normal_force_n: float
    trip_code: int

    @property
    def n(self) -> int:
        return int(self.data.shape[1])

    @property
    def trip_reason(self) -> str | None:
        """Why the kernel stopped this block ("travel", "non_finite"), or None."""
        return TRIP_REASONS.get(self.trip_code) if self.trip_code != TRIP_NONE else None


class Simulation:
    """Plant + controller from rest; ``run`` is resumable and deterministic.

    ``normal_force_n`` is the set load (N); ``x_limit_m`` the kernel's hard travel guard.
    Scenario and sensor noise are off by default (the paper's model).
    """

    def __init__(
        self,
        controller: Controller,
        *,
        normal_force_n: float = 6.0,
        plant: PlantParams | None = None,
        rig: RigParams | None = None,
        x_limit_m: float = math.inf,
        split: LoadSplit | None = None,
        scenario: Scenario | None = None,
        noise: SensorNoise | None = None,
    ) -> None:
        self.plant = plant or PlantParams()
        self.rig = rig or RigParams()
        self.split = split or LoadSplit()
        self.controller = controller
        self.normal_force_n = normal_force_n
        self.scenario = scenario or Scenario()
        self.sensors = Sensors(noise)
        self.x_limit_m = x_limit_m
        self.pp = plant_vector(self.plant, self.split)
        self.xs = np.zeros(X_SIZE)
        self.k = 0
        self.scenario_t0_s = 0.0
        #: contact friction multiplier mu / LoadSplit.contact_mu_ref from a fluid model (set
        #: per block by the rig), and the largest it can reach (for the sub-step choice)
        self.contact_mu_factor = self.contact_mu_factor_max = 1.0
        self.nsub = self.nfine = 1
        self.refresh_substeps()

    def refresh_substeps(self) -> None:
        """Re-choose the RK4 sub-steps for the worst friction level the scenario reaches."""
        worst = max(1.0, self.friction_levels(self.t)[0], self._worst_load_factor())
        self.nsub = choose_substeps(self.pp, self.rig, friction_scale=worst)
        self.nfine = max(self.nsub, self.rig.fine_substeps)

    def _worst_load_factor(self) -> float:
        sc = self.scenario
        peak_mu = max(1.0, sc.initial_factor, sc.final_factor, self.contact_mu_factor_max)
        peak_fn = max(self.normal_force_n, sc.step_normal_force_n)
        return load_factor(self.pp, peak_mu * self.split.contact_scale(peak_fn))

    @property
    def t(self) -> float:
        """Simulated time of the next sample, s."""
        return self.k * self.rig.control_period_s

    def friction_levels(self, t_s: float) -> tuple[float, float, float]:
        """(lam, contact part of the bristle force, normal force N) at time ``t_s``.

        Scenario profiles run on the time since ``scenario_t0_s`` (the test start).
        """
        ts = t_s - self.scenario_t0_s
        fn = self.scenario.normal_force_n(ts, self.normal_force_n)
        level = self.split.contact_scale(fn) * self.scenario.friction_factor(ts)
        level *= self.contact_mu_factor
        lam = load_factor(self.pp, level)
        g = float(self.pp[PP_SHARE])
        return lam, (g * level / lam if lam > 0 else 0.0), fn

    def run(self, n: int) -> Block:
        """Advance ``n`` control periods (fewer if the travel guard trips)."""
        out = np.empty((OUT_ROWS, n))
        lam, share, fn = self.friction_levels(self.t)
        done, trip = run_block(
            n,
            self.k,
            self.pp,
            lam,
            share,
            self.xs,
            self.controller.cp,
            self.controller.cs,
            self.controller.es,
            self.controller.eb,
            self.nsub,
            self.nfine,
            self.rig.encoder_resolution_m,
            self.x_limit_m,
            out,
        )
        self.k += done
        data = out[:, :done]
        return Block(
            data=data,
            friction_sensor_n=self.sensors.friction(data[OUT_FCONTACT]),
            normal_force_sensor_n=self.sensors.normal_force(fn, done),
            normal_force_n=fn,
            trip_code=int(trip),
        )

    def run_for(self, duration_s: float, block: int = 1000) -> Block:
        """Run ``duration_s`` seconds in blocks (scenario levels updated per block)."""
        total = round(duration_s / self.rig.control_period_s)
        parts: list[Block] = []
        remaining = total
        while remaining > 0:
            b = self.run(min(block, remaining))
            parts.append(b)
            remaining -= b.n
            if b.trip_code != TRIP_NONE:
                break
        return concat_blocks(parts) if parts else self.run(0)


def concat_blocks(parts: list[Block]) -> Block:
    """Consecutive blocks as one (at least one block)."""
    if len(parts) == 1:
        return parts[0]
    return Block(
        data=np.concatenate([p.data for p in parts], axis=1),
        friction_sensor_n=np.concatenate([p.friction_sensor_n for p in parts]),
        normal_force_sensor_n=np.concatenate([p.normal_force_sensor_n for p in parts]),
        normal_force_n=parts[-1].normal_force_n,
        trip_code=parts[-1].trip_code,
    )
