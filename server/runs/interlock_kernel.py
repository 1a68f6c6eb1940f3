"""The per-block scan of the interlocks (:mod:`server.runs.interlocks`), compiled: one pass
over a block's samples instead of a numpy pass (and temporary arrays) per condition."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

#: Slots of :func:`scan`'s result: the first non-finite sample of position, voltage and
#: amplitude, the first sample beyond the travel limit, the last sample below the bus
#: voltage and the last sample inside the amplitude band (-1: none).
NF_POSITION, NF_VOLTAGE, NF_AMPLITUDE, OVER_TRAVEL, LAST_UNSATURATED, LAST_INSIDE = range(6)
SLOTS = 6


@njit(cache=True, nogil=True, error_model="numpy")
def scan(
    t: np.ndarray,
    x: np.ndarray,
    u: np.ndarray,
    amp: np.ndarray,
    target: np.ndarray,
    limit_m: float,
    saturated_v: float,
    band: float,
    settle_end_s: float,
    out: np.ndarray,
) -> None:
    """Fill ``out`` (int64, :data:`SLOTS`) for one block: positions ``x`` (m), coil voltages
    ``u`` (V), amplitude estimates ``amp`` and targets ``target`` (m) at times ``t`` (s).

    A voltage counts as at the bus when ``|u| >= saturated_v``; an amplitude is outside the
    band when its target is positive, ``|amp / target - 1| > band`` and ``t >= settle_end_s``.
    The travel slot is filled only while every position is finite."""
    for k in range(SLOTS):
        out[k] = -1
    for j in range(t.shape[0]):
        xj, uj, aj = x[j], u[j], amp[j]
        if out[NF_POSITION] < 0 and not math.isfinite(xj):
            out[NF_POSITION] = j
        if out[NF_VOLTAGE] < 0 and not math.isfinite(uj):
            out[NF_VOLTAGE] = j
        if out[NF_AMPLITUDE] < 0 and not math.isfinite(aj):
            out[NF_AMPLITUDE] = j
        if out[OVER_TRAVEL] < 0 and abs(xj) > limit_m:
            out[OVER_TRAVEL] = j
        if not abs(uj) >= saturated_v:
            out[LAST_UNSATURATED] = j
        tg = target[j]
        rel = aj / tg - 1.0 if tg > 0 else 0.0
        if not (abs(rel) > band and t[j] >= settle_end_s):
            out[LAST_INSIDE] = j
