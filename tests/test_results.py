"""Scar results: MWSD, vapour pressure, WS1.4 and verdicts, with hand-computed examples."""

from __future__ import annotations

import json
from typing import Any

import pytest
from pydantic import ValidationError

from server.recipes import Recipe, load_builtin_recipes
from server.results import (
    SPEC_LIMITS,
    ResultRecord,
    ScarInput,
    absolute_vapour_pressure_kpa,
    compute_result,
    mwsd_um,
    saturation_vapour_pressure_kpa,
    verdicts,
    ws14_um,
)

# Buck at 25 °C, by hand:
#   T / 234.5            = 25 / 234.5            = 0.1066098
#   18.678 - 0.1066098   = 18.5713902
#   T / (257.14 + T)     = 25 / 282.14           = 0.0886085
#   product              = 18.5713902 × 0.0886085 = 1.6455829
#   exp(1.6455829)       = 5.184035
#   p_sat = 0.61121 × 5.184035                   = 3.168531 kPa
#   AVP at 50 % RH       = 0.5 × 3.168531        = 1.584266 kPa
#   WS1.4 (MWSD 420)     = 420 + 60 × (1.4 - 1.584266) = 420 - 11.0559 = 408.944 µm
P_SAT_25_KPA = 3.168531
AVP_50_25_KPA = 1.584266
WS14_EXAMPLE_UM = 408.944


@pytest.fixture(scope="module")
def recipes() -> dict[str, Recipe]:
    return load_builtin_recipes()


def _scar(**overrides: Any) -> ScarInput:
    data: dict[str, Any] = {
        "scar_x_um": 430.0,
        "scar_y_um": 410.0,
        "air_temperature_start_c": 24.0,
        "air_temperature_end_c": 26.0,
        "relative_humidity_start_pct": 45.0,
        "relative_humidity_end_pct": 55.0,
    }
    data.update(overrides)
    return ScarInput.model_validate(data)


def _locs(exc: pytest.ExceptionInfo[ValidationError]) -> list[tuple[Any, ...]]:
    return [tuple(e["loc"]) for e in exc.value.errors()]


# ----------------------------------------------------------------------------- formulas


def test_mwsd_is_the_mean_of_the_axes() -> None:
    assert mwsd_um(430.0, 410.0) == 420.0
    assert mwsd_um(300.0, 301.0) == 300.5


def test_saturation_vapour_pressure_hand_value() -> None:
    assert saturation_vapour_pressure_kpa(25.0) == pytest.approx(P_SAT_25_KPA, rel=1e-6)
    assert saturation_vapour_pressure_kpa(0.0) == pytest.approx(0.61121, rel=1e-12)


@pytest.mark.parametrize(
    ("t_c", "table_kpa"),
    # steam-table vapour pressure of water (CRC Handbook), an independent check of the formula
    [(10.0, 1.2282), (20.0, 2.3393), (25.0, 3.1699), (30.0, 4.2470), (40.0, 7.3849)],
)
def test_saturation_vapour_pressure_matches_steam_tables(t_c: float, table_kpa: float) -> None:
    assert saturation_vapour_pressure_kpa(t_c) == pytest.approx(table_kpa, rel=2e-3)


def test_absolute_vapour_pressure() -> None:
    assert absolute_vapour_pressure_kpa(50.0, 25.0) == pytest.approx(AVP_50_25_KPA, rel=1e-6)
    assert absolute_vapour_pressure_kpa(0.0, 25.0) == 0.0
    assert absolute_vapour_pressure_kpa(100.0, 25.0) == pytest.approx(P_SAT_25_KPA, rel=1e-6)
    with pytest.raises(ValueError):
        absolute_vapour_pressure_kpa(101.0, 25.0)
    with pytest.raises(ValueError):
        absolute_vapour_pressure_kpa(-0.5, 25.0)


def test_ws14_worked_example() -> None:
    assert ws14_um(420.0, AVP_50_25_KPA) == pytest.approx(WS14_EXAMPLE_UM, abs=1e-3)


def test_ws14_hcf_is_a_parameter() -> None:
    assert ws14_um(420.0, 1.4) == 420.0  # at the standard AVP nothing changes
    assert ws14_um(420.0, 0.9, hcf_um_per_kpa=0.0) == 420.0
    # dry air (AVP 0.9 kPa) makes the scar look larger: 420 + 50 × 0.5 = 445
    assert ws14_um(420.0, 0.9, hcf_um_per_kpa=50.0) == pytest.approx(445.0)


