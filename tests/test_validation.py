"""Tuning at Table IV and the section IV validation (server/offline/tuning.py, validation.py)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from server.controllers.gains import ControllerKind
from server.offline import analysis
from server.offline.simulate import SimulationSpec, run_simulation
from server.offline.tuning import (
    DAC_KI_GRID,
    DAC_KP_GRID,
    DAC_MAX_REL_ERROR,
    DAC_MAX_REL_OFFSET,
    DAC_OFFSET_GRID,
    PI_MAX_RIPPLE,
    PI_MAX_THD,
    PI_MAX_VOLTAGE_SHARE,
    TABLE_IV_AMPLITUDE_UM,
    TABLE_IV_FREQUENCY_HZ,
    TuningReport,
    dac_violations,
    figures_of,
    pi_violations,
    sweep_pr,
    tune_dac,
    tune_pi,
)
from server.offline.validation import (
    PAPER_DAC_MAX_ERROR,
    envelope_oscillation,
    equivalent_plant,
    run_validation,
)
from server.params import PlantParams

VBUS = 42.0


@pytest.fixture(scope="module")
def tuning() -> TuningReport:
    return TuningReport(
        dac=tune_dac(), pi=tune_pi(), pr=sweep_pr(ki_grid=(1e4, 5e4), duration_s=5.0)
    )


def _rerun(kind: ControllerKind, gains: dict[str, float]) -> Any:
    spec = SimulationSpec(
        controller=kind,
        gains=gains,
        frequency_hz=TABLE_IV_FREQUENCY_HZ,
        amplitude_um=TABLE_IV_AMPLITUDE_UM,
        normal_force_n=6.0,
        duration_s=1.5,
    )
    return figures_of(run_simulation(spec))


def test_dac_tuning_meets_its_criterion(tuning: TuningReport) -> None:
    t = tuning.dac
    assert len(t.grid) == len(DAC_KP_GRID) * len(DAC_KI_GRID) * len(DAC_OFFSET_GRID)
    assert t.best is not None and t.tuned
    assert t.gains == t.best.gains
    f = t.best.figures
    assert (
        f["rel_amplitude_error"] is not None and abs(f["rel_amplitude_error"]) < DAC_MAX_REL_ERROR
    )
    assert f["rel_offset"] is not None and abs(f["rel_offset"]) < DAC_MAX_REL_OFFSET
    assert f["max_abs_voltage_v"] < VBUS
    assert f["t_converge_s"] is not None
    # the winner is the fastest feasible point
    feasible = [p for p in t.grid if p.feasible]
    assert all(
        p.figures["t_converge_s"] is not None and p.figures["t_converge_s"] >= f["t_converge_s"]
        for p in feasible
    )
    # violations are what the figures say
    for p in t.grid:
        assert p.violations == dac_violations(p.figures, VBUS)
    # and a fresh run with the chosen gains reproduces the figures (deterministic model)
    again = _rerun(ControllerKind.DAC, t.gains)
    assert again["rel_amplitude_error"] == pytest.approx(f["rel_amplitude_error"], abs=1e-12)
    assert again["t_converge_s"] == f["t_converge_s"]


def test_pi_tuning_meets_its_criterion(tuning: TuningReport) -> None:
    t = tuning.pi
    assert t.best is not None
    f = t.best.figures
    assert f["max_abs_voltage_v"] < PI_MAX_VOLTAGE_SHARE * VBUS
    assert f["thd"] is not None and f["thd"] < PI_MAX_THD
    assert f["envelope_ripple"] is not None and f["envelope_ripple"] < PI_MAX_RIPPLE
    assert f["rel_amplitude_error"] is not None
    feasible = [p for p in t.grid if p.feasible]
    assert all(
        abs(p.figures["rel_amplitude_error"] or math.inf) >= abs(f["rel_amplitude_error"])
        for p in feasible
    )
    for p in t.grid:
        assert p.violations == pi_violations(p.figures, VBUS)
    # The ripple constraint matters: some points pass THD and voltage but limit-cycle.
    assert any(
        p.violations and all(v.startswith("envelope ripple") for v in p.violations) for p in t.grid
    )
    again = _rerun(ControllerKind.PI, t.gains)
    assert again["rel_amplitude_error"] == pytest.approx(f["rel_amplitude_error"], abs=1e-12)


def test_pr_sweep_uses_the_papers_kp(tuning: TuningReport) -> None:
    t = tuning.pr
    assert [p.gains["kp"] for p in t.grid] == [10.0, 10.0]
    assert [p.gains["ki"] for p in t.grid] == [1e4, 5e4]
    assert len(t.notes) == 2 and all("amplitude" in n for n in t.notes)
    assert t.gains["kp"] == 10.0


def test_envelope_oscillation_measures_a_damped_beat() -> None:
    t = np.arange(0.0, 30.0, 0.01)
    target = 200.0
    a = target * (1.0 + 0.3 * np.exp(-t / 4.0) * np.cos(2 * np.pi * t / 5.0))
    env = envelope_oscillation(list(t), list(a), target, band=0.005)
    assert env["beat_period_s"] == pytest.approx(5.0, rel=0.02)
    assert env["decay_tau_s"] == pytest.approx(4.0, rel=0.1)


def test_equivalent_plant_adds_the_friction_to_k_and_c() -> None:
    p = PlantParams()
    k_eq, c_eq = 9.3e4, 58.0
    lhs = np.polyadd(analysis.characteristic_polynomial(p), np.polymul([p.L, p.R], [c_eq, k_eq]))
    rhs = analysis.characteristic_polynomial(equivalent_plant(p, k_eq, c_eq))
    assert np.allclose(lhs, rhs, rtol=1e-12)


def _no_nan(text: str) -> Any:
    def bad(name: str) -> None:
        raise AssertionError(f"non-finite {name} in JSON")

    return json.loads(text, parse_constant=bad)


def test_quick_validation_writes_outputs_that_agree(tmp_path: Path, tuning: TuningReport) -> None:
    out = tmp_path / "out"
    md = tmp_path / "docs" / "validation.md"
    res = run_validation(out, md, quick=True, tuning=tuning, echo=None)
    html = (out / "validation.html").read_text()
    assert "plotly" in html.lower() and len(html) > 1_000_000  # plotly.js inline: offline
    data = _no_nan((out / "validation.json").read_text())
    assert set(data) >= {"meta", "tuning", "table_iii", "fig9", "fig14", "analysis", "claims"}
    assert data["meta"]["quick"] is True
    rows = data["table_iii"]["rows"]
    assert len(rows) == 2 * 2 * 3  # conditions x loads x (DAC Hamming, DAC rect, PI)
    for r in rows:
        for key in (
            "rel_amplitude_error",
            "rel_offset",
            "thd",
            "t_converge_s",
            "max_abs_voltage_v",
        ):
            assert key in r
    dac = [r for r in rows if r["variant"] == "dac_hamming" and r["normal_force_n"] == 6.0]
    claims = {c["id"]: c for c in data["claims"]}
    assert {"dac_error", "offsets", "pi_trend", "pr_unstable", "thd", "dac_10n"} <= set(claims)
    c = claims["dac_error"]
    worst = max(abs(r["rel_amplitude_error"]) for r in dac)
    assert c["measured"]["worst_abs_rel_error_hamming"] == pytest.approx(worst)
    assert worst < PAPER_DAC_MAX_ERROR and c["verdict"] == "reproduced"
    # the DAC meets the tuning limits at the conditions it was not tuned for, too
    for r in [r for r in rows if r["controller"] == "dac"]:
        assert abs(r["rel_amplitude_error"]) < DAC_MAX_REL_ERROR
        assert r["t_converge_s"] is not None
    # the JSON agrees with the returned dict and the markdown quotes the tuned gains
    assert data["tuning"]["dac"]["gains"] == res["tuning"]["dac"]["gains"]
    text = md.read_text()
    g = tuning.dac.gains
    assert f"kp = {g['kp']:g}, ki = {g['ki']:g}, kpb = {g['kpb']:g}" in text
    for cid in claims:
        assert f"(`{cid}`)" in text
    # the friction-free PR diverges (trips the travel guard), as the linear analysis says
    assert data["fig9"]["runs"]["pr_friction_free"]["figures"]["tripped"] is True
