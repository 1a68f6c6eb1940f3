"""A run's conformance to its recipe condition, from its per-cycle metrics and its checklist.

Series judged: amplitude (µm), normal force (N) and fluid temperature (°C) per cycle, as
measured; the cycles count from motion start, so the bath is judged from there. The fluid
temperature of a cycle is the rig's slow reading at its end; a rig without a temperature
channel gives NaN, the series is left out and the report marks it ``not_measured`` (status
``incomplete``) rather than pretending. The frequency is the drive's set-point: the
controller's reference fixes the oscillation frequency, and the rig has no independent
frequency measurement, which the report says. The recipe's settle time is counted from the
end of the soft-start ramp (``spec.ramp_s``).

The operator's checklist (``spec.checklist``, stored with the run) gives the pipetted fluid
volume (judged against its band), the specimens cleaned and mounted (each must be confirmed)
and the lab RH (judged against the recipe's ``min_lab_rh_pct`` when it has one).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from server.model.cycles import CycleBatch, CycleMetrics
from server.recipes import (
    ConformanceReport,
    ParameterConformance,
    Recipe,
    conformance,
    load_builtin_recipes,
)
from server.spec import Checklist, TestSpec


def run_conformance(
    spec: TestSpec, cycles: Sequence[CycleMetrics], recipes: dict[str, Recipe] | None = None
) -> ConformanceReport | None:
    """Conformance report, or None when the run has no (known) recipe."""
    if spec.recipe is None:
        return None
    recipes = recipes if recipes is not None else load_builtin_recipes()
    recipe = recipes.get(spec.recipe)
    if recipe is None:
        return None
    index = spec.recipe_condition or 0
    if index >= len(recipe.conditions):
        return None
    cond = recipe.conditions[index]
    cols = CycleBatch.from_rows(cycles).columns
    t = cols["t_s"]
    values = {
        "amplitude_um": cols["amplitude_um"],
        "normal_force_n": cols["normal_force_n"],
        "frequency_hz": np.full(t.size, spec.frequency_hz),
    }
    temp = cols["fluid_temperature_c"]
    if temp.size and np.all(np.isfinite(temp)):
        values["fluid_temperature_c"] = temp
    setup = {}
    if spec.checklist is not None:
        setup["fluid_volume_ml"] = spec.checklist.fluid_volume_ml
    # the recipe's settle time counts from the end of the soft start ramp
    report = conformance(cond, t, values, spec.ramp_s + recipe.settle_s, setup_values=setup)
    report.notes.append(
        "frequency_hz is the drive set-point (the reference fixes the oscillation frequency; "
        "the rig has no independent frequency measurement)"
    )
    if "fluid_temperature_c" in values:
        report.notes.append("fluid_temperature_c: the bath reading at each cycle's end")
    if spec.checklist is not None:
        report = _with_checklist(report, spec.checklist, recipe)
    return report


def _item(
    parameter: str,
    ok: bool | None,
    note: str,
    *,
    unit: str = "",
    value: float | None = None,
    lower: float | None = None,
) -> ParameterConformance:
    """A checklist item as a report row (``value`` the operator's reading, in ``nominal``)."""
    status = "not_measured" if ok is None else ("in_band" if ok else "out_of_band")
    return ParameterConformance(
        parameter=parameter, unit=unit, nominal=value, lower=lower, status=status, note=note
    )


def _with_checklist(
    report: ConformanceReport, checklist: Checklist, recipe: Recipe
) -> ConformanceReport:
    """The report with the operator's confirmations as items, and its status re-judged."""
    items = [
        _item("specimens_cleaned", checklist.specimens_cleaned, "operator checklist"),
        _item("specimens_mounted", checklist.specimens_mounted, "operator checklist"),
    ]
    if recipe.min_lab_rh_pct is not None:
        rh = checklist.lab_rh_pct
        items.append(
            _item(
                "lab_rh_pct",
                None if rh is None else rh >= recipe.min_lab_rh_pct,
                "operator checklist: lab RH against the recipe's minimum",
                unit="%",
                value=rh,
                lower=recipe.min_lab_rh_pct,
            )
        )
    params = [*report.parameters, *items]
    notes = list(report.notes)
    left = [i.parameter for i in items if i.status == "out_of_band"]
    unchecked = [i.parameter for i in items if i.status == "not_measured"]
    notes.extend(f"{p} not confirmed" for p in left)
    if unchecked:
        notes.append(f"not checked: {', '.join(unchecked)}; the run cannot be called conforming")
    status = report.status
    if left:
        status = "non_conforming"
    elif unchecked and status == "conforming":
        status = "incomplete"
    return report.model_copy(
        update={
            "parameters": params,
            "notes": notes,
            "status": status,
            "conforming": status == "conforming",
        }
    )
