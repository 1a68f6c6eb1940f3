"""HFRR plant: VCM eq. (6) with lumped LuGre friction eq. (11), i.e. the 4th-order model eq. (12).

States (SI): x position (m), v velocity (m/s), i coil current (A), z bristle deflection (m).
The friction force levels (sigma0, sigma1, Fc, Fs) are multiplied by a load factor
``lam = (1 - g) + g c``: g is the contact share of the lumped friction at the reference load and
c the contact level relative to it (F_N / F_ref, times any scenario multiplier). Because sigma0
and S(v) scale together, the bristle dynamics dz/dt is independent of the load; only the force
scales. At c = 1 (6 N) lam = 1 and the model is exactly Table I.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from server.params import LoadSplit, PlantParams, RigParams

# Plant parameter vector: slots PP_R .. PP_SVS hold the PlantParams fields in their order.
PP_R = 0
PP_L = 1
PP_M = 2
PP_KS = 3
PP_K = 4
PP_C = 5
PP_S0 = 6
PP_S1 = 7
PP_S2 = 8
PP_FC = 9
PP_FS = 10
PP_VS = 11
PP_SVS = 12
PP_SHARE = 13  # contact share g of the bristle force at the reference load
PP_INV_M = 14  # 1 / M, 1/kg
PP_INV_L = 15  # 1 / L, 1/H
PP_INV_VS = 16  # 1 / v_s, s/m
PP_INV_FC = 17  # 1 / Fc, 1/N
PP_SIZE = 18

#: Beyond this |v| / v_s the Stribeck exponential is below 1e-15 of (Fs - Fc): skipped.
STRIBECK_CUTOFF = 6.0

# Plant state vector.
X_X = 0
X_V = 1
X_I = 2
X_Z = 3
X_SIZE = 4


def plant_vector(params: PlantParams, split: LoadSplit | None = None) -> np.ndarray:
    """Flat parameter vector for the compiled plant."""
    split = split or LoadSplit()
    pp = np.zeros(PP_SIZE)
    pp[PP_R:PP_SHARE] = [getattr(params, name) for name in PlantParams.model_fields]
    pp[PP_SHARE] = split.contact_share(params)
    pp[PP_INV_M] = 1.0 / params.M
    pp[PP_INV_L] = 1.0 / params.L
    pp[PP_INV_VS] = 1.0 / params.vs
    pp[PP_INV_FC] = 1.0 / params.Fc
    return pp


def load_factor(pp: np.ndarray, contact_level: float) -> float:
    """lam = (1 - g) + g c: multiplier of the lumped friction force levels."""
    g = float(pp[PP_SHARE])
    return (1.0 - g) + g * contact_level


@njit(cache=True, fastmath=True, error_model="numpy")
def stribeck(pp: np.ndarray, v: float) -> float:
    """S(v) of eq. (8) at the reference load, N."""
    r = abs(v) * pp[PP_INV_VS]
    svs = pp[PP_SVS]
    if svs == 2.0:
        if r > STRIBECK_CUTOFF:
            return pp[PP_FC]
        g = math.exp(-r * r)
    else:
        g = math.exp(-(r**svs))
    return pp[PP_FC] + (pp[PP_FS] - pp[PP_FC]) * g


@njit(cache=True, fastmath=True, error_model="numpy")
def friction(pp: np.ndarray, lam: float, v: float, z: float) -> tuple[float, float, float]:
    """LuGre eq. (11): returns (dz/dt in m/s, lumped friction F_f in N, bristle force in N).

    The bristle force lam (sigma0 z + sigma1 dz/dt) is what the contact and guide share;
    F_f adds the viscous sigma2 v.
    """
    if pp[PP_SVS] == 2.0 and abs(v) * pp[PP_INV_VS] > STRIBECK_CUTOFF:
        zd = v - pp[PP_S0] * abs(v) * z * pp[PP_INV_FC]  # S(v) = Fc there: no division
    else:
        zd = v - pp[PP_S0] * abs(v) * z / stribeck(pp, v)
    fb = lam * (pp[PP_S0] * z + pp[PP_S1] * zd)
    return zd, fb + pp[PP_S2] * v, fb


@njit(cache=True, fastmath=True, error_model="numpy")
def rhs_full(
    pp: np.ndarray, lam: float, u: float, x: float, v: float, i: float, z: float
) -> tuple[float, float, float, float, float, float]:
    """Derivatives (dx, dv, di, dz) of eq. (12) for coil voltage ``u`` (V), plus (F_f, F_b) in N."""
    zd, ff, fb = friction(pp, lam, v, z)
    vd = (-pp[PP_K] * x - pp[PP_C] * v + pp[PP_KS] * i - ff) * pp[PP_INV_M]
    idot = (-pp[PP_KS] * v - pp[PP_R] * i + u) * pp[PP_INV_L]
    return v, vd, idot, zd, ff, fb


@njit(cache=True, fastmath=True, error_model="numpy")
def rhs(
    pp: np.ndarray, lam: float, u: float, x: float, v: float, i: float, z: float
) -> tuple[float, float, float, float]:
    """Time derivatives (dx, dv, di, dz) of eq. (12) for coil voltage ``u`` in V."""
    dx, dv, di, dz, _, _ = rhs_full(pp, lam, u, x, v, i, z)
    return dx, dv, di, dz


#: Half-width of the refined velocity band, in Stribeck velocities.
FINE_BAND = 5.0
#: In that band, at most this velocity change per sub-step, in Stribeck velocities.
FINE_DV = 1.0


@njit(cache=True, fastmath=True, error_model="numpy")
def advance_period(
    pp: np.ndarray, lam: float, xs: np.ndarray, u: float, dt: float, nsub: int, nfine: int
) -> tuple[float, float]:
    """Advance ``xs`` in place over one control period ``dt`` with ``u`` held (ZOH, eq. (34)).

    Classical RK4 with ``nsub`` sub-steps, refined up to ``nfine`` when the period may cross a
    velocity reversal: the Stribeck term (eq. (8), v_s = 1 mm/s) and |v| in eq. (7) are sharp
    there. A period whose start velocity or Euler-predicted end velocity lies within
    ``FINE_BAND`` v_s of zero (or changes sign) gets enough sub-steps that the velocity moves at
    most ``FINE_DV`` v_s per sub-step (a slow reversal needs none). Returns the lumped
    friction F_f and the bristle force F_b at the start of the period (N), from the same
    evaluation as the first RK4 stage.
    """
    x = xs[X_X]
    v = xs[X_V]
    i = xs[X_I]
    z = xs[X_Z]
    k1x, k1v, k1i, k1z, ff, fb = rhs_full(pp, lam, u, x, v, i, z)
    v_end = v + dt * k1v
    band = FINE_BAND * pp[PP_VS]
    n = nsub
    if v * v_end <= 0.0 or abs(v) < band or abs(v_end) < band:
        need = math.ceil(abs(v_end - v) / (FINE_DV * pp[PP_VS]))
        n = min(nfine, max(nsub, need))
    h = dt / n
    for step in range(n):
        if step > 0:
            k1x, k1v, k1i, k1z = rhs(pp, lam, u, x, v, i, z)
        k2x, k2v, k2i, k2z = rhs(
            pp, lam, u, x + 0.5 * h * k1x, v + 0.5 * h * k1v, i + 0.5 * h * k1i, z + 0.5 * h * k1z
        )
        k3x, k3v, k3i, k3z = rhs(
            pp, lam, u, x + 0.5 * h * k2x, v + 0.5 * h * k2v, i + 0.5 * h * k2i, z + 0.5 * h * k2z
        )
        k4x, k4v, k4i, k4z = rhs(pp, lam, u, x + h * k3x, v + h * k3v, i + h * k3i, z + h * k3z)
        x += h / 6.0 * (k1x + 2.0 * k2x + 2.0 * k3x + k4x)
        v += h / 6.0 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v)
        i += h / 6.0 * (k1i + 2.0 * k2i + 2.0 * k3i + k4i)
        z += h / 6.0 * (k1z + 2.0 * k2z + 2.0 * k3z + k4z)
    xs[X_X] = x
    xs[X_V] = v
    xs[X_I] = i
    xs[X_Z] = z
    return ff, fb


def rhs_vector(pp: np.ndarray, lam: float, u: float, y: np.ndarray) -> np.ndarray:
    """The same right-hand side for ``scipy.integrate.solve_ivp`` (y = [x, v, i, z])."""
    return np.array(rhs(pp, lam, u, float(y[0]), float(y[1]), float(y[2]), float(y[3])))


def jacobian(pp: np.ndarray, lam: float, y: np.ndarray, eps: float = 1e-7) -> np.ndarray:
    """Numerical Jacobian d(rhs)/dy at state ``y`` (central differences, relative steps)."""
    jac = np.zeros((X_SIZE, X_SIZE))
    for col in range(X_SIZE):
        h = eps * max(1e-6, abs(float(y[col])))
        yp = y.copy()
        ym = y.copy()
        yp[col] += h
        ym[col] -= h
        jac[:, col] = (rhs_vector(pp, lam, 0.0, yp) - rhs_vector(pp, lam, 0.0, ym)) / (2 * h)
    return jac


def spectral_radius(pp: np.ndarray, lam: float, v_max: float = 1.0) -> float:
    """Largest |eigenvalue| of the plant Jacobian over sliding speeds up to ``v_max``, 1/s.

    Sampled at rest, in pre-sliding and at steady sliding (z = S(v)/sigma0) for several
    speeds: the electrical pole R/L, the back-EMF coupling and the bristle mode dominate.
    """
    rho = 0.0
    for v in np.linspace(0.0, v_max, 11):
        z = float(stribeck(pp, float(v))) / pp[PP_S0] if v > 0 else 0.0
        for y in (np.array([0.0, v, 0.0, z]), np.array([0.0, v, 0.0, 0.0])):
            rho = max(rho, float(np.max(np.abs(np.linalg.eigvals(jacobian(pp, lam, y))))))
    return rho


def choose_substeps(
    pp: np.ndarray, rig: RigParams, friction_scale: float = 1.0, h_rho: float = 0.5
) -> int:
    """RK4 sub-steps per control period so that h rho <= ``h_rho`` (RK4 is stable to 2.78).

    ``rig.substeps`` > 0 overrides the choice.
    """
    if rig.substeps > 0:
        return rig.substeps
    rho = spectral_radius(pp, friction_scale)
    return max(1, math.ceil(rig.control_period_s * rho / h_rho))
