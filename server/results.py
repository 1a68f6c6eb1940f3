"""Scar result of a lubricity test: MWSD, humidity correction (WS1.4) and spec verdicts.

Pure functions, no I/O. Lengths are µm, pressures kPa, temperatures °C, humidity %.

* MWSD = (x + y) / 2, the mean of the two scar axes.
* AVP = RH / 100 × p_sat(T_air), with RH and T_air the mean of the start and end readings.
* WS1.4 = MWSD + HCF × (1.4 − AVP) (1997/2006-era ISO 12156-1, CEC F-06-A); HCF is about
  60 µm/kPa but unconfirmed, so it is a parameter (and a recipe field).

The result is read against EN 590 (≤ 460 µm), ASTM D975 (≤ 520 µm) and the Worldwide Fuel
Charter (≤ 400 µm) together with the method's reproducibility R: a result within R of a
limit is flagged, because the method cannot tell it apart from the limit.
"""

from __future__ import annotations

import math
from typing import Literal, Self

from pydantic import BaseModel, ConfigDict, Field, model_validator

from server.recipes import Recipe

__all__ = [
    "LUBRICITY_STANDARDS",
    "SPEC_LIMITS",
    "STANDARD_AVP_KPA",
    "VAPOUR_PRESSURE_FORMULA",
    "ResultCorrection",
    "ResultRecord",
    "ScarInput",
    "SpecLimit",
    "Verdict",
    "absolute_vapour_pressure_kpa",
    "compute_result",
    "mwsd_um",
    "saturation_vapour_pressure_kpa",
    "standard_status",
    "verdicts",
    "ws14_um",
]

#: Standard absolute vapour pressure the WS1.4 result is corrected to, kPa.
STANDARD_AVP_KPA = 1.4

#: Name of the saturation vapour pressure formula used (stored with every result).
VAPOUR_PRESSURE_FORMULA = (
    "Buck (1981, 1996 coefficients), over water: "
    "0.61121 exp((18.678 - T/234.5) (T/(257.14 + T))) kPa, T in °C"
)


class SpecLimit(BaseModel):
    """A fuel specification's upper limit on the wear scar, µm (result ≤ limit passes)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    name: str
    limit_um: float = Field(..., gt=0)


#: Specification limits on the scar (standards.md, [C]).
SPEC_LIMITS: tuple[SpecLimit, ...] = (
    SpecLimit(name="EN 590", limit_um=460.0),
    SpecLimit(name="ASTM D975", limit_um=520.0),
    SpecLimit(name="Worldwide Fuel Charter", limit_um=400.0),
)


class ScarInput(BaseModel):
    """What the operator measures after a test.

    Air temperature is given either as a mean (``air_temperature_c``) or as start and end
    readings (both); relative humidity as start and end readings.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    scar_x_um: float = Field(..., gt=0, lt=2000, description="scar axis across the stroke, µm")
    scar_y_um: float = Field(..., gt=0, lt=2000, description="scar axis along the stroke, µm")
    air_temperature_c: float | None = Field(
        default=None, ge=-20, le=50, description="mean lab air temperature, °C"
    )
    air_temperature_start_c: float | None = Field(
        default=None, ge=-20, le=50, description="lab air temperature at the start, °C"
    )
    air_temperature_end_c: float | None = Field(
        default=None, ge=-20, le=50, description="lab air temperature at the end, °C"
    )
    relative_humidity_start_pct: float = Field(..., ge=0, le=100, description="lab RH, %")
    relative_humidity_end_pct: float = Field(..., ge=0, le=100, description="lab RH, %")
    fluid_temperature_c: float | None = Field(
        default=None, ge=-20, le=150, description="bath temperature recorded for the test, °C"
    )
    ambient_source: Literal["measured", "operator"] | None = Field(
        default=None,
        description="air temperature and RH as the rig recorded them, or the operator's entry",
    )
    scar_source: Literal["measured", "simulated"] | None = Field(
        default=None, description="scar axes measured, or the simulated rig's prediction"
    )

    @model_validator(mode="after")
    def _one_air_temperature_form(self) -> Self:
        start, end = self.air_temperature_start_c, self.air_temperature_end_c
        if self.air_temperature_c is not None:
            if start is not None or end is not None:
                raise ValueError(
                    "give either air_temperature_c or air_temperature_start_c and "
                    "air_temperature_end_c, not both"
                )
        elif start is None or end is None:
            raise ValueError(
                "air temperature missing: give air_temperature_c, or both "
                "air_temperature_start_c and air_temperature_end_c"
            )
        return self

    @property
    def air_temperature_mean_c(self) -> float:
        """Mean lab air temperature, °C."""
        if self.air_temperature_c is not None:
            return self.air_temperature_c
        assert self.air_temperature_start_c is not None
        assert self.air_temperature_end_c is not None
        return (self.air_temperature_start_c + self.air_temperature_end_c) / 2.0

    @property
    def relative_humidity_mean_pct(self) -> float:
        """Mean lab relative humidity, %."""
        return (self.relative_humidity_start_pct + self.relative_humidity_end_pct) / 2.0


