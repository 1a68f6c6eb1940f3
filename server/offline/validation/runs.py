"""The validation runs: Table III conditions, Fig. 9 and Fig. 14 (each a simulation from
standstill)."""

from __future__ import annotations

from collections.abc import Sequence

from server.controllers.gains import ControllerKind
from server.offline.simulate import SimulationResult, SimulationSpec, run_simulation
from server.offline.tuning import (
    PR_KP,
    TuningReport,
    figures_of,
)
from server.offline.validation.conditions import (
    CONDITION_DURATION_S,
    FIG9_AMPLITUDE_UM,
    FIG9_FREQUENCY_HZ,
    PR_FREE_DURATION_S,
    PR_FREE_TRAVEL_LIMIT_UM,
    VARIANTS,
    Condition,
    Variant,
    friction_free_plant,
)
from server.offline.validation.shapes import Fig9, Fig9Run, FreePrRun, LinEntry, PrRun, TableRow
from server.offline.validation.signals import (
    amplitude_trace,
    envelope_oscillation,
    equivalent_plant,
    friction_linearisation,
    pi_linear_error,
    pi_sensitivity,
    pr_linear_envelope,
    settle_time,
)
from server.params import LoadSplit, PlantParams


def run_condition(
    variant: Variant,
    gains: dict[str, float],
    cond: Condition,
    normal_force_n: float,
    duration_s: float = CONDITION_DURATION_S,
) -> tuple[TableRow, SimulationResult]:
    """One Table III run; returns its row (units in the names) and the result."""
    spec = SimulationSpec(
        controller=variant.controller,
        gains=gains,
        frequency_hz=cond.frequency_hz,
        amplitude_um=cond.amplitude_um,
        normal_force_n=normal_force_n,
        duration_s=duration_s,
        window=variant.window,
    )
    res = run_simulation(spec)
    fig = figures_of(res)
    row: TableRow = {
        "variant": variant.name,
        "controller": variant.controller.value,
        "window": variant.window if variant.controller is ControllerKind.DAC else None,
        "frequency_hz": cond.frequency_hz,
        "amplitude_um": cond.amplitude_um,
        "normal_force_n": normal_force_n,
        "amplitude_measured_um": res.summary.get("amplitude_um"),
        **fig,
    }
    return row, res


def _linearisation(
    tuning: TuningReport, res: SimulationResult, pi_row: TableRow, normal_force_n: float
) -> LinEntry:
    """Friction linearisation of a DAC steady state and the linear PI and PR predictions."""
    cond_hz, cond_um = res.spec.frequency_hz, res.spec.amplitude_um
    fl = friction_linearisation(res)
    peq = equivalent_plant(res.spec.plant, fl["k_eq_n_per_m"], fl["c_eq_ns_per_m"])
    kp, ki = tuning.pi.gains["kp"], tuning.pi.gains["ki"]
    pr_ki = tuning.pr.gains["ki"]
    return {
        "frequency_hz": cond_hz,
        "amplitude_um": cond_um,
        "normal_force_n": normal_force_n,
        **fl,
        "pi_linear_error": pi_linear_error(peq, cond_hz, kp, ki),
        "pi_sensitivity_harmonics_2_4": [
            pi_sensitivity(peq, h * cond_hz, kp, ki) for h in (2, 3, 4)
        ],
        "pr": pr_linear_envelope(peq, cond_hz, PR_KP, pr_ki),
        "pr_friction_free": pr_linear_envelope(res.spec.plant, cond_hz, PR_KP, pr_ki),
        "pi_simulated_error": pi_row["rel_amplitude_error"],
    }


