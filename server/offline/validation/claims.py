"""The paper's claims, one function each: text, verdict, the measured numbers and why.

Verdicts come from the numbers (thresholds are the paper's); the explanations quote them.
Every function takes the run's results (:class:`ClaimInput`) and returns a :class:`Claim`.
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Callable
from dataclasses import asdict, dataclass
from functools import cached_property
from typing import Any, TypedDict, cast

from server.devices.sim.plant import load_factor, plant_vector
from server.offline.validation.conditions import (
    FIG9_AMPLITUDE_UM,
    FIG9_FREQUENCY_HZ,
    PAPER_DAC_MAX_ERROR,
    PAPER_MAX_OFFSET,
    PR_FREE_TRAVEL_LIMIT_UM,
)
from server.offline.validation.fmt import (
    abs_max,
    count,
    grid_errors,
    max_of,
    num,
    pct,
    select,
    trends,
    verdict,
)
from server.offline.validation.shapes import ClaimJson, Fig9Runs, LinEntry, RunResults, TableRow
from server.offline.validation.signals import equivalent_plant, pi_closed_loop_max_real
from server.params import LoadSplit, PlantParams


@dataclass(frozen=True)
class Claim:
    """One claim of the paper: id, the paper's words, verdict, measured numbers, why.

    ``measured`` is free-form (each claim quotes its own numbers, units in the keys).
    """

    id: str
    paper: str
    verdict: str
    measured: dict[str, Any]
    why: str

    def as_dict(self) -> ClaimJson:
        """JSON form (as stored in validation.json)."""
        return cast(ClaimJson, asdict(self))


@dataclass
class ClaimInput:
    """What the claims read from the validation result, with the selections they share."""

    result: RunResults

    @cached_property
    def rows(self) -> list[TableRow]:
        return list(self.result["table_iii"]["rows"])

    @cached_property
    def lin(self) -> list[LinEntry]:
        return list(self.result["table_iii"]["friction_linearisation"])

    @cached_property
    def loads(self) -> list[float]:
        return sorted({r["normal_force_n"] for r in self.rows})

    @cached_property
    def base_load(self) -> float:
        return self.loads[0] if self.loads else 6.0

    @cached_property
    def n_cond(self) -> int:
        return len({(r["frequency_hz"], r["amplitude_um"]) for r in self.rows})

    @cached_property
    def lin6(self) -> list[LinEntry]:
        return [e for e in self.lin if e["normal_force_n"] == self.base_load]

    @cached_property
    def dh(self) -> list[TableRow]:
        return select(self.rows, "dac_hamming", self.base_load)

    @cached_property
    def dr(self) -> list[TableRow]:
        return select(self.rows, "dac_rect", self.base_load)

    @cached_property
    def pi6(self) -> list[TableRow]:
        return select(self.rows, "pi", self.base_load)

    @cached_property
    def amps(self) -> list[float]:
        return sorted({r["amplitude_um"] for r in self.rows})

    @cached_property
    def freqs(self) -> list[float]:
        return sorted({r["frequency_hz"] for r in self.rows})

    @cached_property
    def runs(self) -> Fig9Runs:
        return self.result["fig9"]["runs"]

    @cached_property
    def worst_h(self) -> float | None:
        """Worst |relative amplitude error| of DAC (Hamming) at the base load."""
        return abs_max(self.dh, "rel_amplitude_error")

    @cached_property
    def res_hz(self) -> list[float]:
        """Resonances of the friction-linearised plant at the base load, Hz."""
        return [e["resonance_hz"] for e in self.lin6]


def claim_fig9(c: ClaimInput) -> Claim:
    """Fig. 9: DAC converges, PI has a steady-state error."""
    runs = c.result["fig9"]["runs"]
    f_dac, f_pi = runs["dac"]["figures"], runs["pi"]["figures"]
    e_dac, e_pi = f_dac["rel_amplitude_error"], f_pi["rel_amplitude_error"]
    ok0 = (
        e_dac is not None
        and abs(e_dac) < PAPER_DAC_MAX_ERROR
        and f_dac["t_converge_s"] is not None
        and e_pi is not None
        and abs(e_pi) > 0.01
    )
    return Claim(
        "fig9",
        "Fig. 9 (simulation, 50 Hz / 200 µm from standstill): DAC converges to the desired "
        "amplitude; PI keeps a steady-state amplitude error.",
        verdict(ok0),
        {
            "dac_rel_error": e_dac,
            "dac_t_converge_s": f_dac["t_converge_s"],
            "pi_rel_error": e_pi,
            "pi_t_converge_s": f_pi["t_converge_s"],
            "pi_settle_s": runs["pi"]["settle_s"],
        },
        f"DAC settles within ±1 % after {num(f_dac['t_converge_s'], '.3f')} s and ends at "
        f"{pct(e_dac, 4)}; PI settles (±1 % of its own final amplitude) after "
        f"{num(runs['pi']['settle_s'], '.3f')} s but at {pct(e_pi, 1)}. PI regulates the "
        "instantaneous position error against a moving sine, so a finite loop gain at the "
        "drive frequency leaves an amplitude (and phase) error; DAC's integrator acts on the "
        "amplitude error itself.",
    )


def claim_dac_error(c: ClaimInput) -> Claim:
    """1. DAC error < 0.5 % in all 16."""
    worst_h = abs_max(c.dh, "rel_amplitude_error")
    worst_r = abs_max(c.dr, "rel_amplitude_error")
    tripped = any(r["tripped"] for r in c.dh)
    ok1 = None if worst_h is None else (worst_h < PAPER_DAC_MAX_ERROR and not tripped)
    return Claim(
        "dac_error",
        "DAC relative amplitude error < 0.5 % in all 16 conditions (Figs. 16, 23).",
        verdict(ok1),
        {
            "conditions": c.n_cond,
            "normal_force_n": c.base_load,
            "worst_abs_rel_error_hamming": worst_h,
            "worst_abs_rel_error_rect": worst_r,
            "max_t_converge_s_hamming": max_of(c.dh, "t_converge_s"),
            "max_t_converge_s_rect": max_of(c.dr, "t_converge_s"),
        },
        f"Worst |error| over {c.n_cond} conditions at {c.base_load:g} N: "
        f"{pct(worst_h, 4).lstrip('+')} (Hamming), {pct(worst_r, 4).lstrip('+')} (rect); "
        f"slowest convergence {num(max_of(c.dh, 't_converge_s'), '.3f')} s (Hamming), "
        f"{num(max_of(c.dr, 't_converge_s'), '.3f')} s (rect). The amplitude regulator "
        "integrates the amplitude error, so the steady error is zero up to what the estimator "
        "sees: the 0.5 µm encoder steps and, with the Hamming window of eq. (18), the "
        "leakage of the offset and the 2nd harmonic into the windowed amplitude. The "
        "simulation has no sensor noise, drift or friction change during a run, so the margin "
        "to 0.5 % is far larger than an experiment can show.",
    )


def claim_offsets(c: ClaimInput) -> Claim:
    """2. Offsets < 1 %."""
    off = {v: abs_max(select(c.rows, v), "rel_offset") for v in ("dac_hamming", "dac_rect", "pi")}
    vals = [v for v in off.values() if v is not None]
    ok2 = None if not vals else max(vals) < PAPER_MAX_OFFSET
    return Claim(
        "offsets",
        "Relative offsets < 1 % for both PI and DAC (section IV-D).",
        verdict(ok2),
        {f"worst_abs_rel_offset_{k}": v for k, v in off.items()} | {"loads_n": c.loads},
        f"Worst |offset| over all runs and loads: DAC Hamming "
        f"{pct(off['dac_hamming'], 3).lstrip('+')}, DAC rect "
        f"{pct(off['dac_rect'], 3).lstrip('+')}, PI {pct(off['pi'], 3).lstrip('+')}. The "
        "friction model is symmetric in v and every run starts at rest at x = 0, so only the "
        "start transient creates an offset; the PI integrator and the DAC offset compensator "
        "remove it.",
    )


def _pi_pole_real_parts(pi_g: dict[str, float], lin6: list[LinEntry]) -> tuple[float, list[float]]:
    """Largest PI closed-loop pole real part (1/s): friction-free, and per linearised plant."""
    free_re = pi_closed_loop_max_real(PlantParams(), pi_g["kp"], pi_g["ki"])
    lin_re = [
        pi_closed_loop_max_real(
            equivalent_plant(PlantParams(), e["k_eq_n_per_m"], e["c_eq_ns_per_m"]),
            pi_g["kp"],
            pi_g["ki"],
        )
        for e in lin6
    ]
    return free_re, lin_re


def claim_pi_trend(c: ClaimInput) -> Claim:
    """3. PI error grows with frequency and amplitude, up to 80 % at 60 Hz."""
    pi_errs = grid_errors(c.pi6)
    by_f, by_a = trends(pi_errs, c.freqs, c.amps)
    errs = list(pi_errs.values())
    max60 = max((e for (f, _), e in pi_errs.items() if f == 60.0), default=None)
    grows_f = bool(by_f) and all(v == "increasing" for v in by_f.values())
    grows_a = bool(by_a) and all(v == "increasing" for v in by_a.values())
    lin_dev = max(
        (
            abs(e["pi_linear_error"] - e["pi_simulated_error"])
            for e in c.lin6
            if e["pi_simulated_error"] is not None
        ),
        default=None,
    )
    res_hz = [e["resonance_hz"] for e in c.lin6]
    free_re, lin_re = _pi_pole_real_parts(c.result["tuning"]["pi"]["gains"], c.lin6)
    keq = [e["k_eq_n_per_m"] for e in c.lin6]
    ok3: bool | None = None if not errs else (grows_f and grows_a)
    mixed = [f"{a:g} µm" for a, v in by_f.items() if v == "mixed"]
    return Claim(
        "pi_trend",
        "PI relative error grows with frequency and with amplitude, up to 80 % at 60 Hz "
        "(Figs. 15, 22).",
        verdict(ok3, partly=grows_f or grows_a),
        {
            "abs_error_min": min(errs) if errs else None,
            "abs_error_max": max(errs) if errs else None,
            "abs_error_max_at_60hz": max60,
            "trend_with_frequency_per_amplitude": {str(k): v for k, v in by_f.items()},
            "trend_with_amplitude_per_frequency": {str(k): v for k, v in by_a.items()},
            "linearised_prediction_max_abs_deviation": lin_dev,
            "friction_k_eq_n_per_m_range": [min(keq), max(keq)] if keq else None,
            "linearised_resonance_hz_range": [min(res_hz), max(res_hz)] if res_hz else None,
            "linearised_pi_max_pole_real_part": max(lin_re) if lin_re else None,
            "friction_free_pi_max_pole_real_part": free_re,
        },
        (
            f"PI falls short of the target by {pct(min(errs) if errs else None, 1)[1:]} to "
            f"{pct(max(errs) if errs else None, 1)[1:]} at {c.base_load:g} N; at 60 Hz by at "
            f"most {pct(max60, 1)[1:]}, far from 80 %. |error| decreases with frequency at "
            f"{count(by_f, 'decreasing')} amplitudes"
            + (f" (not monotonic at {', '.join(mixed)})" if mixed else "")
            + f" and decreases with amplitude at {count(by_a, 'decreasing')} frequencies: "
            "both trends are opposite to the paper's. Why: at these strokes the model's "
            "friction is mostly a stiff spring. Table I's sigma0 = 1e5 N/m and Fc = 46.5 N give "
            "a bristle travel Fc/sigma0 = 465 µm, more than the 100-250 µm amplitudes, so the "
            "contact stays largely in pre-sliding. The first-harmonic linearisation of the "
            f"simulated friction force gives k_eq = {num(min(keq) if keq else None, '.3g')} to "
            f"{num(max(keq) if keq else None, '.3g')} N/m; with it the shaft resonates at "
            f"{num(min(res_hz) if res_hz else None, '.3g')}-"
            f"{num(max(res_hz) if res_hz else None, '.3g')} Hz, so the plant gain, the PI "
            "loop gain and |T(jw)| all rise from 30 Hz towards 60 Hz. The linear PI loop on "
            "that equivalent plant reproduces every simulated PI error to within "
            f"{num(100 * lin_dev if lin_dev is not None else None, '.2g')} percentage points "
            "(table in (b)); that loop is stable at every condition "
            f"(largest pole real part {num(max(lin_re) if lin_re else None, '.3g')} 1/s), "
            "while friction-free the same PI gains would be unstable (a pole pair at Re = "
            f"{num(free_re, '.3g')} 1/s): the friction's stiffness is what the tuning at "
            "Table IV relied on. Larger amplitudes slide more (smaller "
            "k_eq), which lowers the resonance and the error a little. The paper's growth "
            "with frequency must come from what this model lacks (e.g. gross sliding of the "
            "real contact, lag of the real drive); the model was not retuned to agree."
        ),
    )


def claim_pr_unstable(c: ClaimInput) -> Claim:
    """4. PR unstable."""
    pr = c.runs["pr"]
    free = c.runs["pr_friction_free"]
    pr_err = pr["figures"]["rel_amplitude_error"]
    pr_conv = pr_err is not None and abs(pr_err) < 0.01 and not pr["figures"]["tripped"]
    free_grew = bool(free["figures"]["tripped"]) or (
        (free["summary"].get("amplitude_um") or 0.0) > 2.0 * FIG9_AMPLITUDE_UM
    )
    fig14 = c.result["fig14"]
    f14 = {f"{r['frequency_hz']:g}": r["figures"]["rel_amplitude_error"] for r in fig14}
    f14_conv = [e is not None and abs(e) < 0.01 for e in f14.values()]
    lin50 = [
        e
        for e in c.lin6
        if e["frequency_hz"] == FIG9_FREQUENCY_HZ and e["amplitude_um"] == FIG9_AMPLITUDE_UM
    ]
    pr_lin = lin50[0]["pr"] if lin50 else None
    drifts = [e["pr"]["drift_per_unit_ki"] for e in c.lin6]
    drifts_free = [e["pr_friction_free"]["drift_per_unit_ki"] for e in c.lin6]
    ok4: bool | None = (not pr_conv) and not any(f14_conv)
    env = pr["envelope"]
    free_tau = free["linear"]["predicted_tau_s"]
    return Claim(
        "pr_unstable",
        "PR control makes the loop unstable: the amplitude keeps increasing (Figs. 9, 14).",
        verdict(ok4, partly=free_grew),
        {
            "gains": pr["gains"],
            "fig9_final_rel_error": pr_err,
            "fig9_t_converge_s": pr["figures"]["t_converge_s"],
            "fig9_envelope": env,
            "fig14_final_rel_error": f14,
            "friction_free_tripped": free["figures"]["tripped"],
            "friction_free_summary": {
                k: free["summary"].get(k)
                for k in ("simulated_s", "trip_reason", "max_abs_position_um")
            },
            "friction_free_linear": free["linear"],
            "linearised_at_fig9": pr_lin,
            "linearised_drift_range": [min(drifts), max(drifts)] if drifts else None,
            "friction_free_drift_range": (
                [min(drifts_free), max(drifts_free)] if drifts_free else None
            ),
        },
        (
            "Friction-free (the plant of the paper's root locus), PR with "
            f"kp = {pr['gains']['kp']:g} V/m, ki = {pr['gains']['ki']:g} V/m diverges"
            + (
                f": the amplitude grows until the {PR_FREE_TRAVEL_LIMIT_UM:g} µm travel guard "
                f"trips at t = {num(free['summary'].get('simulated_s'), '.3g')} s"
                if free["figures"]["tripped"]
                else ""
            )
            + f" (linear growth time constant {num(-free_tau if free_tau else None, '.3g')} "
            "s). With Table I's LuGre friction it does not: at 50 Hz / 200 µm it ends at "
            f"{pct(pr_err, 4)} (±1 % from {num(pr['figures']['t_converge_s'], '.3g')} s) "
            f"after an overshoot of {num(max(env['extremes_pct'], default=None), '.3g')} %, "
            f"the envelope swinging with a period of {num(env['beat_period_s'], '.3g')} s "
            f"and decaying with tau {num(env['decay_tau_s'], '.3g')} s. At 200 µm the final "
            "errors are "
            + ", ".join(f"{k} Hz {pct(v, 3)}" for k, v in f14.items())
            + ". Why: the resonant pair moves by ds/dki = -Ks / (2 z), z = P(jw0) + kp Ks. "
            "Friction-free, Re z = Rk + kp Ks - (LC + RM) w0^2 < 0 and any ki > 0 pushes the "
            f"pair right (drift up to {num(max(drifts_free) if drifts_free else None, '.3g')}"
            " 1/s per V/m over Table III). The friction's equivalent stiffness (k_eq near "
            "1e5 N/m, see the PI claim) adds R k_eq to Re z, which turns positive, so the "
            "drift is negative at every condition "
            f"({num(min(drifts) if drifts else None, '.3g')} to "
            f"{num(max(drifts) if drifts else None, '.3g')}). At 50 Hz / 200 µm this "
            f"predicts tau {num(pr_lin['predicted_tau_s'] if pr_lin else None, '.3g')} s and "
            f"a period of {num(pr_lin['predicted_beat_period_s'] if pr_lin else None, '.3g')}"
            " s, close to the simulated envelope. The instability holds for the friction-free "
            "model the paper analyses; in simulation Table I's own friction stabilises PR "
            "(slowly: small ki takes tens of seconds, see the PR sweep)."
        ),
    )


class ThdAtFrequency(TypedDict):
    """THD of PI against DAC at one frequency over the amplitudes (THD and |S| as fractions)."""

    pi_lower_count: int
    n: int
    pi_thd_mean: float | None
    dac_thd_mean: float | None
    pi_sensitivity_3rd_harmonic_mean: float | None


def claim_thd(c: ClaimInput) -> Claim:
    """5. THD: PI lower at 30 Hz, DAC lower at higher frequencies."""
    thd_cmp: dict[str, ThdAtFrequency] = {}
    for f in c.freqs:
        pairs = []
        for a in c.amps:
            p_ = [r for r in c.pi6 if r["frequency_hz"] == f and r["amplitude_um"] == a]
            d_ = [r for r in c.dh if r["frequency_hz"] == f and r["amplitude_um"] == a]
            if p_ and d_ and p_[0]["thd"] is not None and d_[0]["thd"] is not None:
                pairs.append((p_[0]["thd"], d_[0]["thd"]))
        s3 = [e["pi_sensitivity_harmonics_2_4"][1] for e in c.lin6 if e["frequency_hz"] == f]
        thd_cmp[f"{f:g}"] = {
            "pi_lower_count": sum(1 for p, d in pairs if p < d),
            "n": len(pairs),
            "pi_thd_mean": statistics.mean(p for p, _ in pairs) if pairs else None,
            "dac_thd_mean": statistics.mean(d for _, d in pairs) if pairs else None,
            "pi_sensitivity_3rd_harmonic_mean": statistics.mean(s3) if s3 else None,
        }
    at30 = thd_cmp.get("30")
    high = [v for k, v in thd_cmp.items() if float(k) > 30.0 and v["n"]]
    c30 = None if not at30 or not at30["n"] else at30["pi_lower_count"] > at30["n"] / 2
    chigh = None if not high else all(v["pi_lower_count"] < v["n"] / 2 for v in high)
    ok5 = None if c30 is None or chigh is None else (c30 and chigh)
    pi_best = c.result["tuning"]["pi"]["best"]
    pi_thd_iv = pi_best["figures"]["thd"] if pi_best else None
    means = {
        k: (v["pi_thd_mean"], v["dac_thd_mean"])
        for k, v in thd_cmp.items()
        if v["pi_thd_mean"] is not None and v["dac_thd_mean"] is not None
    }
    dac_low = [f"{k} Hz" for k, (p_m, d_m) in means.items() if d_m < p_m]
    pi_low = [f"{k} Hz" for k, (p_m, d_m) in means.items() if p_m < d_m]
    gap_pi = max((100.0 * (d_m - p_m) for p_m, d_m in means.values() if p_m < d_m), default=None)
    return Claim(
        "thd",
        "THD: PI lower than DAC at 30 Hz; DAC lower at higher frequencies (Figs. 24, 25).",
        verdict(ok5, partly=bool(c30) or bool(chigh)),
        {
            "per_frequency": thd_cmp,
            "pi_lower_at_30hz": c30,
            "dac_lower_above_30hz": chigh,
            "dac_lower_mean_at": dac_low,
            "pi_lower_mean_at": pi_low,
            "max_mean_gap_where_pi_lower_pp": gap_pi,
        },
        (
            "PI lower in k of n amplitudes; mean THD PI vs DAC; PI sensitivity |S| at the "
            "3rd harmonic: "
            + "; ".join(
                f"{k} Hz: {v['pi_lower_count']}/{v['n']}, "
                f"{pct(v['pi_thd_mean'], 2)[1:]} vs {pct(v['dac_thd_mean'], 2)[1:]}, "
                f"|S| {num(v['pi_sensitivity_3rd_harmonic_mean'], '.2f')}"
                for k, v in thd_cmp.items()
            )
            + f". DAC has the lower mean THD at {', '.join(dac_low) or 'no frequency'}, PI at "
            f"{', '.join(pi_low) or 'no frequency'}"
            + (f" (there by at most {gap_pi:.2f} percentage points)" if gap_pi is not None else "")
            + ". Why: the symmetric friction makes mostly odd harmonics. Both THDs "
            "fall with frequency because the harmonics move above the "
            f"{num(min(c.res_hz) if c.res_hz else None, '.3g')}-"
            f"{num(max(c.res_hz) if c.res_hz else None, '.3g')} Hz resonance of the "
            "friction-loaded shaft, where G(s) rolls off (at 30 Hz, 2f and 3f bracket it). "
            "DAC adds a pure sine, so at the harmonics the "
            "plant runs open loop. PI feeds them back through S = 1/(1 + C G), and with the "
            "tuned PI |S| > 1 near the resonance. PI therefore amplifies the 3rd harmonic at "
            "30 Hz (90 Hz) by the |S| above. At 50-60 Hz |S| is near 1 and the two THDs nearly "
            "agree; at that level the linear sensitivity does not decide the order (PI runs at "
            "a smaller amplitude, with other friction harmonics). PI's higher THD at 30 Hz "
            f"also matches its tuning: the chosen gains sit close to the 5 % THD limit "
            f"({pct(pi_thd_iv, 2)[1:]} at Table IV). "
            "THD uses harmonics 2-4, as in the paper."
        ),
    )


DAC_10N_PAPER = "DAC still converges with a 10 N normal force (Fig. 20)."
EFFORT_30HZ_PAPER = "PI and DAC need similar control effort at 30 Hz / 200 µm (Fig. 21)."


def _not_evaluated(claim_id: str, paper: str, why: str) -> Claim:
    """A claim this run holds no data for."""
    return Claim(claim_id, paper, verdict(None), {}, why)


def claim_dac_10n(c: ClaimInput) -> Claim:
    """6. DAC convergence at 10 N."""
    high_load = [ld for ld in c.loads if ld > c.base_load]
    if not high_load:
        return _not_evaluated("dac_10n", DAC_10N_PAPER, "No higher load was run.")
    load = high_load[-1]
    d10 = select(c.rows, "dac_hamming", load)
    w10 = abs_max(d10, "rel_amplitude_error")
    o10 = abs_max(d10, "rel_offset")
    t10 = max_of(d10, "t_converge_s")
    conv = all(r["t_converge_s"] is not None for r in d10)
    split = LoadSplit()
    share = split.contact_share(PlantParams())
    lam = load_factor(plant_vector(PlantParams(), split), split.contact_scale(load))
    return Claim(
        "dac_10n",
        DAC_10N_PAPER,
        verdict(conv and w10 is not None and w10 < PAPER_DAC_MAX_ERROR),
        {
            "normal_force_n": load,
            "all_converged": conv,
            "worst_abs_rel_error": w10,
            "worst_abs_rel_offset": o10,
            "max_t_converge_s": t10,
            "contact_share_at_6n": share,
            "friction_level_factor": lam,
        },
        f"At {load:g} N all {len(d10)} DAC runs converge (slowest "
        f"{num(t10, '.3f')} s), worst |error| {pct(w10, 4)[1:]}, worst |offset| "
        f"{pct(o10, 3)[1:]}. In this model the load scales only the ball/plate part "
        f"of the lumped friction ({100 * share:.1f} % of Table I's levels at 6 N, "
        f"mu = {split.contact_mu_ref:g}), so {load:g} N raises the friction "
        f"levels by a factor {lam:.4f}: a mild disturbance that the integrators absorb. "
        "The paper's experiment (other specimen, real contact) is a harder test.",
    )


def claim_dac_trend(c: ClaimInput) -> Claim:
    """7. DAC error decreases as amplitude or frequency increase."""
    d_by_f, d_by_a = trends(grid_errors(c.dh), c.freqs, c.amps)
    dec = [v == "decreasing" for v in list(d_by_f.values()) + list(d_by_a.values())]
    ok7 = None if not dec else all(dec)
    return Claim(
        "dac_trend",
        "DAC relative error decreases as amplitude or frequency increase (Fig. 23).",
        verdict(ok7, partly=bool(dec) and sum(dec) > len(dec) / 2),
        {
            "trend_with_frequency_per_amplitude": {str(k): v for k, v in d_by_f.items()},
            "trend_with_amplitude_per_frequency": {str(k): v for k, v in d_by_a.items()},
            "decreasing_count": sum(dec),
            "sequences": len(dec),
            "worst_abs_rel_error": c.worst_h,
        },
        f"Only {sum(dec)} of {len(dec)} rows/columns of the DAC error grid decrease. All "
        f"errors are below {pct(c.worst_h, 4)[1:]}, the level of the 0.5 µm encoder and the "
        "estimator, so there is no systematic trend to compare; the paper's trend is that of "
        "noise-limited experimental errors, relatively smaller at larger amplitude.",
    )


def claim_effort_30hz(c: ClaimInput) -> Claim:
    """8. Control efforts similar at 30 Hz (Fig. 21, 200 µm)."""
    u_d = [r for r in c.dh if r["frequency_hz"] == 30.0 and r["amplitude_um"] == 200.0]
    u_p = [r for r in c.pi6 if r["frequency_hz"] == 30.0 and r["amplitude_um"] == 200.0]
    if not (u_d and u_p):
        return _not_evaluated("effort_30hz", EFFORT_30HZ_PAPER, "30 Hz / 200 µm not in this run.")
    ud, up = u_d[0]["max_abs_voltage_v"], u_p[0]["max_abs_voltage_v"]
    ratio = up / ud if ud > 0 else math.inf
    return Claim(
        "effort_30hz",
        EFFORT_30HZ_PAPER,
        verdict(0.5 <= ratio <= 2.0),
        {"dac_max_abs_voltage_v": ud, "pi_max_abs_voltage_v": up, "ratio_pi_dac": ratio},
        f"Peak |u| at 30 Hz / 200 µm: DAC {ud:.2f} V, PI {up:.2f} V (ratio {ratio:.2f}; "
        "'similar' taken as 0.5-2). Both are far below the 42 V bus; PI's lower peak goes "
        "with its smaller amplitude (its error).",
    )


def claim_poles(c: ClaimInput) -> Claim:
    """9. Linear analysis numbers (eq. (21), poles, Routh, PR Routh)."""
    an = c.result["analysis"]
    poles_ti = [p[0] for p in an["poles_table_i"]]
    stable = all(p[0] < 0 for p in an["poles_table_i"])
    match = all(
        abs(a - b) <= 1e-4 * abs(b) for a, b in zip(poles_ti, an["poles_printed"], strict=True)
    )
    return Claim(
        "poles",
        "Eq. (21) and the open-loop poles p1..p3 = -19.65964, -225.87700, -1157.17522; the "
        "plant is open-loop stable (Remark III.1).",
        verdict(stable and match, partly=stable),
        {
            "polynomial_table_i": an["polynomial_table_i"],
            "polynomial_printed_21": an["polynomial_printed_21"],
            "poles_table_i": poles_ti,
            "poles_printed": an["poles_printed"],
            "fitted_mass_to_printed_poles_kg": an["fitted_mass_to_printed_poles"],
        },
        "Stability: all poles from Table I are real and negative ("
        + ", ".join(f"{p:.5f}" for p in poles_ti)
        + "), so Remark III.1 holds. The numbers do not follow from Table I: M = 0.512 kg "
        f"gives s^3, s^2 coefficients {an['polynomial_table_i'][0]:.6g}, "
        f"{an['polynomial_table_i'][1]:.6g} instead of 0.0021, 2.8893 (the 'M ≈ 0.534 kg' "
        "slip), and the printed poles are neither the roots of (21) nor of Table I but the "
        f"roots for M = {an['fitted_mass_to_printed_poles']:.5f} kg (docs/analysis.md).",
    )


def claim_routh_p(c: ClaimInput) -> Claim:
    """9. Linear analysis numbers (eq. (21), poles, Routh, PR Routh)."""
    an = c.result["analysis"]

    rb = an["routh_bound_table_i"]
    return Claim(
        "routh_p",
        "Proportional control is stable for Kp < 33639.48796 V/m (Routh, section IV-A).",
        verdict(abs(rb - an["routh_bound_paper"]) < 0.01),
        {
            "routh_bound_paper": an["routh_bound_paper"],
            "routh_bound_table_i": rb,
            "routh_bound_printed_21": an["routh_bound_printed_21"],
        },
        f"Table I gives Kp < {rb:.5f} V/m ({100 * (rb / an['routh_bound_paper'] - 1):+.2f} %) "
        f"and the printed (21) {an['routh_bound_printed_21']:.5f} V/m; neither is the printed "
        "value, and no single plausible typo explains it (docs/analysis.md).",
    )


def claim_routh_pr(c: ClaimInput) -> Claim:
    """9. Linear analysis numbers (eq. (21), poles, Routh, PR Routh)."""
    an = c.result["analysis"]

    prs = an["pr_positive_ki"]
    return Claim(
        "routh_pr",
        "PR with kp = 10, w0 = 100 pi: no positive resonant gain gives a stable loop "
        "(Routh, Figs. 11-12).",
        verdict(not prs["any_stable"]),
        {
            "any_stable": prs["any_stable"],
            "resonant_drift_per_unit_ki": prs["resonant_drift_per_unit_ki"],
            "roots_agree": prs["roots_agree"],
        },
        "On the linear friction-free plant the Routh array and the roots agree: no ki in "
        "(0, 5e4] is stable; the resonant pair drifts right at "
        f"{prs['resonant_drift_per_unit_ki']:.4g} 1/s per unit ki. The friction-free "
        "time-domain run confirms it; with friction the result does not carry over (claim "
        "'pr_unstable').",
    )


CLAIMS: tuple[Callable[[ClaimInput], Claim], ...] = (
    claim_fig9,
    claim_dac_error,
    claim_offsets,
    claim_pi_trend,
    claim_pr_unstable,
    claim_thd,
    claim_dac_10n,
    claim_dac_trend,
    claim_effort_30hz,
    claim_poles,
    claim_routh_p,
    claim_routh_pr,
)


def evaluate_claims(result: RunResults) -> list[ClaimJson]:
    """One entry per paper claim, in the report's order (JSON form of :class:`Claim`)."""
    c = ClaimInput(result)
    return [claim(c).as_dict() for claim in CLAIMS]
