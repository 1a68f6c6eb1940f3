"""Contact model: Hertz start, film telegraph, Archard wear of the ball cap, the fluid library."""

from __future__ import annotations

import math
from functools import cache

import numpy as np
import pytest
from pydantic import ValidationError

from server.devices.sim.contact import (
    STANDARD_LOAD_N,
    ContactModel,
    ContactParams,
    _relax,
    film_share,
    sliding_distance_m,
)
from server.devices.sim.film import TelegraphFilm, window_share_variance
from server.devices.sim.wear import cap_volume, contact_radius, hertz, scar_diameter
from server.fluids import UnknownFluidError, get_fluid, list_fluids, parse_fluid

EN590_LIMIT_UM = 460.0
CYCLE_S = 0.02  # 50 Hz
STROKE_M = 1e-3
TEST_S = 4500


@cache
def _full_test(name: str, seed: int = 0, temperature_c: float = 60.0, duration_s: int = TEST_S):
    """A whole test stepped per second (50 cycles per call): per-second means and the end."""
    model = ContactModel(get_fluid(name), seed)
    mu, film, scar, pressure = [], [], [], []
    for _ in range(duration_s):
        s = model.cycles(50, CYCLE_S, 2 * STROKE_M, temperature_c, STANDARD_LOAD_N)
        mu.append(float(s.mu.mean()))
        film.append(float(s.film_fraction.mean()))
        scar.append(float(0.5 * (s.scar_x_m[-1] + s.scar_y_m[-1])))
        pressure.append(float(s.pressure_pa[-1]))
    return {
        "mu": np.array(mu),
        "film": np.array(film),
        "scar": np.array(scar),
        "pressure": np.array(pressure),
        "state": model.state,
    }


def test_hertz_matches_the_textbook_formula() -> None:
    f, r, e, nu = STANDARD_LOAD_N, 3e-3, 210e9, 0.3
    inv_e_star = (1 - nu**2) / e + (1 - nu**2) / e  # ball and disc, same steel
    a = (3 * f * r * inv_e_star / 4) ** (1 / 3)
    h = hertz(f, r, e, nu)
    assert h.a_m == pytest.approx(a, rel=1e-12)
    assert h.p_max_pa == pytest.approx(3 * f / (2 * math.pi * a * a), rel=1e-12)
    assert h.p_mean_pa == pytest.approx(h.p_max_pa * 2 / 3, rel=1e-12)
    assert 20e-6 < h.a_m < 50e-6  # a new ball's contact is far smaller than any scar
    model = ContactModel(get_fluid("ulsd"))
    assert model.state.pressure_pa == pytest.approx(h.p_mean_pa, rel=1e-12)


def test_cap_volume_and_scar_diameter_are_inverse() -> None:
    r = 3e-3
    d = np.array([0.0, 50e-6, 300e-6, 700e-6, 1.2e-3])
    assert np.allclose(scar_diameter(cap_volume(d, r), r), d, rtol=1e-9, atol=1e-15)
    small = 100e-6
    assert float(cap_volume(small, r)) == pytest.approx(math.pi * small**4 / (64 * r), rel=1e-3)
    assert float(contact_radius(0.0, 30e-6)) == pytest.approx(30e-6)
    assert float(contact_radius(600e-6, 30e-6)) == pytest.approx(300e-6, rel=1e-2)


def test_standard_sliding_distance_is_450_m() -> None:
    assert sliding_distance_m(1e-3, 50.0, 4500.0) == pytest.approx(450.0)


@pytest.mark.parametrize("name", [f.name for f in list_fluids()])
def test_each_fluid_scar_over_a_full_test_lands_in_its_target(name: str) -> None:
    run = _full_test(name)
    state = run["state"]
    lo, hi = get_fluid(name).target_mwsd_um
    assert lo <= state.mwsd_m * 1e6 <= hi
    assert state.scar_x_m > state.scar_y_m
    assert state.sliding_distance_m == pytest.approx(450.0)
    assert np.all(np.diff(run["scar"]) >= 0.0)  # wear only grows
    assert np.all(np.diff(run["pressure"]) <= 0.0)  # so the pressure only falls
    assert run["pressure"][-1] < hertz(STANDARD_LOAD_N, 3e-3, 210e9, 0.3).p_mean_pa / 10


def test_reference_fluids_are_far_apart_with_different_en590_verdicts() -> None:
    high = _full_test("reference-high")
    low = _full_test("reference-low")
    d_high = high["state"].mwsd_m * 1e6
    d_low = low["state"].mwsd_m * 1e6
    assert d_low - d_high > 200.0
    assert d_high <= EN590_LIMIT_UM < d_low
    assert high["film"].mean() > low["film"].mean() + 0.2
    assert high["mu"].mean() < low["mu"].mean()


def test_additive_film_forms_in_seconds_and_partly_wears_away() -> None:
    run = _full_test("ulsd-additive")
    film = run["film"]
    assert film[:5].mean() < 0.2  # new ball: Hertz pressure, mostly metal contact
    assert film[50:70].mean() > 0.4  # the film forms as the scar spreads the load
    smooth = np.convolve(film, np.ones(300) / 300, mode="valid")
    peak = int(np.argmax(smooth))
    assert peak < len(smooth) - 600
    assert smooth[-1] < smooth[peak] - 0.02  # then partly wears away
    mu = np.convolve(run["mu"], np.ones(300) / 300, mode="valid")
    assert mu[-1] > mu[peak]


