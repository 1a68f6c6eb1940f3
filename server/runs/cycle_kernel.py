"""The compiled loop of the cycle analyzer (numba, ``nogil``): every cycle of a buffer at once.

:func:`analyse` finds the cycles a buffer completes, checks each (enough samples, no gap in
its time base) and computes its figures in one pass over its samples; the least-squares fit
is the product of the cycle's position record with the pseudo-inverse of the harmonic basis
of its length (:func:`server.metrics.harmonic_basis`, computed once per length by the
caller). One call per block whatever the number of cycles, so a live 0.02 s block (one
cycle) costs about as much as the Python call itself.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

#: Rows of the buffer passed to :func:`analyse` (float64, one row per column).
ROW_T, ROW_X, ROW_U, ROW_F, ROW_FN, ROW_TARGET, ROW_POT = range(7)
BUF_ROWS = 7

#: Columns of :func:`analyse`'s output (per cycle).
(
    C_END,
    C_AMP,
    C_TARGET,
    C_DC,
    C_THD,
    C_FRICTION,
    C_MU,
    C_FN,
    C_PEAK_V,
    C_FILM,
    C_USABLE,
    C_STOP,
) = range(12)
OUT_COLS = 12
#: Coefficients of the fit: DC and sin/cos of harmonics 1..4.
N_COEF = 9


@njit(cache=True, nogil=True, error_model="numpy")
def _first_at_or_after(t: np.ndarray, n: int, lo: int, value: float) -> int:
    """searchsorted(t[:n], value, side="left"), searching from ``lo``."""
    hi = n
    while lo < hi:
        mid = (lo + hi) >> 1
        if t[mid] < value:
            lo = mid + 1
        else:
            hi = mid
    return lo


@njit(cache=True, nogil=True, error_model="numpy")
def analyse(
    buf: np.ndarray,
    n: int,
    t0_s: float,
    index: int,
    cycle_s: float,
    period_s: float,
    min_samples: int,
    start: int,
    pinv: np.ndarray,
    slot: np.ndarray,
    threshold_v: float,
    out: np.ndarray,
) -> int:
    """The cycles completed in ``buf[:, :n]`` (rows ROW_*): the i-th ends at
    ``t0_s + (index + 1 + i) cycle_s`` (rig s) and spans samples [start_i, stop_i), start_0 =
    ``start``,
    stop_i = the first sample at or after its end minus half a period; complete when that
    sample exists, or when the buffer's last sample is the cycle's own last one (a period
    before its end: the run's last cycle, which no later sample closes). Fills ``out[i]``
    (C_*; C_END the end time, C_USABLE 1/0, C_STOP stop_i)
    and returns the number of complete cycles, or -(length + 1) when a usable cycle's
    length has no pseudo-inverse yet (``slot[length] < 0``; nothing is consumed then).
    The samples before the last stop (before ``start`` when no cycle is complete) are
    consumed: the rest of the buffer moves to its front.

    ``pinv[slot[length]]`` is the (N_COEF, >= length) pseudo-inverse of the length's basis.
    Film % is NaN when a potential sample is NaN (no contact channel).
    """
    t = buf[ROW_T]
    half = 0.5 * period_s
    need = max(2 * 4 + 1, min_samples)
    a = start
    m = 0
    coef = np.zeros(N_COEF)
    while m < out.shape[0]:
        end = t0_s + float(index + 1 + m) * cycle_s
        b = _first_at_or_after(t, n, a, end - half)
        if b >= n:
            if n == 0 or t[n - 1] < end - period_s - half:
                break
            b = n
        row = out[m]
        row[C_END] = end
        row[C_STOP] = b
        usable = b - a >= need
        if usable:
            for j in range(a, b - 1):
                if t[j + 1] - t[j] >= 1.5 * period_s:
                    usable = False
                    break
        row[C_USABLE] = 1.0 if usable else 0.0
        if usable:
            length = b - a
            s = slot[length] if length < slot.shape[0] else -1
            if s < 0:
                return -(length + 1)
            _figures(buf, a, b, pinv[s], threshold_v, coef, row)
        m += 1
        a = b
    if a > 0:
        buf[:, : n - a] = buf[:, a:n]
    return m


@njit(cache=True, nogil=True, error_model="numpy")
def append(
    buf: np.ndarray,
    used: int,
    t: np.ndarray,
    x: np.ndarray,
    u: np.ndarray,
    f: np.ndarray,
    fn: np.ndarray,
    target: np.ndarray,
    pot: np.ndarray,
) -> None:
    """Copy a block's columns into ``buf[:, used:]`` (rows ROW_*; room checked by the caller)."""
    for j in range(t.shape[0]):
        k = used + j
        buf[ROW_T, k] = t[j]
        buf[ROW_X, k] = x[j]
        buf[ROW_U, k] = u[j]
        buf[ROW_F, k] = f[j]
        buf[ROW_FN, k] = fn[j]
        buf[ROW_TARGET, k] = target[j]
        buf[ROW_POT, k] = pot[j]


@njit(cache=True, nogil=True, error_model="numpy")
def _figures(
    buf: np.ndarray,
    a: int,
    b: int,
    pinv: np.ndarray,
    threshold_v: float,
    coef: np.ndarray,
    row: np.ndarray,
) -> None:
    """Figures of the cycle [a, b) into ``row``."""
    x = buf[ROW_X]
    for r in range(N_COEF):
        coef[r] = 0.0
    fr = 0.0
    fn = 0.0
    peak = 0.0
    nan_u = False
    above = 0
    pot = 0.0
    for j in range(a, b):
        xj = x[j]
        k = j - a
        for r in range(N_COEF):
            coef[r] += pinv[r, k] * xj
        fr += abs(buf[ROW_F, j])
        fn += buf[ROW_FN, j]
        u = abs(buf[ROW_U, j])
        if u > peak:
            peak = u
        elif math.isnan(u):
            nan_u = True
        p = buf[ROW_POT, j]
        pot += p
        if p > threshold_v:
            above += 1
    count = b - a
    a1 = math.hypot(coef[1], coef[2])
    h = 0.0
    for k in range(2, 5):
        ak = math.hypot(coef[2 * k - 1], coef[2 * k])
        h += ak * ak
    fr /= count
    fn /= count
    row[C_AMP] = a1
    row[C_DC] = coef[0]
    row[C_THD] = math.sqrt(h) / a1 if a1 > 0.0 else math.nan
    row[C_TARGET] = buf[ROW_TARGET, b - 1]
    row[C_FRICTION] = fr
    row[C_FN] = fn
    row[C_MU] = fr / fn if fn > 0.0 else math.nan
    row[C_PEAK_V] = math.nan if nan_u else peak
    row[C_FILM] = 100.0 * above / count + 0.0 * pot
