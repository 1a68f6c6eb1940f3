"""Per-cycle metrics from the sample stream: amplitude, offset, THD, friction, load, voltage.

Cycle j of a run spans [t0 + j/f, t0 + (j+1)/f); it is complete once its last sample is in,
so a run of D s at f Hz has D*f cycles (the last one ends with the run's last sample). A
cycle with missing samples (a lost page on a serial link) is skipped and counted, never
fitted on a wrong time base. Each complete cycle
is fitted by least squares with a DC term and harmonics 1-4 in local time
(:mod:`server.metrics`, the same fit and THD as the offline figures: THD = sqrt(A2^2 + A3^2 +
A4^2) / A1, section IV-D). All complete cycles of a block are computed at once: cycles with the
same number of samples share one cached pseudo-inverse, so their fit is one matrix product.
"""

from __future__ import annotations

import math

import numpy as np

from server.devices.rig import FILM_THRESHOLD_V, SampleBlock
from server.metrics import N_HARMONICS, fit_cycles, harmonic_amplitudes, harmonic_basis, thd
from server.model.cycles import CycleMetrics

_COLUMNS = (
    "t_s",
    "position_m",
    "voltage_v",
    "friction_n",
    "normal_force_n",
    "target_m",
    "contact_potential_v",
)

__all__ = ["CycleAnalyzer", "CycleMetrics"]


class CycleAnalyzer:
    """Feed blocks, get the metrics of every cycle they complete."""

    def __init__(self, frequency_hz: float, period_s: float, t0_s: float) -> None:
        self.f = frequency_hz
        self.period_s = period_s
        self.t0 = t0_s
        self.cycle_s = 1.0 / frequency_hz
        self.index = 0
        self._buf: dict[str, np.ndarray] = {}
        self._pinv: dict[int, np.ndarray] = {}
        self._min_samples = max(1, math.floor(self.cycle_s / period_s) - 1)
        #: cycles not reported because samples were missing (a lost page on a serial link)
        self.skipped = 0
        #: slow fluid temperature rows not yet behind the last cycle end (rig s, °C)
        self._slow_t = np.zeros(0)
        self._slow_c = np.zeros(0)

    def _basis_pinv(self, n: int) -> np.ndarray:
        pinv = self._pinv.get(n)
        if pinv is None:
            tau = np.arange(n) * self.period_s
            pinv = np.linalg.pinv(harmonic_basis(tau, self.f, N_HARMONICS))
            self._pinv[n] = pinv
        return pinv

    def feed_slow(self, slow: dict[str, np.ndarray]) -> None:
        """Add slow rows (``t_s``, ``fluid_temperature_c``) for the cycles' temperature."""
        t = slow.get("t_s")
        if t is not None and t.size and "fluid_temperature_c" in slow:
            self._slow_t = np.concatenate((self._slow_t, t))
            self._slow_c = np.concatenate((self._slow_c, slow["fluid_temperature_c"]))

    def _temperature_at(self, ends: np.ndarray) -> np.ndarray:
        """The latest slow reading at or before each cycle end, °C (NaN when none); keeps
        only the rows still needed (the last one before the latest end, and later ones)."""
        if self._slow_t.size == 0:
            return np.full(ends.size, math.nan)
        j = np.searchsorted(self._slow_t, ends + 1e-9, side="right") - 1
        out = np.where(j >= 0, self._slow_c[np.maximum(j, 0)], math.nan)
        keep = max(0, int(j[-1]))
        self._slow_t, self._slow_c = self._slow_t[keep:], self._slow_c[keep:]
        return np.asarray(out)

    def feed(self, block: SampleBlock) -> list[CycleMetrics]:
        self.feed_slow(block.slow)
        if not self._buf:
            self._buf = {c: block.columns[c].copy() for c in _COLUMNS}
        else:
            self._buf = {c: np.concatenate((self._buf[c], block.columns[c])) for c in _COLUMNS}
        t = self._buf["t_s"]
        half = 0.5 * self.period_s
        # drop samples before the run started
        keep_from = int(np.searchsorted(t, self.t0 + self.index * self.cycle_s - half))
        if t.size == 0:
            return []
        n_cand = max(0, math.floor((t[-1] + half - self.t0) / self.cycle_s) - self.index + 1)
        ends = self.t0 + (self.index + 1 + np.arange(n_cand)) * self.cycle_s
        j_end = np.searchsorted(t, ends - half)
        # complete once its last sample (one period before its end) is in: the last cycle of
        # a run ends with the run's last sample, and no later sample comes to close it
        complete = ends - self.period_s - half <= t[-1]
        ends, j_end = ends[complete], j_end[complete]
        if j_end.size == 0:
            self._buf = {c: v[keep_from:] for c, v in self._buf.items()}
            return []
        starts = np.concatenate(([keep_from], j_end[:-1]))
        first_index = self.index
        out = self._metrics(starts, j_end, ends, first_index)
        self.index += int(j_end.size)
        self.skipped += int(j_end.size) - len(out)
        self._buf = {c: v[int(j_end[-1]) :] for c, v in self._buf.items()}
        return out

    def _usable(self, starts: np.ndarray, stops: np.ndarray) -> np.ndarray:
        """Cycles with enough samples and no gap in their time base (a lost page)."""
        enough = stops - starts >= max(2 * N_HARMONICS + 1, self._min_samples)
        gap = np.diff(self._buf["t_s"][: int(stops[-1])]) >= 1.5 * self.period_s
        if not gap.any():
            return enough
        gaps = np.concatenate(([0], np.cumsum(gap)))
        inside = gaps[np.maximum(stops - 1, starts)] - gaps[starts]
        return enough & (inside == 0)

    def _metrics(
        self, starts: np.ndarray, stops: np.ndarray, ends: np.ndarray, first_index: int
    ) -> list[CycleMetrics]:
        """Metrics of the usable cycles [starts[i], stops[i]), all at once."""
        sel = np.flatnonzero(self._usable(starts, stops))
        if sel.size == 0:
            return []
        a, b = starts[sel], stops[sel]
        per_cycle = _Cycles(self._buf, a, b)
        coef = np.empty((sel.size, 2 * N_HARMONICS + 1))
        for size, rows, x in per_cycle.records("position_m"):
            coef[rows] = fit_cycles(x, self._basis_pinv(size))
        amps = harmonic_amplitudes(coef)
        fr = per_cycle.mean(np.abs(self._buf["friction_n"]))
        fn = per_cycle.mean(self._buf["normal_force_n"])
        potential = self._buf["contact_potential_v"]
        # NaN potential (no contact channel) gives NaN: the comparison alone would say 0 %
        film = 100.0 * per_cycle.mean((potential > FILM_THRESHOLD_V).astype(np.float64))
        film = film + 0.0 * per_cycle.mean(potential)
        cols = zip(
            (first_index + sel).tolist(),
            np.round(ends[sel] - self.t0, 9).tolist(),
            (amps[:, 0] * 1e6).tolist(),
            (self._buf["target_m"][b - 1] * 1e6).tolist(),
            (coef[:, 0] * 1e6).tolist(),
            thd(amps).tolist(),
            fr.tolist(),
            np.divide(fr, fn, out=np.full(sel.size, math.nan), where=fn > 0).tolist(),
            fn.tolist(),
            per_cycle.peak(np.abs(self._buf["voltage_v"])).tolist(),
            film.tolist(),
            self._temperature_at(ends[sel]).tolist(),
            strict=True,
        )
        return [CycleMetrics(*row) for row in cols]


