"""Ball-on-disc contact driven by a fluid: friction, film and wear of the ball over a test.

Per window (a cycle, or a slice of at most ``ContactParams.max_window_s`` of a longer step),
with phi the window's open share drawn from the film telegraph (``film.py``) at mean theta::

    mu    = mu_metal (1 - phi) + mu_film phi
    dV    = k_factor (k_metal (1 - phi) + k_film phi) F ds / H          Archard, ball hardness H
    d     = scar_diameter(V),  r = sqrt(a_H^2 + (d/2)^2),  p = F / (pi r^2)     (wear.py)
    th*   = film_max g(s) / (1 + (p / p_c(T))^n),   p_c(T) = p_c,ref exp(-beta (T - T_ref))
    theta <- theta + (th* - theta) (1 - exp(-dt / film_tau_s))

The telegraph runs at the theta of the call's start for the whole call, so a caller's steps
should stay well below the film time constants (<= 1 s against >= 2 s). ``k_factor`` is one
log-normal draw per model (per ball): the repeat-test scatter of wear coefficients.
Parameters and sources: docs/model.md ("Contact, film and wear").
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field

from server.devices.sim.film import TelegraphFilm
from server.devices.sim.wear import HV_TO_PA, Hertz, contact_radius, hertz, scar_diameter
from server.fluids import Fluid

#: Normal force of the standard test, N (200 g at g = 9.80665 m/s^2).
STANDARD_LOAD_N = 0.2 * 9.80665


class ContactParams(BaseModel):
    """Specimens and model constants shared by every fluid (docs/model.md)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    ball_radius_m: float = Field(3e-3, gt=0, description="6.00 mm ball")
    modulus_pa: float = Field(210e9, gt=0, description="E of AISI 52100 (ball and disc)")
    poisson: float = Field(0.3, ge=0, lt=0.5)
    ball_hardness_hv: float = Field(750.0, gt=0, description="58-66 HRC = 650-850 HV")
    film_pressure_exponent: float = Field(2.0, gt=0, le=10, description="n of th*(p)")
    film_correlation_s: float = Field(2e-3, gt=0, le=1, description="telegraph tau, s")
    scar_aspect: float = Field(1.08, ge=1, le=2, description="x / y of the scar")
    wear_scatter: float = Field(0.3, ge=0, le=2, description="log sd of k between balls")
    max_window_s: float = Field(0.1, gt=0, le=1, description="longest internal window, s")
    applied_potential_v: float = Field(0.015, gt=0, le=1, description="across an open contact")
    potential_noise_v: float = Field(3e-4, ge=0, le=0.1, description="1 sd, V")

    @property
    def hardness_pa(self) -> float:
        """Ball hardness, Pa."""
        return self.ball_hardness_hv * HV_TO_PA


@dataclass(frozen=True, slots=True)
class ContactState:
    """The contact after a step: means over the step (mu, film_fraction), the rest at its end.

    ``film_fraction`` is the share of the step's time the contact was open (0-1); ``film_mean``
    the process mean theta; scars in m (x along the stroke, y across); pressure the mean
    contact pressure F / (pi r^2) in Pa.
    """

    t_s: float
    sliding_distance_m: float
    mu: float
    film_fraction: float
    film_mean: float
    scar_x_m: float
    scar_y_m: float
    pressure_pa: float
    wear_volume_m3: float

    @property
    def mwsd_m(self) -> float:
        """Mean wear scar diameter (x + y) / 2, m."""
        return 0.5 * (self.scar_x_m + self.scar_y_m)


@dataclass(frozen=True, slots=True)
class ContactSeries:
    """Per-window values of a :meth:`ContactModel.cycles` call (arrays of equal length)."""

    t_s: NDArray[np.float64]
    mu: NDArray[np.float64]
    film_fraction: NDArray[np.float64]
    scar_x_m: NDArray[np.float64]
    scar_y_m: NDArray[np.float64]
    pressure_pa: NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class _Windows:
    """Per-window friction, film share, scar diameter (m) and pressure (Pa), and the contact
    state at the requested sample instants (True = open)."""

    samples_open: NDArray[np.bool_]
    mu: NDArray[np.float64]
    phi: NDArray[np.float64]
    scar_m: NDArray[np.float64]
    pressure_pa: NDArray[np.float64]


