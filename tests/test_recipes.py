"""Recipes: built-in files, validation, and the conformance check of a run."""

from __future__ import annotations

import itertools
import json
from typing import Any

import numpy as np
import pytest
from pydantic import ValidationError

from server.recipes import (
    ConformanceReport,
    Recipe,
    RecipeCondition,
    RecipeStep,
    conformance,
    grams_to_newtons,
    load_builtin_recipes,
    parse_recipe,
)

# 200 g dead weight under standard gravity: 0.200 kg × 9.80665 m/s² = 1.96133 N
LOAD_200G_N = 1.96133


@pytest.fixture(scope="module")
def builtin() -> dict[str, Recipe]:
    return load_builtin_recipes()


def _error_locs(exc: pytest.ExceptionInfo[ValidationError]) -> list[tuple[Any, ...]]:
    return [tuple(e["loc"]) for e in exc.value.errors()]


def _minimal(**overrides: Any) -> dict[str, Any]:
    """A small valid recipe as a mapping; ``overrides`` replace top-level keys."""
    data: dict[str, Any] = {
        "name": "my-test",
        "title": "t",
        "standard": "in-house",
        "edition": "unspecified",
        "humidity_correction": "none",
        "settle_s": 1.0,
        "conditions": [
            {
                "frequency_hz": 50.0,
                "amplitude_um": 200.0,
                "normal_force_n": 6.0,
                "duration_s": 10.0,
            }
        ],
    }
    data.update(overrides)
    return data


def _condition(**overrides: Any) -> dict[str, Any]:
    cond: dict[str, Any] = dict(_minimal()["conditions"][0])
    cond.update(overrides)
    return cond


# ----------------------------------------------------------------------------- built-ins


def test_builtin_recipes_load_by_name(builtin: dict[str, Recipe]) -> None:
    assert set(builtin) == {"iso-12156-1", "astm-d6079", "paper-table-iii"}
    for name, recipe in builtin.items():
        assert recipe.name == name
        # revalidating the dumped form gives the same recipe (files are self-consistent)
        assert parse_recipe(recipe.model_dump_json()) == recipe


def test_iso_recipe_values(builtin: dict[str, Recipe]) -> None:
    iso = builtin["iso-12156-1"]
    assert iso.standard == "ISO 12156-1"
    assert "2006" in iso.edition
    assert iso.humidity_correction == "ws1.4"
    assert iso.hcf_um_per_kpa == 60.0
    assert iso.reproducibility_um == 102.0
    assert "envelope" in iso.notes
    (cond,) = iso.conditions
    assert cond.frequency_hz == 50.0
    assert cond.amplitude_um == 500.0
    assert cond.stroke_mm == pytest.approx(1.0)
    assert cond.normal_force_n == pytest.approx(LOAD_200G_N, abs=1e-9)
    assert cond.normal_force_n == pytest.approx(1.96, abs=0.005)
    assert cond.duration_s == 4500.0  # 75 min × 60 s
    assert cond.fluid_temperature_c == 60.0
    assert cond.fluid_volume_ml == 2.0
    assert cond.band("frequency_hz") == (49.0, 51.0)
    assert cond.band("amplitude_um") == (490.0, 510.0)  # stroke 1.0 ± 0.02 mm
    assert cond.band("fluid_temperature_c") == (58.0, 62.0)
    assert cond.band("fluid_volume_ml") == pytest.approx((1.8, 2.2))
    assert cond.band("normal_force_n") is None  # dead weight, no band in standards.md


def test_iso_unconfirmed_lists_the_u_values(builtin: dict[str, Recipe]) -> None:
    unconfirmed = set(builtin["iso-12156-1"].unconfirmed)
    # standards.md ISO column: 50 Hz [U], 1.0 mm [U], 200 g [U], 2.0 mL [U], 75 min [U]; HCF [U]
    for path in (
        "conditions[*].frequency_hz",
        "conditions[*].amplitude_um",
        "conditions[*].normal_force_n",
        "conditions[*].fluid_volume_ml",
        "conditions[*].duration_s",
        "conditions[*].tolerances.frequency_hz",
        "conditions[*].tolerances.amplitude_um",
        "conditions[*].tolerances.fluid_temperature_c",
        "hcf_um_per_kpa",
    ):
        assert path in unconfirmed
    # 60 °C is [C] for ISO
    assert "conditions[*].fluid_temperature_c" not in unconfirmed


