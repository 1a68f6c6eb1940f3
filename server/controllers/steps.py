"""Per-sample control laws, compiled: PI eq. (13), PR eq. (14), DAC eq. (15), open-loop drive.

Each ``*_step`` takes the parameter vector ``cp``, mutates the state vector ``cs`` and returns
the commanded coil voltage in V (before the bus saturation, which the plant applies). Inputs are
SI: time ``t`` in s, measured position ``x`` in m, the estimator's amplitude ``amp`` and DC
``dc`` in m. ``control_sample`` is the one entry point: the kernel, the per-sample Python
classes and the DSP emulator all go through it.

Every function here (and the estimator's ``sdft_update``) is ``inline="always"``: numba
inlines it into the caller's IR, so the kernel's loop keeps the control state in registers
instead of calling through array structs each sample. At ISO 12156-1 conditions the kernel
went from 170 to 134 ns per sample (kernel alone, 50 Hz / 500 µm / 1.96 N); a cold compile
of the loop takes 0.6 s longer. The plant's functions are not inlined: they would lose their
``fastmath`` (inlined code takes the caller's flags) and compile 5 s longer for 4 %.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from server.controllers.layout import (
    CP_AMP_M,
    CP_ANTIWINDUP,
    CP_COS_WT,
    CP_COS_WT0,
    CP_FREQ_HZ,
    CP_KI,
    CP_KIB,
    CP_KIND,
    CP_KP,
    CP_KPB,
    CP_PR_WD,
    CP_RAMP_S,
    CP_SIN_WT,
    CP_SIN_WT0,
    CP_T,
    CP_T0,
    CP_V_OPEN,
    CP_VBUS,
    CS_COS,
    CS_EA,
    CS_I1,
    CS_I2,
    CS_PHASE_K1,
    CS_R1,
    CS_R2,
    CS_SIN,
    CS_U,
    KIND_DAC,
    KIND_OPEN_LOOP,
    KIND_PI,
    KIND_PR,
)
from server.controllers.ramp import ramp_fraction
from server.controllers.sdft import sdft_update

_ramp_fraction = njit(cache=True)(ramp_fraction)


@njit(cache=True, error_model="numpy", inline="always")
def ramp_factor(cp: np.ndarray, t: float) -> float:
    """Soft-start factor in [0, 1] (``ramp_fraction``) from the test start CP_T0 over CP_RAMP_S."""
    return _ramp_fraction(t - cp[CP_T0], cp[CP_RAMP_S])


@njit(cache=True, error_model="numpy", inline="always")
def _clamp(value: float, lo: float, hi: float) -> float:
    return lo if value < lo else (hi if value > hi else value)


@njit(cache=True, error_model="numpy", inline="always")
def pi_step(cp: np.ndarray, cs: np.ndarray, t: float, x: float, ref: float) -> float:
    """PI on the position error e = r - x, eq. (13); kp in V/m, ki in V/(m s).

    Anti-windup (CP_ANTIWINDUP = 1): the integrator only integrates while the output is not
    saturated in the direction of the error, and its share is clamped to the bus.
    """
    e = ref - x
    dt = cp[CP_T]
    vbus = cp[CP_VBUS]
    ki = cp[CP_KI]
    u_unsat = cp[CP_KP] * e + ki * cs[CS_I1]
    if cp[CP_ANTIWINDUP] > 0.5:
        saturated = (u_unsat >= vbus and e > 0.0) or (u_unsat <= -vbus and e < 0.0)
        if not saturated:
            cs[CS_I1] += e * dt
        if ki > 0.0:
            cs[CS_I1] = _clamp(cs[CS_I1], -vbus / ki, vbus / ki)
    else:
        cs[CS_I1] += e * dt
    cs[CS_EA] = e
    return cp[CP_KP] * e + ki * cs[CS_I1]


@njit(cache=True, error_model="numpy", inline="always")
def pr_step(cp: np.ndarray, cs: np.ndarray, t: float, x: float, ref: float) -> float:
    """PR: kp e + ki R(s) e with R(s) = s / (s^2 + w0^2), eq. (14).

    The resonator r1' = e - w0^2 r2, r2' = r1 (so R1 = s E / (s^2 + w0^2)) is advanced with
    semi-implicit Euler and the pre-warped coefficient wd = (2/T) sin(w0 T / 2), which puts the
    discrete resonance exactly at w0 with no numerical damping.
    """
    e = ref - x
    dt = cp[CP_T]
    wd = cp[CP_PR_WD]
    cs[CS_R1] += dt * (e - wd * wd * cs[CS_R2])
    cs[CS_R2] += dt * cs[CS_R1]
    cs[CS_EA] = e
    return cp[CP_KP] * e + cp[CP_KI] * cs[CS_R1]


@njit(cache=True, error_model="numpy", inline="always")
def dac_step(
    cp: np.ndarray, cs: np.ndarray, s_ref: float, amp: float, dc: float, a_ref: float
) -> float:
    """Direct Amplitude Control, eq. (15) with e_a = a_r - a (eq. (16) corrected).

    u = (kp e_a + ki int e_a) s_ref - (kpb x_dc + kib int x_dc), s_ref = sin(w (t - t0)).
    kp in V/m, ki in V/(m s), kpb in V/m, kib in V/(m s). With anti-windup the modulation
    amplitude is held in [0, Vbus - |offset voltage|] and each integrator stops integrating
    while its output is pinned in the direction of its error.
    """
    dt = cp[CP_T]
    vbus = cp[CP_VBUS]
    kp = cp[CP_KP]
    ki = cp[CP_KI]
    kpb = cp[CP_KPB]
    kib = cp[CP_KIB]
    ea = a_ref - amp
    if cp[CP_ANTIWINDUP] > 0.5:
        ub = kpb * dc + kib * cs[CS_I2]
        ub_sat = _clamp(ub, -vbus, vbus)
        if not ((ub >= vbus and dc > 0.0) or (ub <= -vbus and dc < 0.0)):
            cs[CS_I2] += dc * dt
        if kib > 0.0:
            cs[CS_I2] = _clamp(cs[CS_I2], -vbus / kib, vbus / kib)
        ub = _clamp(kpb * dc + kib * cs[CS_I2], -vbus, vbus)
        ua_max = vbus - abs(ub_sat)
        ua = kp * ea + ki * cs[CS_I1]
        if not ((ua >= ua_max and ea > 0.0) or (ua <= 0.0 and ea < 0.0)):
            cs[CS_I1] += ea * dt
        if ki > 0.0:
            cs[CS_I1] = _clamp(cs[CS_I1], 0.0, vbus / ki)
        ua = _clamp(kp * ea + ki * cs[CS_I1], 0.0, ua_max)
    else:
        cs[CS_I1] += ea * dt
        cs[CS_I2] += dc * dt
        ua = kp * ea + ki * cs[CS_I1]
        ub = kpb * dc + kib * cs[CS_I2]
    cs[CS_EA] = ea
    return ua * s_ref - ub


#: The drive phase is computed exactly at every multiple of this many samples (a power of 2).
PHASE_SYNC = 256


@njit(cache=True, error_model="numpy", inline="always")
def drive_phase(cp: np.ndarray, cs: np.ndarray, k: int) -> tuple[float, float]:
    """(cos, sin) of w t at sample index ``k`` (t = k T, w = 2 pi CP_FREQ_HZ), a function of
    ``k`` alone: exact at every multiple of :data:`PHASE_SYNC`, and from there rotated by
    w T per sample (two multiply-adds instead of a cos and a sin: a tenth of the kernel's
    time per sample). A rotation adds at most ~1e-16 per step, so the phase is within
    ~3e-14 of exact. The previous sample's phase is kept in ``cs`` (CS_PHASE_K1 ...)."""
    rot_c = cp[CP_COS_WT]
    rot_s = cp[CP_SIN_WT]
    m = k % PHASE_SYNC
    if m != 0 and cs[CS_PHASE_K1] == k:  # the phase of sample k - 1 is kept
        c0 = cs[CS_COS]
        s0 = cs[CS_SIN]
        c1 = c0 * rot_c - s0 * rot_s
        s1 = s0 * rot_c + c0 * rot_s
    else:
        wt = 2.0 * math.pi * cp[CP_FREQ_HZ] * ((k - m) * cp[CP_T])
        c1 = math.cos(wt)
        s1 = math.sin(wt)
        for _ in range(m):
            c0 = c1
            c1 = c0 * rot_c - s1 * rot_s
            s1 = s1 * rot_c + c0 * rot_s
    cs[CS_PHASE_K1] = k + 1
    cs[CS_COS] = c1
    cs[CS_SIN] = s1
    return c1, s1