# ----------------------------------------------------------------------------- verdicts


def test_spec_limits() -> None:
    assert {s.name: s.limit_um for s in SPEC_LIMITS} == {
        "EN 590": 460.0,
        "ASTM D975": 520.0,
        "Worldwide Fuel Charter": 400.0,
    }


def test_limit_itself_passes_and_just_above_fails() -> None:
    (en590,) = [v for v in verdicts(460.0, 136.0) if v.spec == "EN 590"]
    assert en590.passes is True
    assert en590.margin_um == 0.0
    (en590,) = [v for v in verdicts(460.001, 136.0) if v.spec == "EN 590"]
    assert en590.passes is False


def test_within_reproducibility_boundary() -> None:
    # |324 - 460| = 136 = R -> within; |323.9 - 460| = 136.1 > R -> not within
    (at_r,) = [v for v in verdicts(324.0, 136.0) if v.spec == "EN 590"]
    assert at_r.within_reproducibility is True
    (beyond,) = [v for v in verdicts(323.9, 136.0) if v.spec == "EN 590"]
    assert beyond.within_reproducibility is False
    assert beyond.passes is True
    # the band is symmetric: failing by less than R is also within
    (fail_near,) = [v for v in verdicts(590.0, 136.0) if v.spec == "EN 590"]
    assert (fail_near.passes, fail_near.within_reproducibility) == (False, True)
    (fail_far,) = [v for v in verdicts(600.0, 136.0) if v.spec == "EN 590"]
    assert (fail_far.passes, fail_far.within_reproducibility) == (False, False)


def test_verdict_texts() -> None:
    by_spec = {v.spec: v for v in verdicts(420.0, 136.0)}
    assert "passes EN 590 (460 µm) but lies within the method's reproducibility (136 µm)" in (
        by_spec["EN 590"].text
    )
    assert "fails Worldwide Fuel Charter (400 µm)" in by_spec["Worldwide Fuel Charter"].text
    far = {v.spec: v for v in verdicts(200.0, 136.0)}["ASTM D975"]
    assert "passes ASTM D975 (520 µm) by 320.0 µm, more than" in far.text


def test_unknown_reproducibility_is_not_guessed() -> None:
    for v in verdicts(420.0, None):
        assert v.within_reproducibility is None
        assert "not known" in v.text


# ----------------------------------------------------------------------------- compute_result


def test_iso_result_uses_ws14(recipes: dict[str, Recipe]) -> None:
    # means: RH (45 + 55) / 2 = 50 %, T (24 + 26) / 2 = 25 °C -> AVP 1.584266 kPa
    record = compute_result(_scar(), recipes["iso-12156-1"])
    assert record.mwsd_um == 420.0
    assert record.relative_humidity_mean_pct == 50.0
    assert record.air_temperature_mean_c == 25.0
    assert record.saturation_vapour_pressure_kpa == pytest.approx(P_SAT_25_KPA, rel=1e-6)
    assert record.avp_kpa == pytest.approx(AVP_50_25_KPA, rel=1e-6)
    assert record.ws14_um == pytest.approx(WS14_EXAMPLE_UM, abs=1e-3)
    assert record.result_um == record.ws14_um
    assert record.result_basis == "ws1.4"
    assert record.hcf_um_per_kpa == 60.0
    by_spec = {v.spec: v for v in record.verdicts}
    # R = 102 µm: EN 590 margin 51.06 -> within; D975 margin 111.06 -> beyond; WWFC -8.94 -> within
    assert (by_spec["EN 590"].passes, by_spec["EN 590"].within_reproducibility) == (True, True)
    assert (by_spec["ASTM D975"].passes, by_spec["ASTM D975"].within_reproducibility) == (
        True,
        False,
    )
    wwfc = by_spec["Worldwide Fuel Charter"]
    assert (wwfc.passes, wwfc.within_reproducibility) == (False, True)
    assert wwfc.margin_um == pytest.approx(400.0 - WS14_EXAMPLE_UM, abs=1e-3)
    assert all(v.result_basis == "ws1.4" for v in record.verdicts)
    assert by_spec["EN 590"].text.startswith("WS1.4 408.9 µm passes EN 590")