def run_table_iii(
    tuning: TuningReport,
    conditions: Sequence[Condition],
    loads_n: Sequence[float],
    duration_s: float,
) -> tuple[list[TableRow], list[LinEntry]]:
    """All Table III runs; returns (rows, friction linearisation + linear predictions)."""
    rows: list[TableRow] = []
    lin: list[LinEntry] = []
    gains = {
        ControllerKind.DAC: tuning.dac.gains,
        ControllerKind.PI: tuning.pi.gains,
    }
    for load in loads_n:
        for cond in conditions:
            by_variant = {}
            for var in VARIANTS:
                row, res = run_condition(var, gains[var.controller], cond, load, duration_s)
                rows.append(row)
                by_variant[var.name] = row, res
            lin.append(
                _linearisation(tuning, by_variant["dac_hamming"][1], by_variant["pi"][0], load)
            )
    return rows, lin


def _pr_run(
    frequency_hz: float,
    gains: dict[str, float],
    duration_s: float,
    plant: PlantParams | None = None,
    split: LoadSplit | None = None,
    travel_limit_um: float | None = None,
) -> PrRun:
    spec = SimulationSpec(
        controller=ControllerKind.PR,
        gains=gains,
        frequency_hz=frequency_hz,
        amplitude_um=FIG9_AMPLITUDE_UM,
        duration_s=duration_s,
        travel_limit_um=travel_limit_um,
        plant=plant or PlantParams(),
        split=split or LoadSplit(),
    )
    res = run_simulation(spec)
    trace = amplitude_trace(res)
    return {
        "frequency_hz": frequency_hz,
        "gains": dict(gains),
        "figures": figures_of(res),
        "summary": res.summary,
        "trace": trace,
        "envelope": envelope_oscillation(trace["t_s"], trace["amplitude_um"], FIG9_AMPLITUDE_UM),
    }


def _fig9_run(kind: ControllerKind, gains: dict[str, float], duration_s: float) -> Fig9Run:
    res = run_simulation(
        SimulationSpec(
            controller=kind,
            gains=gains,
            frequency_hz=FIG9_FREQUENCY_HZ,
            amplitude_um=FIG9_AMPLITUDE_UM,
            duration_s=duration_s,
        )
    )
    return {
        "gains": dict(gains),
        "figures": figures_of(res),
        "summary": res.summary,
        "trace": amplitude_trace(res),
        "settle_s": settle_time(res),
    }


def run_fig9(tuning: TuningReport, duration_s: float) -> Fig9:
    """Fig. 9 (50 Hz / 200 µm from standstill): DAC, PI, PR and PR on the friction-free plant."""
    plant, split = friction_free_plant()
    free_s = min(duration_s, PR_FREE_DURATION_S)
    free = _pr_run(
        FIG9_FREQUENCY_HZ, tuning.pr.gains, free_s, plant, split, PR_FREE_TRAVEL_LIMIT_UM
    )
    # Ideal (friction-free) growth rate of the PR pair with these gains, 1/s.
    gains = tuning.pr.gains
    linear = pr_linear_envelope(plant, FIG9_FREQUENCY_HZ, gains["kp"], gains["ki"])
    free_run: FreePrRun = {
        **free,
        "plant": plant.model_dump(),
        "travel_limit_um": PR_FREE_TRAVEL_LIMIT_UM,
        "linear": linear,
    }
    return {
        "frequency_hz": FIG9_FREQUENCY_HZ,
        "amplitude_um": FIG9_AMPLITUDE_UM,
        "duration_s": duration_s,
        "runs": {
            "dac": _fig9_run(ControllerKind.DAC, tuning.dac.gains, duration_s),
            "pi": _fig9_run(ControllerKind.PI, tuning.pi.gains, duration_s),
            "pr": _pr_run(FIG9_FREQUENCY_HZ, tuning.pr.gains, duration_s),
            "pr_friction_free": free_run,
        },
    }


def run_fig14(tuning: TuningReport, frequencies: Sequence[float], duration_s: float) -> list[PrRun]:
    """PR at 200 µm at several frequencies (the paper's Fig. 14) with the selected gains."""
    return [_pr_run(f, tuning.pr.gains, duration_s) for f in frequencies]