def mwsd_um(x_um: float, y_um: float) -> float:
    """Mean wear scar diameter, µm: (x + y) / 2 of the two scar axes in µm."""
    return (x_um + y_um) / 2.0


def saturation_vapour_pressure_kpa(t_c: float) -> float:
    """Saturation vapour pressure over liquid water, kPa, at air temperature ``t_c`` °C.

    Arden Buck equation (Buck 1981, J. Appl. Meteor. 20, 1527; coefficients as revised in
    the Buck Research CR-1A manual, 1996)::

        p_sat = 0.61121 * exp((18.678 - T / 234.5) * (T / (257.14 + T)))   [kPa, T in °C]

    Example: 25 °C -> 3.1685 kPa.
    """
    return 0.61121 * math.exp((18.678 - t_c / 234.5) * (t_c / (257.14 + t_c)))


def absolute_vapour_pressure_kpa(rh_pct: float, t_c: float) -> float:
    """Absolute vapour pressure of the lab air, kPa: RH/100 × p_sat(T).

    ``rh_pct`` (%) and ``t_c`` (°C) are the means of the start and end readings.
    """
    if not 0.0 <= rh_pct <= 100.0:
        raise ValueError(f"relative humidity {rh_pct} % is outside 0-100 %")
    return rh_pct / 100.0 * saturation_vapour_pressure_kpa(t_c)


def ws14_um(mwsd: float, avp: float, hcf_um_per_kpa: float = 60.0) -> float:
    """Humidity-corrected scar WS1.4, µm: MWSD + HCF × (1.4 − AVP).

    ``mwsd`` in µm, ``avp`` in kPa, ``hcf_um_per_kpa`` the humidity correction factor in
    µm/kPa (about 60, unconfirmed).
    """
    return mwsd + hcf_um_per_kpa * (STANDARD_AVP_KPA - avp)


class Verdict(BaseModel):
    """A result read against one specification limit.

    ``within_reproducibility`` is True when |result − limit| ≤ R, None when the recipe gives
    no reproducibility.
    """

    model_config = ConfigDict(extra="forbid")

    spec: str
    limit_um: float
    result_um: float
    result_basis: Literal["ws1.4", "mwsd"]
    passes: bool
    margin_um: float = Field(..., description="limit − result, µm (negative: fails)")
    reproducibility_um: float | None
    within_reproducibility: bool | None
    text: str


def _judge_margin(margin_um: float, reproducibility_um: float | None) -> tuple[bool | None, str]:
    """Whether |margin| ≤ R (None when R is not known), and the words that say so."""
    if reproducibility_um is None:
        return None, "; the method's reproducibility is not known, so the margin is not judged"
    r_txt = f"the method's reproducibility ({reproducibility_um:.0f} µm)"
    if abs(margin_um) <= reproducibility_um:
        return True, f" but lies within {r_txt} of the limit"
    return False, f" by {abs(margin_um):.1f} µm, more than {r_txt}"