def test_hotter_fluid_films_less_and_wears_more() -> None:
    cool = _full_test("ulsd-additive", temperature_c=40.0, duration_s=900)
    hot = _full_test("ulsd-additive", temperature_c=80.0, duration_s=900)
    assert hot["film"].mean() < cool["film"].mean()
    assert hot["state"].mwsd_m > cool["state"].mwsd_m
    model = ContactModel(get_fluid("ulsd-additive"))
    assert model.film_strength_pa(80.0) < model.film_strength_pa(60.0)


def test_reproducible_with_seed_and_different_between_seeds() -> None:
    def series(seed: int) -> np.ndarray:
        m = ContactModel(get_fluid("ulsd"), seed)
        return np.concatenate(
            [m.cycles(50, CYCLE_S, 2e-3, 60.0, STANDARD_LOAD_N).film_fraction for _ in range(20)]
        )

    assert np.array_equal(series(3), series(3))
    assert not np.array_equal(series(3), series(4))


def test_ball_to_ball_scatter_matches_the_repeatability() -> None:
    sd_ln_k = ContactParams().wear_scatter
    factors = [ContactModel(get_fluid("ulsd"), seed).k_factor for seed in range(400)]
    assert float(np.std(np.log(factors))) == pytest.approx(sd_ln_k, rel=0.15)


def test_telegraph_share_and_window_variance() -> None:
    film = TelegraphFilm(np.random.default_rng(5), correlation_s=2e-3)
    theta, window = 0.3, 0.02
    shares, _ = film.run(200.0, theta, n_windows=10000)
    assert shares.mean() == pytest.approx(theta, abs=0.01)
    expected = window_share_variance(theta, 2e-3, window)
    assert float(shares.var()) == pytest.approx(expected, rel=0.1)


def test_samples_and_potential_agree_with_the_step_film_fraction() -> None:
    model = ContactModel(get_fluid("reference-high"), seed=2)
    for _ in range(120):
        model.step(1.0, 0.1, 60.0, STANDARD_LOAD_N)
    state, samples = model.step_samples(1.0, 0.1, 60.0, STANDARD_LOAD_N, 10000)
    assert samples.shape == (10000,)
    assert samples.mean() == pytest.approx(state.film_fraction, abs=0.01)
    potential = model.contact_potential_v(samples)
    assert film_share(potential) == pytest.approx(float(samples.mean()), abs=1e-3)
    per_cycle = [film_share(c) for c in potential.reshape(50, 200)]
    assert np.mean(per_cycle) == pytest.approx(state.film_fraction, abs=0.01)


def test_one_long_step_and_many_cycles_agree_on_the_scar() -> None:
    a = ContactModel(get_fluid("ulsd"), seed=1, params=ContactParams(wear_scatter=0.0))
    b = ContactModel(get_fluid("ulsd"), seed=1, params=ContactParams(wear_scatter=0.0))
    for _ in range(600):
        a.step(1.0, 0.1, 60.0, STANDARD_LOAD_N)
        b.cycles(50, CYCLE_S, 2e-3, 60.0, STANDARD_LOAD_N)
    assert a.state.mwsd_m == pytest.approx(b.state.mwsd_m, rel=0.03)


def test_bad_input_and_unknown_fluid_are_refused() -> None:
    model = ContactModel(get_fluid("ulsd"))
    with pytest.raises(ValueError, match="dt_s"):
        model.step(-1.0, 0.0, 60.0, STANDARD_LOAD_N)
    with pytest.raises(ValueError, match="n_cycles"):
        model.cycles(0, CYCLE_S, 2e-3, 60.0, STANDARD_LOAD_N)
    with pytest.raises(UnknownFluidError, match="reference-high"):
        get_fluid("castor-oil")
    data = get_fluid("ulsd").model_dump()
    data["mu_film"] = 0.9
    with pytest.raises(ValidationError, match="mu_film"):
        parse_fluid(data)


def test_library_lists_named_fluids_with_descriptions() -> None:
    fluids = list_fluids()
    names = [f.name for f in fluids]
    assert names == sorted(names)
    assert {"reference-high", "reference-low", "ulsd", "ulsd-additive"} <= set(names)
    assert all(f.description and f.title for f in fluids)


def test_film_states_at_samples_match_a_binary_search_per_sample() -> None:
    """The compiled merge walk gives the segment state of every sample instant."""
    from server.devices.sim.film_kernel import states_at_samples

    rng = np.random.default_rng(5)
    for trial in range(200):
        film = TelegraphFilm(np.random.default_rng(trial), correlation_s=10 ** rng.uniform(-4, -1))
        theta, duration = rng.uniform(0.01, 0.99), rng.uniform(0.001, 3.0)
        n = int(rng.integers(1, 30000))
        _, edges, states = film._segments(duration, theta)
        t = (np.arange(n) + 0.5) * (duration / n)
        want = states[np.searchsorted(edges, t, side="right") - 1]
        got = np.zeros(n, dtype=bool)
        states_at_samples(edges, states, duration, got)
        assert np.array_equal(got, want), trial


@pytest.mark.parametrize("a", [0.5, 0.99, 0.99999])
def test_relaxation_equals_its_recursion_over_long_runs(a: float) -> None:
    """The first-order lag in closed form, run by run (a^-n kept below e^30), equals
    y_j = a y_(j-1) + (1 - a) x_j step by step."""
    x = np.random.default_rng(7).normal(size=20_000)
    y, want = 0.3, np.empty(x.size)
    for j, xj in enumerate(x.tolist()):
        y = a * y + (1.0 - a) * xj
        want[j] = y
    got = _relax(x, 0.3, a)
    assert got.shape == want.shape
    assert np.max(np.abs(got - want)) < 1e-12