def test_astm_recipe_values_and_unconfirmed(builtin: dict[str, Recipe]) -> None:
    astm = builtin["astm-d6079"]
    assert astm.humidity_correction == "none"
    assert astm.reproducibility_um == 136.0
    assert astm.repeatability_um == 80.0
    assert astm.min_lab_rh_pct == 30.0
    (cond,) = astm.conditions
    assert (cond.frequency_hz, cond.amplitude_um, cond.duration_s) == (50.0, 500.0, 4500.0)
    assert cond.normal_force_n == pytest.approx(LOAD_200G_N, abs=1e-9)
    unconfirmed = set(astm.unconfirmed)
    assert unconfirmed == {
        "conditions[*].tolerances.frequency_hz",
        "conditions[*].tolerances.amplitude_um",
        "conditions[*].tolerances.fluid_temperature_c",
    }


def test_paper_grid_has_the_16_conditions(builtin: dict[str, Recipe]) -> None:
    paper = builtin["paper-table-iii"]
    grid = [(c.frequency_hz, c.amplitude_um) for c in paper.conditions]
    assert len(grid) == 16
    assert set(grid) == set(
        itertools.product((30.0, 40.0, 50.0, 60.0), (100.0, 150.0, 200.0, 250.0))
    )
    assert all(c.normal_force_n == 6.0 for c in paper.conditions)
    assert all(c.duration_s == 3.0 for c in paper.conditions)
    assert all(c.fluid_temperature_c is None for c in paper.conditions)
    # amplitude band = the paper's < 0.5 % claim
    for c in paper.conditions:
        low, high = c.band("amplitude_um") or (0.0, 0.0)
        assert high - c.amplitude_um == pytest.approx(0.005 * c.amplitude_um)
        assert c.amplitude_um - low == pytest.approx(0.005 * c.amplitude_um)
    assert "Table IV" in paper.notes
    assert "30 Hz / 100 µm / 6 N" in paper.notes
    assert paper.reproducibility_um is None


def test_builtin_json_files_name_themselves() -> None:
    from importlib import resources

    files = [e for e in resources.files("server.recipes").iterdir() if e.name.endswith(".json")]
    assert len(files) == 3
    for entry in files:
        assert json.loads(entry.read_text(encoding="utf-8"))["name"] == entry.name[:-5]


# ----------------------------------------------------------------------------- validation


def test_grams_to_newtons() -> None:
    assert grams_to_newtons(200.0) == pytest.approx(LOAD_200G_N, rel=1e-12)


def test_step_alias() -> None:
    assert RecipeStep is RecipeCondition


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("frequency_hz", 0.5),
        ("frequency_hz", 250.0),
        ("amplitude_um", 0.5),
        ("amplitude_um", 1500.0),
        ("normal_force_n", 0.0),
        ("normal_force_n", 60.0),
        ("duration_s", 0.05),
        ("duration_s", 86401.0),
        ("fluid_volume_ml", -1.0),
    ],
)
def test_condition_physical_bounds(field: str, value: float) -> None:
    with pytest.raises(ValidationError) as exc:
        parse_recipe(_minimal(conditions=[_condition(**{field: value})]))
    assert ("conditions", 0, field) in _error_locs(exc)


def test_minimal_recipe_is_valid() -> None:
    recipe = parse_recipe(_minimal())
    assert recipe.conditions[0].tolerances == {}
    assert recipe.friction_cutoff is None


@pytest.mark.parametrize(
    "tolerance",
    [
        {},
        {"plus_minus": 1.0, "lower": 0.0},
        {"plus_minus": -1.0},
        {"lower": 60.0, "upper": 40.0},
    ],
)
def test_bad_tolerance_rejected(tolerance: dict[str, float]) -> None:
    cond = _condition(tolerances={"frequency_hz": tolerance})
    with pytest.raises(ValidationError):
        parse_recipe(_minimal(conditions=[cond]))


def test_absolute_tolerance_band() -> None:
    cond = _condition(tolerances={"frequency_hz": {"lower": 49.5}})
    recipe = parse_recipe(_minimal(conditions=[cond]))
    assert recipe.conditions[0].band("frequency_hz") == (49.5, np.inf)