def _verdict(
    spec: SpecLimit,
    result_um: float,
    basis: Literal["ws1.4", "mwsd"],
    reproducibility_um: float | None,
) -> Verdict:
    margin = spec.limit_um - result_um
    label = "WS1.4" if basis == "ws1.4" else "MWSD"
    head = (
        f"{label} {result_um:.1f} µm {'passes' if margin >= 0.0 else 'fails'} "
        f"{spec.name} ({spec.limit_um:.0f} µm)"
    )
    within, tail = _judge_margin(margin, reproducibility_um)
    return Verdict(
        spec=spec.name,
        limit_um=spec.limit_um,
        result_um=result_um,
        result_basis=basis,
        passes=margin >= 0.0,
        margin_um=margin,
        reproducibility_um=reproducibility_um,
        within_reproducibility=within,
        text=head + tail,
    )


def verdicts(
    result_um: float,
    reproducibility_um: float | None,
    basis: Literal["ws1.4", "mwsd"] = "mwsd",
    limits: tuple[SpecLimit, ...] = SPEC_LIMITS,
) -> list[Verdict]:
    """Read ``result_um`` (µm) against each limit, with reproducibility R (µm) if known."""
    return [_verdict(spec, result_um, basis, reproducibility_um) for spec in limits]


class ResultCorrection(BaseModel):
    """A stored result that was replaced: its record as it was, who replaced it and when."""

    model_config = ConfigDict(extra="ignore")

    replaced_at: float = Field(..., description="unix time of the correction, s")
    replaced_by: str = Field(..., description="who entered the new value")
    entered_by: str = Field("", description="who had entered the old value")
    mwsd_um: float
    result_um: float
    scar_x_um: float
    scar_y_um: float


class ResultRecord(BaseModel):
    """Everything derived from a scar measurement under a recipe; JSON-storable.

    Raw inputs, mean RH and air temperature and AVP are kept with every result, whether or
    not the recipe applies the humidity correction.
    """

    model_config = ConfigDict(extra="forbid")

    recipe_name: str
    recipe_edition: str
    inputs: ScarInput
    mwsd_um: float
    air_temperature_mean_c: float
    relative_humidity_mean_pct: float
    saturation_vapour_pressure_kpa: float
    avp_kpa: float
    vapour_pressure_formula: str = VAPOUR_PRESSURE_FORMULA
    humidity_correction: Literal["ws1.4", "none"]
    hcf_um_per_kpa: float | None = Field(..., description="HCF used, µm/kPa (None: no WS1.4)")
    ws14_um: float | None = Field(..., description="None when the recipe asks for no correction")
    result_um: float = Field(..., description="the value judged: WS1.4 or MWSD, µm")
    result_basis: Literal["ws1.4", "mwsd"]
    reproducibility_um: float | None
    verdicts: list[Verdict] = Field(
        default_factory=list, description="empty unless ``standard_result``"
    )
    warnings: list[str] = Field(default_factory=list)
    standard_result: bool = Field(
        False, description="the run conforms to a standard method, so the verdicts apply"
    )
    reason: str = Field("", description="why it is not a standard result, in words")
    entered_by: str = Field("", description="who entered the scar")
    entered_at: float | None = Field(None, description="unix time of the entry, s")
    history: list[ResultCorrection] = Field(
        default_factory=list, description="earlier values this result replaced, oldest first"
    )


