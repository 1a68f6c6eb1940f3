"""Per-cycle metrics from the sample stream: amplitude, offset, THD, friction, load, voltage.

Cycle j of a run spans [t0 + j/f, t0 + (j+1)/f); it is complete once its last sample is in,
so a run of D s at f Hz has D*f cycles (the last one ends with the run's last sample). A
cycle with missing samples (a lost page on a serial link) is skipped and counted, never
fitted on a wrong time base. Each complete cycle
is fitted by least squares with a DC term and harmonics 1-4 in local time
(:mod:`server.metrics`, the same fit and THD as the offline figures: THD = sqrt(A2^2 + A3^2 +
A4^2) / A1, section IV-D). The samples are appended to one buffer (a row per column) and all
the cycles it completes are found and computed in one compiled call
(:mod:`server.runs.cycle_kernel`), with one cached pseudo-inverse per cycle length: a block of
one cycle (a live 0.02 s block) and a block of a hundred cost one call each.
"""

from __future__ import annotations

import math

import numpy as np

from server.devices.rig import FILM_THRESHOLD_V, SampleBlock
from server.metrics import N_HARMONICS, harmonic_basis
from server.model.cycles import CYCLE_FIELDS, CycleBatch, CycleMetrics
from server.runs import cycle_kernel as ck

#: Buffer rows (server.runs.cycle_kernel.ROW_*) by column name.
_COLUMNS = (
    "t_s",
    "position_m",
    "voltage_v",
    "friction_n",
    "normal_force_n",
    "target_m",
    "contact_potential_v",
)

__all__ = ["CycleAnalyzer", "CycleBatch", "CycleMetrics"]