def test_band_must_contain_nominal() -> None:
    cond = _condition(tolerances={"frequency_hz": {"lower": 51.0, "upper": 52.0}})
    with pytest.raises(ValidationError, match="does not contain"):
        parse_recipe(_minimal(conditions=[cond]))


def test_tolerance_needs_known_parameter_with_a_nominal() -> None:
    with pytest.raises(ValidationError, match="unknown parameter"):
        parse_recipe(_minimal(conditions=[_condition(tolerances={"speed": {"plus_minus": 1}})]))
    with pytest.raises(ValidationError, match="no fluid_temperature_c"):
        cond = _condition(tolerances={"fluid_temperature_c": {"plus_minus": 2}})
        parse_recipe(_minimal(conditions=[cond]))


@pytest.mark.parametrize(
    "overrides",
    [
        {"name": "ISO 12156"},
        {"name": "-iso"},
        {"humidity_correction": "ws2.0"},
        {"settle_s": 10.0},  # not shorter than the 10 s condition
        {"settle_s": -1.0},
        {"conditions": []},
        {"colour": "red"},  # extra keys are typos, not data
        {"unconfirmed": ["conditions[*].fluid_temperature_c"]},  # not set in this recipe
        {"unconfirmed": ["conditions[5].frequency_hz"]},
        {"unconfirmed": ["no_such_field"]},
    ],
)
def test_bad_recipe_rejected(overrides: dict[str, Any]) -> None:
    with pytest.raises(ValidationError):
        parse_recipe(_minimal(**overrides))


def test_unconfirmed_paths_that_exist_are_accepted() -> None:
    recipe = parse_recipe(
        _minimal(unconfirmed=["conditions[*].frequency_hz", "conditions[0].duration_s", "edition"])
    )
    assert len(recipe.unconfirmed) == 3


@pytest.mark.parametrize(
    ("cutoff", "ok"),
    [
        ({"mu_limit": 0.3, "mu_hold_s": 5.0}, True),
        ({"mu_spike": 0.6}, True),
        ({"mu_limit": 0.3, "mu_hold_s": 5.0, "mu_spike": 0.6}, True),
        ({"mu_limit": 0.3}, False),
        ({"mu_hold_s": 5.0}, False),
        ({"mu_limit": 0.3, "mu_hold_s": 5.0, "mu_spike": 0.2}, False),
        ({}, False),
    ],
)
def test_friction_cutoff_validation(cutoff: dict[str, float], ok: bool) -> None:
    data = _minimal(friction_cutoff=cutoff)
    if ok:
        assert parse_recipe(data).friction_cutoff is not None
    else:
        with pytest.raises(ValidationError):
            parse_recipe(data)


def test_parse_recipe_accepts_json_text() -> None:
    text = json.dumps(_minimal())
    assert parse_recipe(text) == parse_recipe(_minimal())


# ----------------------------------------------------------------------------- conformance

# ISO condition sampled once per cycle at 50 Hz: t_k = k / 50 s, k = 1 .. 225000 (0.02 .. 4500 s)
N_CYCLES = 225_000
SETTLE_S = 10.0


@pytest.fixture(scope="module")
def iso_condition(builtin: dict[str, Recipe]) -> RecipeCondition:
    return builtin["iso-12156-1"].conditions[0]


def _iso_run(n: int = N_CYCLES) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    t = np.arange(1, n + 1) / 50.0
    rng = np.random.default_rng(1)
    values = {
        "frequency_hz": 50.0 + rng.uniform(-0.5, 0.5, n),
        "amplitude_um": 500.0 + rng.uniform(-5.0, 5.0, n),
        "normal_force_n": np.full(n, LOAD_200G_N),
        "fluid_temperature_c": 60.0 + rng.uniform(-1.0, 1.0, n),
    }
    return t, values


def _param(report: ConformanceReport, name: str) -> Any:
    (entry,) = [p for p in report.parameters if p.parameter == name]
    return entry