def compute_result(scar: ScarInput, recipe: Recipe) -> ResultRecord:
    """MWSD, AVP, WS1.4 (if the recipe's humidity_correction is 'ws1.4') and verdicts."""
    mwsd = mwsd_um(scar.scar_x_um, scar.scar_y_um)
    t_air = scar.air_temperature_mean_c
    rh = scar.relative_humidity_mean_pct
    avp = absolute_vapour_pressure_kpa(rh, t_air)
    ws14: float | None = None
    basis: Literal["ws1.4", "mwsd"] = "mwsd"
    if recipe.humidity_correction == "ws1.4":
        ws14 = ws14_um(mwsd, avp, recipe.hcf_um_per_kpa)
        basis = "ws1.4"
    result = ws14 if ws14 is not None else mwsd

    warnings: list[str] = []
    if recipe.min_lab_rh_pct is not None and rh < recipe.min_lab_rh_pct:
        warnings.append(
            f"mean lab RH {rh:.1f} % is below the {recipe.min_lab_rh_pct:.0f} % that "
            f"{recipe.standard} asks for"
        )
    if scar.fluid_temperature_c is not None:
        bands = {c.band("fluid_temperature_c") for c in recipe.conditions} - {None}
        for low, high in sorted(b for b in bands if b is not None):
            if not low <= scar.fluid_temperature_c <= high:
                warnings.append(
                    f"fluid temperature {scar.fluid_temperature_c:g} °C is outside the "
                    f"recipe's band {low:g}-{high:g} °C"
                )
    if recipe.reproducibility_um is None:
        warnings.append("the recipe gives no reproducibility; verdict margins are not judged")

    return ResultRecord(
        recipe_name=recipe.name,
        recipe_edition=recipe.edition,
        inputs=scar,
        mwsd_um=mwsd,
        air_temperature_mean_c=scar.air_temperature_mean_c,
        relative_humidity_mean_pct=scar.relative_humidity_mean_pct,
        saturation_vapour_pressure_kpa=saturation_vapour_pressure_kpa(t_air),
        avp_kpa=avp,
        humidity_correction=recipe.humidity_correction,
        hcf_um_per_kpa=recipe.hcf_um_per_kpa if ws14 is not None else None,
        ws14_um=ws14,
        result_um=result,
        result_basis=basis,
        reproducibility_um=recipe.reproducibility_um,
        verdicts=verdicts(result, recipe.reproducibility_um, basis),
        warnings=warnings,
    )


#: The standards whose results are read against the fuel specifications.
LUBRICITY_STANDARDS: frozenset[str] = frozenset({"ISO 12156-1", "ASTM D6079"})


def standard_status(
    *,
    recipe: Recipe | None,
    outcome: str,
    outcome_reason: str | None,
    conformance_status: str | None,
    conformance_notes: list[str] | tuple[str, ...] = (),
    standard_method: bool = True,
    non_standard_reason: str = "",
) -> tuple[bool, str]:
    """Whether a run gives a standard result, and if not, why (in words).

    Standard: a lubricity standard's recipe, run to completion at the method's settings
    (no engineering changes), with conformance ``conforming`` (every band held, full
    duration).
    """
    reasons: list[str] = []
    if recipe is None:
        reasons.append("the run follows no method (custom settings)")
    elif recipe.standard not in LUBRICITY_STANDARDS:
        reasons.append(f"{recipe.title} is not a lubricity standard")
    if outcome != "completed":
        why = f" ({outcome_reason})" if outcome_reason else ""
        reasons.append(f"the run did not complete: it {outcome}{why}")
    if not standard_method:
        reasons.append(
            "engineering settings were changed from the method"
            + (f": {non_standard_reason}" if non_standard_reason else "")
        )
    if recipe is not None and recipe.standard in LUBRICITY_STANDARDS:
        if conformance_status is None:
            reasons.append("conformance to the method was not checked")
        elif conformance_status != "conforming":
            words = "did not conform" if conformance_status == "non_conforming" else "is incomplete"
            note = f" ({'; '.join(conformance_notes)})" if conformance_notes else ""
            reasons.append(f"the run {words} to the method{note}")
    return (not reasons, "; ".join(reasons))
