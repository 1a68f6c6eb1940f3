"""The test bench around the contact: heated bath, lab air and (with a fluid) the contact.

:class:`TriboBench` composes :class:`~server.devices.sim.thermal.HeatedBath` (plant + heater
PI loop at 10 Hz), :class:`AmbientDrift` (lab air temperature and RH, seeded slow drift) and,
when a fluid is named, :class:`~server.devices.sim.contact.ContactModel` (friction, film,
wear). One call per block of fast samples (never per 10 kHz sample)::

    step = bench.advance(dt_s, MotionState(...), n_samples)

returns the slow rows (``server.devices.rig.SLOW_COLUMNS``, one per full 0.1 s period of the
bench clock) that fell due in the step, the contact friction coefficient over the step, and
the contact potential of each of the block's ``n_samples`` fast samples. The simulated rig
and the DSP emulator both call it, so the two paths give the same temperature series.
The film's sample states are compiled (:mod:`server.devices.sim.film_kernel`); parameters
and sources: ``docs/model.md`` ("Bath temperature", "Contact, film and wear", "Lab air").
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from server.devices.sim.contact import ContactModel, ContactParams, ContactState
from server.devices.sim.thermal import (
    HeatedBath,
    HeaterLoop,
    ThermalFault,
    ThermalParams,
    ThermalPlant,
)
from server.fluids import Fluid, get_fluid

#: Slow channel period, s (10 Hz: the heater loop's rate; the bath's fastest time constant
#: is the sensor's 2 s).
SLOW_PERIOD_S = 0.1
#: Seed offsets of the bench's independent random streams.
_SEED_BATH, _SEED_CONTACT, _SEED_AMBIENT = 0, 1, 2


class AmbientParams(BaseModel):
    """Lab air around the rig: mean values, slow drift (Ornstein-Uhlenbeck) and reading noise."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    temperature_c: float = Field(22.0, ge=-10, le=50, description="mean lab temperature, °C")
    rh_pct: float = Field(45.0, ge=0, le=100, description="mean lab relative humidity, %")
    temperature_drift_c: float = Field(0.3, ge=0, le=10, description="drift 1 sd, °C")
    rh_drift_pct: float = Field(2.0, ge=0, le=30, description="drift 1 sd, %RH")
    drift_tau_s: float = Field(900.0, gt=0, description="drift correlation time, s")
    temperature_noise_c: float = Field(0.02, ge=0, le=1, description="reading noise 1 sd, °C")
    rh_noise_pct: float = Field(0.1, ge=0, le=5, description="reading noise 1 sd, %RH")


@dataclass(frozen=True, slots=True)
class AmbientReading:
    """True lab air and the readings of its sensors (°C, %RH)."""

    temperature_c: float
    rh_pct: float
    temperature_reading_c: float
    rh_reading_pct: float


class AmbientDrift:
    """Seeded lab air: each quantity = mean + an Ornstein-Uhlenbeck drift (exact update per
    step), read with Gaussian noise; starts at a draw from the drift's stationary law.

    The normal draws come from the generator in batches, used in the order single draws
    would be (the values are the same), with plain floats per step."""

    def __init__(self, params: AmbientParams | None = None, seed: int = 0) -> None:
        self.params = params or AmbientParams()
        self._rng = np.random.default_rng(seed)
        self._normals: list[float] = []
        p = self.params
        z0, z1 = self._draw2()
        self._drift = (z0 * p.temperature_drift_c, z1 * p.rh_drift_pct)
        self._decay: dict[float, tuple[float, float]] = {}
        self.reading = self._read()

    def _draw2(self) -> tuple[float, float]:
        if len(self._normals) < 2:
            self._normals = self._rng.standard_normal(1024).tolist()
            self._normals.reverse()
        pop = self._normals.pop
        return pop(), pop()

    def _read(self) -> AmbientReading:
        p = self.params
        t = p.temperature_c + self._drift[0]
        rh = min(max(p.rh_pct + self._drift[1], 0.0), 100.0)
        z0, z1 = self._draw2()
        noise_t, noise_rh = z0 * p.temperature_noise_c, z1 * p.rh_noise_pct
        return AmbientReading(t, rh, t + noise_t, min(max(rh + noise_rh, 0), 100))

    def advance(self, dt_s: float) -> AmbientReading:
        """Advance ``dt_s`` seconds; the new state and readings."""
        d = self._decay.get(dt_s)
        if d is None:
            a = math.exp(-dt_s / self.params.drift_tau_s)
            d = (a, math.sqrt(1.0 - a * a))
            self._decay[dt_s] = d
        a, b = d
        p = self.params
        z0, z1 = self._draw2()
        self._drift = (
            a * self._drift[0] + b * p.temperature_drift_c * z0,
            a * self._drift[1] + b * p.rh_drift_pct * z1,
        )
        self.reading = self._read()
        return self.reading


