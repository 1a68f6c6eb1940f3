"""One-period STFT of the position at the drive frequency, eqs. (16)-(18), as a sliding DFT.

The estimator keeps, for harmonics k = 0, 1, 2 of the drive frequency w = 2 pi f_r,

    Y_k(t) = integral over [t - 1/f_r, t] of x(tau) exp(-j k w tau) dtau,

updated in O(1) per sample from running sums over a ring buffer. A period of N + frac samples
(30 Hz at 10 kHz is 333.33) is integrated with the trapezoid rule and a linear extrapolation
over the fractional sample, so the window spans exactly one period.

From the Y_k, both windows of the paper are exact combinations:

* Hamming (eq. (18), the paper): w(s) = 0.54 - 0.46 cos(w s) gives
  A = 0.54 Y1 - 0.23 e^{jwt} Y2 - 0.23 e^{-jwt} Y0  and
  D = 0.54 Y0 - 0.46 Re(e^{jwt} Y1).
* Rectangular (our option): A = Y1, D = Y0; exact over one period, so DC and harmonics do
  not leak into the amplitude, nor the fundamental into the DC.

Normalised so that a sine of amplitude a reads a and a DC level d reads d:
amplitude = |A| / (c1 P / 2), dc = D / (c0 P), with c1 = c0 = 0.54 (Hamming) or 1 (rect).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from server.controllers.layout import (
    CP_FRAC,
    CP_NWIN,
    CP_T,
    CP_WINDOW,
    EB_P0,
    EB_P1IM,
    EB_P1RE,
    EB_P2IM,
    EB_P2RE,
    EB_ROWS,
    ES_AMP,
    ES_DC,
    ES_R0,
    ES_R1IM,
    ES_R1RE,
    ES_R2IM,
    ES_R2RE,
    ES_SIZE,
    WINDOW_HAMMING,
)


def samples_per_period(frequency_hz: float, period_s: float) -> tuple[int, float]:
    """Whole and fractional samples per drive period: 1/(f T) = N + frac, 0 <= frac < 1."""
    nf = 1.0 / (frequency_hz * period_s)
    n = math.floor(nf + 1e-9)
    frac = max(0.0, nf - n)
    if frac < 1e-9:
        frac = 0.0
    return n, frac


def new_estimator(nwin: int) -> tuple[np.ndarray, np.ndarray]:
    """Zeroed estimator state and ring buffer (history = rest at x = 0)."""
    return np.zeros(ES_SIZE), np.zeros((EB_ROWS, nwin + 2))


@njit(cache=True, error_model="numpy", inline="always")
def sdft_update(
    cp: np.ndarray, es: np.ndarray, eb: np.ndarray, k: int, x: float, c1: float, s1: float
) -> tuple[float, float]:
    """Push sample ``x`` (m) of sample index ``k``; return (amp, dc) in m.

    ``c1``, ``s1`` are cos(w t) and sin(w t) at the sample time t = k T (w the drive angular
    frequency). O(1) work per call.
    """
    nwin = int(cp[CP_NWIN])
    frac = cp[CP_FRAC]
    period = cp[CP_T]
    size = eb.shape[1]
    c2 = c1 * c1 - s1 * s1
    s2 = 2.0 * s1 * c1
    # p_k = x e^{-j k w t}
    p0 = x
    p1re = x * c1
    p1im = -x * s1
    p2re = x * c2
    p2im = -x * s2
    slot = k % size
    old = slot - nwin  # leaves the rectangular sum of the newest nwin samples
    if old < 0:
        old += size
    j_n1 = old - 1
    if j_n1 < 0:
        j_n1 += size
    es[ES_R0] += p0 - eb[EB_P0, old]
    es[ES_R1RE] += p1re - eb[EB_P1RE, old]
    es[ES_R1IM] += p1im - eb[EB_P1IM, old]
    es[ES_R2RE] += p2re - eb[EB_P2RE, old]
    es[ES_R2IM] += p2im - eb[EB_P2IM, old]
    eb[EB_P0, slot] = p0
    eb[EB_P1RE, slot] = p1re
    eb[EB_P1IM, slot] = p1im
    eb[EB_P2RE, slot] = p2re
    eb[EB_P2IM, slot] = p2im
    # Trapezoid over one period: newest sample 1/2, then 1 ..., then the far edge.
    wn = 0.5 + frac - 0.5 * frac * frac
    wn1 = 0.5 * frac * frac
    j_n = old
    y0 = es[ES_R0] - 0.5 * p0 + wn * eb[EB_P0, j_n] + wn1 * eb[EB_P0, j_n1]
    y1re = es[ES_R1RE] - 0.5 * p1re + wn * eb[EB_P1RE, j_n] + wn1 * eb[EB_P1RE, j_n1]
    y1im = es[ES_R1IM] - 0.5 * p1im + wn * eb[EB_P1IM, j_n] + wn1 * eb[EB_P1IM, j_n1]
    pspan = (nwin + frac) * period
    y0 *= period
    y1re *= period
    y1im *= period
    if int(cp[CP_WINDOW]) == WINDOW_HAMMING:
        y2re = es[ES_R2RE] - 0.5 * p2re + wn * eb[EB_P2RE, j_n] + wn1 * eb[EB_P2RE, j_n1]
        y2im = es[ES_R2IM] - 0.5 * p2im + wn * eb[EB_P2IM, j_n] + wn1 * eb[EB_P2IM, j_n1]
        y2re *= period
        y2im *= period
        # e^{jwt} Y2 and e^{-jwt} Y0
        e2re = c1 * y2re - s1 * y2im
        e2im = c1 * y2im + s1 * y2re
        are = 0.54 * y1re - 0.23 * e2re - 0.23 * c1 * y0
        aim = 0.54 * y1im - 0.23 * e2im + 0.23 * s1 * y0
        amp = math.sqrt(are * are + aim * aim) / (0.27 * pspan)
        dc = (0.54 * y0 - 0.46 * (c1 * y1re - s1 * y1im)) / (0.54 * pspan)
    else:
        amp = 2.0 * math.sqrt(y1re * y1re + y1im * y1im) / pspan
        dc = y0 / pspan
    es[ES_AMP] = amp
    es[ES_DC] = dc
    return amp, dc
