"""The film as a random telegraph: the contact is either open (surfaces separated by a film)
or closed (metal contact), switching as a two-state Markov process.

With mean open share theta and correlation time tau, the open and closed dwell times are
exponential with means tau / (1 - theta) and tau / theta (rates alpha = (1 - theta) / tau out of
open, beta = theta / tau out of closed; theta = beta / (alpha + beta), tau = 1 / (alpha + beta)).
The share of a window T spent open has mean theta and variance
2 theta (1 - theta) (tau / T)^2 (T / tau - 1 + exp(-T / tau)).

A call draws the dwell times for its whole duration at once (numpy), so one call covers a
block of cycles or samples. The process is memoryless, so a call may change theta: the
remaining dwell is drawn afresh with the new rates, which is exact for a Markov process.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

#: theta is kept inside [THETA_MIN, 1 - THETA_MIN] so both dwell means stay finite.
THETA_MIN = 1e-4


def window_share_variance(theta: float, correlation_s: float, window_s: float) -> float:
    """Variance of the open share of one window of ``window_s`` seconds (formula above)."""
    r = window_s / correlation_s
    return 2.0 * theta * (1.0 - theta) * (r - 1.0 + math.exp(-r)) / (r * r)


class TelegraphFilm:
    """Seeded open/closed contact process; ``run`` continues from the last state."""

    def __init__(
        self, rng: np.random.Generator, correlation_s: float = 2e-3, is_open: bool = False
    ) -> None:
        if correlation_s <= 0:
            raise ValueError(f"correlation_s must be > 0, got {correlation_s}")
        self.rng = rng
        self.correlation_s = correlation_s
        self.is_open = is_open

    def _segments(
        self, duration_s: float, theta: float
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
        """Dwell times, breakpoints (0, t1, ..., >= duration) and the state of each segment."""
        tau = self.correlation_s
        means = (tau / theta, tau / (1.0 - theta))  # (closed, open)
        expected = duration_s * 2.0 * theta * (1.0 - theta) / tau
        chunk = 2 * (int(0.6 * expected + 3.0 * math.sqrt(expected)) + 4)
        parity = np.arange(chunk) % 2 == 1
        states = parity != self.is_open
        dwell_mean = np.where(states, means[1], means[0])
        parts: list[NDArray[np.float64]] = []
        total = 0.0
        while total < duration_s:
            dwell = self.rng.standard_exponential(chunk) * dwell_mean
            parts.append(dwell)
            total += float(dwell.sum())
        if len(parts) == 1:
            dwells, seg_states = parts[0], states
        else:
            dwells, seg_states = np.concatenate(parts), np.tile(states, len(parts))
        edges = np.concatenate(([0.0], np.cumsum(dwells)))
        return dwells, edges, seg_states

    def run(
        self, duration_s: float, theta: float, n_windows: int = 1, n_samples: int = 0
    ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        """Advance ``duration_s`` seconds at mean open share ``theta``.

        Returns the open share of each of ``n_windows`` equal windows covering the duration
        (exact time shares), and the state at ``n_samples`` equally spaced sample instants
        (``(j + 1/2) duration / n_samples``; True = open).
        """
        if duration_s <= 0 or n_windows < 1:
            return np.zeros(max(n_windows, 0)), np.zeros(max(n_samples, 0), dtype=bool)
        theta = min(max(theta, THETA_MIN), 1.0 - THETA_MIN)
        dwells, edges, states = self._segments(duration_s, theta)
        open_time = np.concatenate(([0.0], np.cumsum(dwells * states)))
        window_s = duration_s / n_windows
        at = np.interp(np.arange(n_windows + 1) * window_s, edges, open_time)
        shares = (at[1:] - at[:-1]) / window_s
        samples = np.zeros(n_samples, dtype=bool)
        if n_samples > 0:
            from server.devices.sim.film_kernel import states_at_samples  # numba: when used

            states_at_samples(edges, states, duration_s, samples)
        end = int(np.searchsorted(edges, duration_s, side="right")) - 1
        self.is_open = bool(states[min(end, len(states) - 1)])
        return np.clip(shares, 0.0, 1.0), samples