@dataclass(frozen=True, slots=True)
class MotionState:
    """What the contact sees over a step: drive on/off, stroke amplitude (peak, m),
    frequency (Hz) and normal force (N)."""

    driving: bool
    amplitude_m: float = 0.0
    frequency_hz: float = 50.0
    normal_force_n: float = 0.0

    def sliding_m(self, dt_s: float) -> float:
        """Sliding distance over ``dt_s``: two strokes of 2 A per cycle, m."""
        if not self.driving:
            return 0.0
        return 4.0 * abs(self.amplitude_m) * self.frequency_hz * dt_s


@dataclass(frozen=True, slots=True)
class BenchStep:
    """One :meth:`TriboBench.advance`: slow rows (SLOW_COLUMNS, possibly zero rows), the
    contact friction coefficient over the step (None without a fluid), the per-sample contact
    potential (V; NaN without a fluid) and the contact state (None without a fluid)."""

    slow: dict[str, np.ndarray]
    contact_mu: float | None
    contact_potential_v: np.ndarray
    contact: ContactState | None


class TriboBench:
    """Bath + heater loop + lab air + optional fluid contact of one test; resumable.

    ``fluid``: a :class:`Fluid`, its library name, or None (no contact model: the lumped
    plant's friction, no contact channel). ``setpoint_c``: bath setpoint, °C, None = heater
    off. ``fault``: a heater/sensor fault, ``at_s`` from the bench start. ``t0_s``: rig time
    of the bench start (the slow rows' clock).
    """

    def __init__(
        self,
        fluid: Fluid | str | None,
        setpoint_c: float | None,
        seed: int = 0,
        fault: ThermalFault | None = None,
        *,
        t0_s: float = 0.0,
        thermal: ThermalParams | None = None,
        ambient: AmbientParams | None = None,
        contact: ContactParams | None = None,
    ) -> None:
        self.fluid = get_fluid(fluid) if isinstance(fluid, str) else fluid
        self.ambient = AmbientDrift(ambient, seed=seed * 3 + _SEED_AMBIENT)
        plant = ThermalPlant(
            thermal,
            start_c=self.ambient.reading.temperature_c,
            seed=seed * 3 + _SEED_BATH,
            fault=fault,
        )
        self.bath = HeatedBath(plant, HeaterLoop(setpoint_c), period_s=SLOW_PERIOD_S)
        self.contact = (
            None
            if self.fluid is None
            else ContactModel(self.fluid, seed=seed * 3 + _SEED_CONTACT, params=contact)
        )
        self.t0_s = t0_s
        self.periods = 0
        self._carry_s = 0.0

    @property
    def setpoint_c(self) -> float | None:
        return self.bath.loop.setpoint_c

    def heater_off(self) -> None:
        """Switch the heater off: the loop's setpoint to None (duty 0 from the next period)
        and the heater's supply cut (a safety contactor), so a stuck relay is off too."""
        self.bath.loop.setpoint_c = None
        self.bath.loop.reset()
        if self.bath.plant.fault.kind in ("heater-stuck-on",):
            self.bath.plant.fault = ThermalFault()

    @property
    def heater_on(self) -> bool:
        """The heater loop has a setpoint (or a stuck-on fault powers it)."""
        plant = self.bath.plant
        stuck = plant.fault.kind == "heater-stuck-on" and plant.t_s >= plant.fault.at_s
        return self.bath.loop.setpoint_c is not None or stuck

    def wear_scar_um(self) -> dict[str, float] | None:
        """The ball's predicted scar now (µm), or None without a fluid."""
        if self.contact is None:
            return None
        st = self.contact.state
        return {"mwsd_um": st.mwsd_m * 1e6, "x_um": st.scar_x_m * 1e6, "y_um": st.scar_y_m * 1e6}

    def advance(self, dt_s: float, motion: MotionState, n_samples: int = 0) -> BenchStep:
        """Advance ``dt_s`` seconds (a block of ``n_samples`` fast samples); see the module
        docstring. The contact model sees the true fluid temperature at the step's start."""
        step, samples_open = self.advance_contact(dt_s, motion, n_samples)
        return replace(step, contact_potential_v=self.contact_potential_v(samples_open, n_samples))

    def advance_contact(
        self, dt_s: float, motion: MotionState, n_samples: int = 0
    ) -> tuple[BenchStep, np.ndarray | None]:
        """:meth:`advance` without the contact potential (an empty array in the step): the
        step and the contact's state at each sample (True = open; None without a fluid),
        from which :meth:`contact_potential_v` makes the potential. The potential is the
        contact's next random draws, so it must be made before the next step."""
        if dt_s < 0:
            raise ValueError(f"dt_s must be >= 0, got {dt_s}")
        fluid_c = self.bath.plant.fluid_c
        slow = self._slow(dt_s)
        none = np.zeros(0)
        if self.contact is None:
            return BenchStep(slow, None, none, None), None
        if motion.normal_force_n <= 0.0:  # the ball is lifted: no contact, electrically open
            state = self.contact.state
            return BenchStep(slow, state.mu, none, state), np.ones(n_samples, dtype=bool)
        state, samples_open = self.contact.step_samples(
            dt_s, motion.sliding_m(dt_s), fluid_c, motion.normal_force_n, n_samples
        )
        if not motion.driving:
            samples_open = np.zeros(n_samples, dtype=bool)  # at rest: metal contact
        return BenchStep(slow, state.mu, none, state), samples_open

    def contact_potential_v(self, samples_open: np.ndarray | None, n_samples: int) -> np.ndarray:
        """The contact potential of a step's ``n_samples`` samples (V; NaN without a fluid)
        from :meth:`advance_contact`'s sample states."""
        if self.contact is None or samples_open is None:
            return np.full(n_samples, np.nan)
        return self.contact.contact_potential_v(samples_open)

    def _slow(self, dt_s: float) -> dict[str, np.ndarray]:
        self._carry_s += dt_s
        n = max(0, math.floor(self._carry_s / SLOW_PERIOD_S + 1e-9))
        self._carry_s -= n * SLOW_PERIOD_S
        rows = np.empty((5, n))
        for j in range(n):
            air = self.ambient.advance(SLOW_PERIOD_S)
            r = self.bath.advance(SLOW_PERIOD_S, air.temperature_c)
            self.periods += 1
            rows[0, j] = self.t0_s + self.periods * SLOW_PERIOD_S
            rows[1, j] = r.sensor_c
            rows[2, j] = r.duty_command
            rows[3, j] = air.temperature_reading_c
            rows[4, j] = air.rh_reading_pct
        names = ("t_s", "fluid_temperature_c", "heater_duty", "ambient_temperature_c")
        return {**dict(zip(names, rows[:4], strict=True)), "ambient_rh_pct": rows[4]}