@njit(cache=True, error_model="numpy", inline="always")
def control_sample(
    cp: np.ndarray, cs: np.ndarray, es: np.ndarray, eb: np.ndarray, k: int, x: float
) -> tuple[float, float, float, float]:
    """One control period at sample index ``k`` (t = k T) with measured position ``x`` (m).

    Returns (u_cmd in V, amplitude estimate in m, DC estimate in m, target amplitude in m).
    The estimator runs for every controller (DAC uses it; for the others it is a monitor).
    """
    t = k * cp[CP_T]
    c1, s1 = drive_phase(cp, cs, k)
    amp, dc = sdft_update(cp, es, eb, k, x, c1, s1)
    ramp = ramp_factor(cp, t)
    a_ref = cp[CP_AMP_M] * ramp
    # sin(w (t - t0)) from sin/cos(w t) and the stored sin/cos(w t0)
    s_ref = s1 * cp[CP_COS_WT0] - c1 * cp[CP_SIN_WT0]
    kind = int(cp[CP_KIND])
    if kind == KIND_DAC:
        u = dac_step(cp, cs, s_ref, amp, dc, a_ref)
    elif kind in (KIND_PI, KIND_PR):
        ref = a_ref * s_ref
        u = pi_step(cp, cs, t, x, ref) if kind == KIND_PI else pr_step(cp, cs, t, x, ref)
    elif kind == KIND_OPEN_LOOP:
        u = cp[CP_V_OPEN] * ramp * s_ref
    else:
        u = 0.0
    cs[CS_U] = u
    return u, amp, dc, a_ref