def test_astm_result_uses_raw_mwsd(recipes: dict[str, Recipe]) -> None:
    record = compute_result(_scar(), recipes["astm-d6079"])
    assert record.ws14_um is None
    assert record.hcf_um_per_kpa is None
    assert record.result_um == 420.0
    assert record.result_basis == "mwsd"
    # AVP is still kept with the run
    assert record.avp_kpa == pytest.approx(AVP_50_25_KPA, rel=1e-6)
    by_spec = {v.spec: v for v in record.verdicts}
    # R = 136 µm: margins 40, 100, -20 -> all within
    assert [by_spec[s].passes for s in ("EN 590", "ASTM D975", "Worldwide Fuel Charter")] == [
        True,
        True,
        False,
    ]
    assert all(v.within_reproducibility for v in record.verdicts)
    assert record.warnings == []


def test_mean_air_temperature_form_equals_start_end(recipes: dict[str, Recipe]) -> None:
    a = compute_result(_scar(), recipes["iso-12156-1"])
    b = compute_result(
        _scar(air_temperature_start_c=None, air_temperature_end_c=None, air_temperature_c=25.0),
        recipes["iso-12156-1"],
    )
    assert a.avp_kpa == b.avp_kpa
    assert a.ws14_um == b.ws14_um


def test_hcf_comes_from_the_recipe(recipes: dict[str, Recipe]) -> None:
    iso = recipes["iso-12156-1"].model_copy(update={"hcf_um_per_kpa": 30.0})
    record = compute_result(_scar(), iso)
    # 420 + 30 × (1.4 - 1.584266) = 414.472
    assert record.ws14_um == pytest.approx(414.472, abs=1e-3)


def test_low_lab_rh_warns_for_astm(recipes: dict[str, Recipe]) -> None:
    scar = _scar(relative_humidity_start_pct=20.0, relative_humidity_end_pct=30.0)
    record = compute_result(scar, recipes["astm-d6079"])
    assert any("below the 30 %" in w for w in record.warnings)


def test_fluid_temperature_outside_band_warns(recipes: dict[str, Recipe]) -> None:
    ok = compute_result(_scar(fluid_temperature_c=61.0), recipes["iso-12156-1"])
    assert ok.warnings == []
    hot = compute_result(_scar(fluid_temperature_c=65.0), recipes["iso-12156-1"])
    assert any("fluid temperature 65" in w for w in hot.warnings)


def test_paper_recipe_has_no_reproducibility(recipes: dict[str, Recipe]) -> None:
    record = compute_result(_scar(), recipes["paper-table-iii"])
    assert all(v.within_reproducibility is None for v in record.verdicts)
    assert any("no reproducibility" in w for w in record.warnings)


def test_result_record_round_trips_as_json(recipes: dict[str, Recipe]) -> None:
    record = compute_result(_scar(fluid_temperature_c=60.1), recipes["iso-12156-1"])
    text = record.model_dump_json()
    assert ResultRecord.model_validate_json(text) == record
    data = json.loads(text)
    assert data["inputs"]["scar_x_um"] == 430.0
    assert "Buck" in data["vapour_pressure_formula"]


# ----------------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("scar_x_um", -10.0),
        ("scar_x_um", 0.0),
        ("scar_y_um", 2000.0),
        ("relative_humidity_start_pct", 101.0),
        ("relative_humidity_end_pct", -1.0),
        ("air_temperature_start_c", 80.0),
        ("fluid_temperature_c", 500.0),
    ],
)
def test_bad_input_names_the_field(field: str, value: float) -> None:
    with pytest.raises(ValidationError) as exc:
        _scar(**{field: value})
    assert (field,) in _locs(exc)


def test_air_temperature_forms() -> None:
    with pytest.raises(ValidationError, match="not both"):
        _scar(air_temperature_c=25.0)
    with pytest.raises(ValidationError, match="air temperature missing"):
        _scar(air_temperature_start_c=None, air_temperature_end_c=None)
    with pytest.raises(ValidationError, match="air temperature missing"):
        _scar(air_temperature_end_c=None)
    assert (
        _scar(
            air_temperature_start_c=None, air_temperature_end_c=None, air_temperature_c=22.0
        ).air_temperature_mean_c
        == 22.0
    )


def test_rh_readings_are_required() -> None:
    data = {"scar_x_um": 400.0, "scar_y_um": 400.0, "air_temperature_c": 25.0}
    with pytest.raises(ValidationError) as exc:
        ScarInput.model_validate(data)
    assert ("relative_humidity_start_pct",) in _locs(exc)
    assert ("relative_humidity_end_pct",) in _locs(exc)