class _Cycles:
    """Per-cycle views of buffered columns: cycles [a[i], b[i]) (non-empty, ordered).

    When the cycles are adjacent and equally long (the usual case) a column is reshaped to
    (cycles, samples); otherwise segment reductions and fancy indexing do the same.
    """

    def __init__(self, buf: dict[str, np.ndarray], a: np.ndarray, b: np.ndarray) -> None:
        self.buf = buf
        self.a, self.b = a, b
        self.n = b - a
        self.size = int(self.n[0])
        self.uniform = a.size == 1 or (
            bool(np.all(self.n == self.size)) and bool(np.all(a[1:] == b[:-1]))
        )

    @property
    def bounds(self) -> np.ndarray:
        """[a0, b0, a1, b1, ...]: ``reduceat`` over it, every other entry, reduces the cycles."""
        out = np.empty(2 * self.a.size, dtype=np.intp)
        out[0::2], out[1::2] = self.a, self.b
        return out

    def _rows(self, values: np.ndarray) -> np.ndarray:
        a0 = int(self.a[0])
        return values[a0 : a0 + self.a.size * self.size].reshape(self.a.size, self.size)

    def records(self, name: str) -> list[tuple[int, np.ndarray, np.ndarray]]:
        """(samples per cycle, row numbers, records) for each distinct cycle length."""
        values = self.buf[name]
        if self.uniform:
            return [(self.size, np.arange(self.a.size), self._rows(values))]
        out = []
        for size in np.unique(self.n):
            rows = np.flatnonzero(self.n == size)
            out.append((int(size), rows, values[self.a[rows, None] + np.arange(size)]))
        return out

    def _reducible(self, values: np.ndarray) -> np.ndarray:
        """``values`` long enough for ``reduceat`` over :attr:`bounds`, whose last entry (the
        end of the last cycle) may be the buffer's length: then one element is appended (it
        only starts the segment after the last cycle, which is never used)."""
        return values if int(self.b[-1]) < values.size else np.append(values, values[-1:])

    def mean(self, values: np.ndarray) -> np.ndarray:
        if self.uniform:
            return self._rows(values).mean(axis=1)
        return np.add.reduceat(self._reducible(values), self.bounds)[::2] / self.n

    def peak(self, values: np.ndarray) -> np.ndarray:
        if self.uniform:
            return self._rows(values).max(axis=1)
        return np.maximum.reduceat(self._reducible(values), self.bounds)[::2]
