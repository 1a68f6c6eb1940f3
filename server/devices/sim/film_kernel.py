"""The film's state at a block's sample instants, compiled (:mod:`server.devices.sim.film`):
one merge walk over the switching times instead of a binary search per sample."""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True, error_model="numpy")
def states_at_samples(
    edges: np.ndarray, states: np.ndarray, duration_s: float, out: np.ndarray
) -> None:
    """``out[j]`` = the state of the segment holding ``(j + 1/2) duration_s / n`` (n =
    ``out.size``): segment i spans [edges[i], edges[i + 1]) s, ``edges`` ascending from 0
    and ending at or after ``duration_s``."""
    n = out.shape[0]
    step = duration_s / n
    i = 0
    last = states.shape[0] - 1
    for j in range(n):
        tj = (j + 0.5) * step
        while i < last and edges[i + 1] <= tj:
            i += 1
        out[j] = states[i]