def test_in_band_run_is_conforming(iso_condition: RecipeCondition) -> None:
    t, values = _iso_run()
    report = conformance(iso_condition, t, values, SETTLE_S, setup_values={"fluid_volume_ml": 2.0})
    assert report.status == "conforming"
    assert report.conforming is True
    assert report.completed is True
    amp = _param(report, "amplitude_um")
    assert amp.status == "in_band"
    assert amp.share_in_band == 1.0
    assert (amp.lower, amp.upper) == (490.0, 510.0)
    assert 495.0 <= amp.observed_min < amp.observed_max <= 505.0
    # samples k = 500 .. 225000 are at or after 10 s
    assert amp.n_samples == N_CYCLES - 499
    assert _param(report, "normal_force_n").status == "no_tolerance"
    assert _param(report, "fluid_volume_ml").status == "in_band"


def test_excursion_during_settling_is_ignored(iso_condition: RecipeCondition) -> None:
    t, values = _iso_run()
    values["amplitude_um"][:400] = 100.0  # ramp-up, t < 8 s
    report = conformance(iso_condition, t, values, SETTLE_S, setup_values={"fluid_volume_ml": 2.0})
    assert report.status == "conforming"


def test_leaving_the_band_is_non_conforming_with_the_right_share(
    iso_condition: RecipeCondition,
) -> None:
    t, values = _iso_run()
    # k = 5000 .. 9999 -> t in [100 s, 200 s): 5000 cycles, 100 s out of band
    values["amplitude_um"][4999:9999] = 520.0
    report = conformance(iso_condition, t, values, SETTLE_S, setup_values={"fluid_volume_ml": 2.0})
    assert report.status == "non_conforming"
    assert report.conforming is False
    amp = _param(report, "amplitude_um")
    assert amp.status == "out_of_band"
    # judged time: samples k = 500 .. 225000, 224501 samples × 0.02 s = 4490.02 s
    # share in band = 1 - 100 / 4490.02 = 0.977728...
    assert amp.time_out_of_band_s == pytest.approx(100.0, rel=1e-9)
    assert amp.share_in_band == pytest.approx(1.0 - 100.0 / 4490.02, rel=1e-9)
    assert amp.first_excursion_s == pytest.approx(100.0)
    assert amp.observed_max == 520.0
    assert _param(report, "frequency_hz").status == "in_band"


def test_a_single_cycle_out_of_band_is_non_conforming(iso_condition: RecipeCondition) -> None:
    t, values = _iso_run()
    values["frequency_hz"][100_000] = 51.2
    report = conformance(iso_condition, t, values, SETTLE_S, setup_values={"fluid_volume_ml": 2.0})
    assert report.status == "non_conforming"
    freq = _param(report, "frequency_hz")
    assert 0.9999 < freq.share_in_band < 1.0


def test_band_edges_are_inside(iso_condition: RecipeCondition) -> None:
    t, values = _iso_run()
    values["amplitude_um"][1000] = 510.0
    values["amplitude_um"][1001] = 490.0
    report = conformance(iso_condition, t, values, SETTLE_S, setup_values={"fluid_volume_ml": 2.0})
    assert _param(report, "amplitude_um").status == "in_band"


def test_non_finite_samples_count_as_outside(iso_condition: RecipeCondition) -> None:
    t, values = _iso_run()
    values["amplitude_um"][2000] = np.nan
    report = conformance(iso_condition, t, values, SETTLE_S, setup_values={"fluid_volume_ml": 2.0})
    amp = _param(report, "amplitude_um")
    assert amp.status == "out_of_band"
    assert amp.n_invalid == 1
    assert report.status == "non_conforming"


def test_missing_fluid_temperature_is_not_measured_and_incomplete(
    iso_condition: RecipeCondition,
) -> None:
    t, values = _iso_run()
    del values["fluid_temperature_c"]  # the simulated rig reports no bath temperature
    report = conformance(iso_condition, t, values, SETTLE_S, setup_values={"fluid_volume_ml": 2.0})
    assert report.status == "incomplete"
    assert report.conforming is False
    temp = _param(report, "fluid_temperature_c")
    assert temp.status == "not_measured"
    assert temp.share_in_band is None
    assert (temp.lower, temp.upper) == (58.0, 62.0)
    assert "no measured series" in temp.note
    assert any("fluid_temperature_c" in n for n in report.notes)