class CycleAnalyzer:
    """Feed blocks, get the metrics of every cycle they complete."""

    def __init__(self, frequency_hz: float, period_s: float, t0_s: float) -> None:
        self.f = frequency_hz
        self.period_s = period_s
        self.t0 = t0_s
        self.cycle_s = 1.0 / frequency_hz
        self.index = 0
        self._buf = np.empty((ck.BUF_ROWS, 0))
        self._n = 0
        self._out = np.empty((0, ck.OUT_COLS))
        self._min_samples = max(1, math.floor(self.cycle_s / period_s) - 1)
        #: pseudo-inverses of the bases by cycle length: stacked, and the slot of each length
        self._pinv = np.zeros((0, ck.N_COEF, 0))
        self._slot = np.full(0, -1, dtype=np.int64)
        #: cycles not reported because samples were missing (a lost page on a serial link)
        self.skipped = 0
        #: slow fluid temperature rows not yet behind the last cycle end (rig s, °C)
        self._slow_t = np.zeros(0)
        self._slow_c = np.zeros(0)

    def _add_pinv(self, n: int) -> None:
        """Add the pseudo-inverse of the basis of an ``n``-sample cycle (local time)."""
        tau = np.arange(n) * self.period_s
        pinv = np.linalg.pinv(harmonic_basis(tau, self.f, N_HARMONICS))
        width = max(n, self._pinv.shape[2])
        stack = np.zeros((self._pinv.shape[0] + 1, ck.N_COEF, width))
        stack[:-1, :, : self._pinv.shape[2]] = self._pinv
        stack[-1, :, :n] = pinv
        slot = np.full(max(n + 1, self._slot.size), -1, dtype=np.int64)
        slot[: self._slot.size] = self._slot
        slot[n] = stack.shape[0] - 1
        self._pinv, self._slot = stack, slot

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

    def _append(self, block: SampleBlock) -> None:
        n, used = block.n, self._n
        if used + n > self._buf.shape[1]:
            buf = np.empty((ck.BUF_ROWS, max(2 * self._buf.shape[1], used + n, 1024)))
            buf[:, :used] = self._buf[:, :used]
            self._buf = buf
        ck.append(self._buf, used, *(block.columns[name] for name in _COLUMNS))
        self._n = used + n

    def feed(self, block: SampleBlock) -> CycleBatch:
        """The cycles that ``block`` completes (none: an empty batch)."""
        if block.slow:
            self.feed_slow(block.slow)
        if block.n == 0:
            return _EMPTY
        self._append(block)
        buf, n = self._buf, self._n
        first = self.t0 + self.index * self.cycle_s - 0.5 * self.period_s
        start = 0
        if self.index == 0:  # drop samples before the run started
            start = int(np.searchsorted(buf[0, :n], first))
        span = float(buf[0, n - 1]) - first
        cap = max(0, int(span / self.cycle_s)) + 2
        if self._out.shape[0] < cap:
            self._out = np.empty((max(cap, 2 * self._out.shape[0]), ck.OUT_COLS))
        while True:
            m = ck.analyse(
                buf,
                n,
                self.t0,
                self.index,
                self.cycle_s,
                self.period_s,
                self._min_samples,
                start,
                self._pinv,
                self._slot,
                FILM_THRESHOLD_V,
                self._out,
            )
            if m >= 0:
                break
            self._add_pinv(-m - 1)
        if m == 0:
            self._n = n - start
            return _EMPTY
        out = self._out[:m]
        self._n = n - int(out[-1, ck.C_STOP])
        batch = self._batch(out)
        self.index += m
        self.skipped += m - len(batch)
        return batch

    def _batch(self, out: np.ndarray) -> CycleBatch:
        """The usable cycles among the kernel's output rows, as columns."""
        if out.shape[0] <= _FEW:
            return self._few(out)
        used = np.flatnonzero(out[:, ck.C_USABLE] != 0.0)
        if used.size == 0:
            return _EMPTY
        r = out[used]
        table = np.empty((len(CYCLE_FIELDS), used.size))
        np.multiply(r[:, _FROM_KERNEL].T, _SCALE, out=table[1:-1])
        ends = r[:, ck.C_END]
        # Python's round (correctly rounded), as the values always were
        table[0] = [round(e - self.t0, 9) for e in ends.tolist()]
        table[-1] = self._temperature_at(ends) if self._slow_t.size else math.nan
        return CycleBatch.of_table(self.index + used, table)

    def _few(self, out: np.ndarray) -> CycleBatch:
        """:meth:`_batch` for a live block's cycle or two, in plain Python (the same values:
        the per-call cost of the array code exceeds the work here)."""
        rows = [(i, r) for i, r in enumerate(out.tolist()) if r[ck.C_USABLE]]
        if not rows:
            return _EMPTY
        ends = [r[ck.C_END] for _, r in rows]
        if self._slow_t.size:
            temps = self._temperature_at(np.array(ends)).tolist()
        else:
            temps = [math.nan] * len(rows)
        table = [
            [round(e - self.t0, 9), *(r[c] * s for c, s in _FROM_KERNEL_SCALED), temp]
            for (_, r), e, temp in zip(rows, ends, temps, strict=True)
        ]
        index = np.array([self.index + i for i, _ in rows], dtype=np.int64)
        return CycleBatch.of_table(index, np.array(table).T.copy())


#: The kernel's output column of each CYCLE_FIELDS field between ``t_s`` and the
#: temperature, and its scale (m to µm for the amplitude, target and offset).
_KERNEL_COLUMN = {
    "amplitude_um": (ck.C_AMP, 1e6),
    "target_um": (ck.C_TARGET, 1e6),
    "offset_um": (ck.C_DC, 1e6),
    "thd": (ck.C_THD, 1.0),
    "friction_mean_n": (ck.C_FRICTION, 1.0),
    "friction_coefficient": (ck.C_MU, 1.0),
    "normal_force_n": (ck.C_FN, 1.0),
    "peak_voltage_v": (ck.C_PEAK_V, 1.0),
    "film_pct": (ck.C_FILM, 1.0),
}
_FROM_KERNEL_SCALED = tuple(_KERNEL_COLUMN[name] for name in CYCLE_FIELDS[1:-1])
_FROM_KERNEL = np.array([col for col, _ in _FROM_KERNEL_SCALED])
_SCALE = np.array([scale for _, scale in _FROM_KERNEL_SCALED])[:, None]

#: Up to this many cycles in a block, their metrics are gathered in plain Python.
_FEW = 4

_EMPTY = CycleBatch.concat([])