class ContactModel:
    """The contact of one test with one fluid and one (seeded) ball; resumable."""

    def __init__(self, fluid: Fluid, seed: int = 0, params: ContactParams | None = None) -> None:
        self.fluid = fluid
        self.params = params or ContactParams()
        self.rng = np.random.default_rng(seed)
        self.k_factor = float(math.exp(self.params.wear_scatter * self.rng.standard_normal()))
        self.film = TelegraphFilm(self.rng, self.params.film_correlation_s)
        self.t_s = 0.0
        self.sliding_m = 0.0
        self.volume_m3 = 0.0
        self.theta = 0.0
        self._hertz: dict[float, Hertz] = {}
        self._last = self._state(0.0, 0.0, STANDARD_LOAD_N, 0.0)

    def hertz(self, normal_force_n: float) -> Hertz:
        """Hertz contact of the new ball at ``normal_force_n`` (cached per load)."""
        h = self._hertz.get(normal_force_n)
        if h is None:
            p = self.params
            h = hertz(normal_force_n, p.ball_radius_m, p.modulus_pa, p.poisson)
            self._hertz[normal_force_n] = h
        return h

    def film_strength_pa(self, temperature_c: float) -> float:
        """p_c(T): the contact pressure at which the film is half formed (n-th power law), Pa."""
        f = self.fluid
        dt = temperature_c - f.reference_temperature_c
        return f.film_strength_mpa * 1e6 * math.exp(-f.film_temperature_coeff_per_k * dt)

    def film_target(self, pressure_pa: float, temperature_c: float, sliding_m: float) -> float:
        """th*: the open share the film tends to at this pressure, temperature and distance."""
        return float(
            self._film_target(np.asarray([pressure_pa]), temperature_c, np.asarray([sliding_m]))[0]
        )

    def _film_target(
        self, p: NDArray[np.float64], temperature_c: float, s: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        f = self.fluid
        g = 1.0 - f.breakdown_fraction * (1.0 - np.exp(-s / f.breakdown_distance_m))
        ratio = p / self.film_strength_pa(temperature_c)
        return np.asarray(f.film_max * g / (1.0 + ratio**self.params.film_pressure_exponent))

    def _scar_xy(self, d: float) -> tuple[float, float]:
        q = self.params.scar_aspect
        return 2.0 * q * d / (1.0 + q), 2.0 * d / (1.0 + q)

    def _state(self, mu: float, phi: float, normal_force_n: float, d: float) -> ContactState:
        r = math.hypot(self.hertz(normal_force_n).a_m, d / 2.0)
        x, y = self._scar_xy(d)
        p = normal_force_n / (math.pi * r * r) if r > 0 else 0.0
        return ContactState(self.t_s, self.sliding_m, mu, phi, self.theta, x, y, p, self.volume_m3)

    @property
    def state(self) -> ContactState:
        """The state after the last step."""
        return self._last

    def _advance(
        self,
        n: int,
        window_s: float,
        ds_m: float,
        temperature_c: float,
        normal_force_n: float,
        n_samples: int = 0,
    ) -> _Windows:
        """Advance ``n`` windows of ``window_s`` seconds, each sliding ``ds_m`` metres."""
        f = self.fluid
        p = self.params
        phi, samples = self.film.run(n * window_s, self.theta, n, n_samples)
        k = self.k_factor * (f.k_metal * (1.0 - phi) + f.k_film * phi)
        vol = self.volume_m3 + np.cumsum(k) * (normal_force_n * ds_m / p.hardness_pa)
        d = scar_diameter(vol, p.ball_radius_m)
        r = contact_radius(d, self.hertz(normal_force_n).a_m)
        pressure = normal_force_n / (math.pi * r * r)
        s = self.sliding_m + ds_m * np.arange(1, n + 1, dtype=np.float64)
        target = self._film_target(pressure, temperature_c, s)
        theta = _relax(target, self.theta, math.exp(-window_s / f.film_tau_s))
        self.t_s += n * window_s
        self.sliding_m = float(s[-1])
        self.volume_m3 = float(vol[-1])
        self.theta = float(theta[-1])
        mu = f.mu_metal * (1.0 - phi) + f.mu_film * phi
        return _Windows(samples, mu, phi, np.asarray(d), np.asarray(pressure))

    def step(
        self, dt_s: float, sliding_distance_m: float, temperature_c: float, normal_force_n: float
    ) -> ContactState:
        """Advance ``dt_s`` seconds over which the disc slid ``sliding_distance_m`` metres,
        with the fluid at ``temperature_c`` and the load ``normal_force_n``."""
        state, _ = self.step_samples(dt_s, sliding_distance_m, temperature_c, normal_force_n, 0)
        return state

    def step_samples(
        self,
        dt_s: float,
        sliding_distance_m: float,
        temperature_c: float,
        normal_force_n: float,
        n_samples: int,
    ) -> tuple[ContactState, NDArray[np.bool_]]:
        """:meth:`step`, plus the contact state at ``n_samples`` equally spaced instants of the
        step (True = open): the samples from which the rig derives film % per cycle."""
        if dt_s < 0 or sliding_distance_m < 0 or normal_force_n < 0:
            raise ValueError("dt_s, sliding_distance_m and normal_force_n must be >= 0")
        if dt_s == 0:
            return self._last, np.zeros(n_samples, dtype=bool)
        n = max(1, math.ceil(dt_s / self.params.max_window_s - 1e-9))
        w = self._advance(
            n, dt_s / n, sliding_distance_m / n, temperature_c, normal_force_n, n_samples
        )
        mu, phi = float(w.mu.mean()), float(w.phi.mean())
        self._last = self._state(mu, phi, normal_force_n, float(w.scar_m[-1]))
        return self._last, w.samples_open

    def cycles(
        self,
        n_cycles: int,
        cycle_s: float,
        sliding_per_cycle_m: float,
        temperature_c: float,
        normal_force_n: float,
    ) -> ContactSeries:
        """Advance ``n_cycles`` stroke cycles at once; per-cycle mu, film share, scar, pressure.

        The cheap path for a block of cycles (e.g. 1 s = 50 cycles per call).
        """
        if n_cycles < 1 or cycle_s <= 0:
            raise ValueError("n_cycles must be >= 1 and cycle_s > 0")
        t0 = self.t_s
        w = self._advance(n_cycles, cycle_s, sliding_per_cycle_m, temperature_c, normal_force_n)
        self._last = self._state(
            float(w.mu[-1]), float(w.phi[-1]), normal_force_n, float(w.scar_m[-1])
        )
        q = self.params.scar_aspect
        return ContactSeries(
            t_s=t0 + cycle_s * np.arange(1, n_cycles + 1, dtype=np.float64),
            mu=w.mu,
            film_fraction=w.phi,
            scar_x_m=2.0 * q * w.scar_m / (1.0 + q),
            scar_y_m=2.0 * w.scar_m / (1.0 + q),
            pressure_pa=w.pressure_pa,
        )

    def contact_potential_v(self, samples_open: NDArray[np.bool_]) -> NDArray[np.float64]:
        """Contact potential samples, V: the applied potential where the contact is open,
        0 V in metal contact, plus Gaussian noise."""
        p = self.params
        v = np.where(samples_open, p.applied_potential_v, 0.0)
        if p.potential_noise_v > 0:
            v = v + self.rng.normal(0.0, p.potential_noise_v, v.shape)
        return np.asarray(v)


def _relax(target: NDArray[np.float64], start: float, a: float) -> NDArray[np.float64]:
    """y_j = a y_(j-1) + (1 - a) target_j from y_(-1) = ``start`` (first-order lag, exact for
    a target held over each window), 0 < a <= 1. Closed form a^(j+1) (start + (1 - a)
    sum_i a^-(i+1) x_i) over runs of samples short enough that a^-n stays below e^30, each
    run starting from the last value of the one before."""
    n = target.size
    run = n if a >= 1.0 else max(1, int(_RELAX_SPAN / -math.log(a)))
    if n <= run:
        return _relax_closed(target, start, a)
    out = np.empty(n)
    for i in range(0, n, run):
        out[i : i + run] = _relax_closed(target[i : i + run], start, a)
        start = float(out[min(i + run, n) - 1])
    return out


#: The closed form of :func:`_relax` spans at most a^-n = e^_RELAX_SPAN (float64 keeps
#: ~16 digits: the sum's rounding stays ~1e-16 of the values after the multiply back).
_RELAX_SPAN = 30.0


def _relax_closed(target: NDArray[np.float64], start: float, a: float) -> NDArray[np.float64]:
    powers = a ** np.arange(1, target.size + 1, dtype=np.float64)
    return np.asarray(powers * (start + (1.0 - a) * np.cumsum(target / powers)))


def film_share(potential_v: NDArray[np.float64], threshold_v: float = 0.0075) -> float:
    """Film %/100 of a cycle's contact potential samples: the share above ``threshold_v``
    (default half the 15 mV applied), 0 for no samples."""
    if potential_v.size == 0:
        return 0.0
    return float(np.count_nonzero(potential_v > threshold_v)) / potential_v.size


def sliding_distance_m(stroke_m: float, frequency_hz: float, duration_s: float) -> float:
    """Sliding distance of a reciprocating test: 2 strokes per cycle, m (450 m standard)."""
    return 2.0 * stroke_m * frequency_hz * duration_s