def test_missing_fluid_volume_reading_is_not_measured(iso_condition: RecipeCondition) -> None:
    t, values = _iso_run()
    report = conformance(iso_condition, t, values, SETTLE_S)
    assert _param(report, "fluid_volume_ml").status == "not_measured"
    assert report.status == "incomplete"


def test_setup_reading_out_of_band_is_non_conforming(iso_condition: RecipeCondition) -> None:
    t, values = _iso_run()
    report = conformance(iso_condition, t, values, SETTLE_S, setup_values={"fluid_volume_ml": 2.5})
    assert _param(report, "fluid_volume_ml").status == "out_of_band"
    assert report.status == "non_conforming"


def test_leaving_a_band_outranks_an_unmeasured_one(iso_condition: RecipeCondition) -> None:
    t, values = _iso_run()
    del values["fluid_temperature_c"]
    values["amplitude_um"][50_000:50_010] = 450.0
    report = conformance(iso_condition, t, values, SETTLE_S, setup_values={"fluid_volume_ml": 2.0})
    assert report.status == "non_conforming"


def test_run_stopped_early_is_incomplete(iso_condition: RecipeCondition) -> None:
    t, values = _iso_run(n=50_000)  # 1000 s of 4500 s
    report = conformance(iso_condition, t, values, SETTLE_S, setup_values={"fluid_volume_ml": 2.0})
    assert report.completed is False
    assert report.duration_observed_s == pytest.approx(1000.0)
    assert report.status == "incomplete"


def test_duration_band_when_given() -> None:
    cond = RecipeCondition.model_validate(
        {
            "frequency_hz": 10.0,
            "amplitude_um": 100.0,
            "normal_force_n": 6.0,
            "duration_s": 10.0,
            "tolerances": {"duration_s": {"plus_minus": 0.5}},
        }
    )
    t = np.arange(1, 121) / 10.0  # 12 s: beyond 10 ± 0.5 s
    report = conformance(cond, t, {"amplitude_um": np.full(120, 100.0)}, 1.0)
    assert report.status == "non_conforming"
    report = conformance(cond, t[:98], {"amplitude_um": np.full(98, 100.0)}, 1.0)  # 9.8 s
    assert report.status == "conforming"


def test_paper_condition_with_only_amplitude_banded(builtin: dict[str, Recipe]) -> None:
    cond = builtin["paper-table-iii"].conditions[0]  # 30 Hz / 100 µm, ±0.5 µm
    t = np.arange(1, 91) / 30.0  # 3 s
    amp = np.full(90, 100.2)
    values = {"amplitude_um": amp, "frequency_hz": np.full(90, 30.0)}
    report = conformance(cond, t, values, 1.0)
    assert report.status == "conforming"
    assert _param(report, "frequency_hz").status == "no_tolerance"
    assert {p.parameter for p in report.parameters} == {"frequency_hz", "amplitude_um"}
    amp[60] = 100.6
    assert conformance(cond, t, values, 1.0).status == "non_conforming"


def test_no_samples_after_settling_is_incomplete(builtin: dict[str, Recipe]) -> None:
    cond = builtin["paper-table-iii"].conditions[0]
    t = np.array([0.1, 0.2])
    report = conformance(cond, t, {"amplitude_um": np.array([100.0, 100.0])}, 1.0)
    assert _param(report, "amplitude_um").status == "no_samples"
    assert report.status == "incomplete"


def test_malformed_input_raises(iso_condition: RecipeCondition) -> None:
    t, values = _iso_run(n=100)
    values["amplitude_um"] = values["amplitude_um"][:-1]
    with pytest.raises(ValueError, match="amplitude_um"):
        conformance(iso_condition, t, values, SETTLE_S)
    with pytest.raises(ValueError, match="non-decreasing"):
        conformance(iso_condition, t[::-1], {}, SETTLE_S)


def test_report_round_trips_as_json(iso_condition: RecipeCondition) -> None:
    t, values = _iso_run(n=10_000)
    del values["fluid_temperature_c"]
    values["amplitude_um"][5000] = 600.0
    report = conformance(iso_condition, t, values, SETTLE_S)
    again = ConformanceReport.model_validate_json(report.model_dump_json())
    assert again == report
    assert json.loads(report.model_dump_json())["status"] == "non_conforming"
