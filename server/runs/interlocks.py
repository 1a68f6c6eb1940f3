"""Interlocks: travel, voltage at the bus, amplitude band, non-finite values, link health.

Checked when armed (before the coil is driven) and on every block; the first one that fires
is returned as a :class:`Trip` and the state machine latches it. Dwell-based checks run on
sample time, so they behave the same at any simulation speed.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from server.devices.rig import RigHealth, SampleBlock
from server.model.cycles import CycleBatch, CycleMetrics
from server.model.values import Values
from server.runs import interlock_kernel as ik
from server.spec import InterlockLimits, TestSpec

#: The columns checked for non-finite values, in order, and their slots in the scan.
_FINITE_SLOTS = (
    ("position_m", ik.NF_POSITION),
    ("voltage_v", ik.NF_VOLTAGE),
    ("amplitude_m", ik.NF_AMPLITUDE),
)


@dataclass(frozen=True)
class Trip:
    """Why a run was tripped, and the values that tripped it (SI, names with units)."""

    reason: str
    values: Values = field(default_factory=dict)


class Interlocks:
    """Per-run interlock state. ``t_start_s`` is the rig time at which the run started."""

    def __init__(self, spec: TestSpec, *, bus_voltage_v: float, t_start_s: float) -> None:
        self.spec = spec
        self.lim = spec.limits
        self.bus_voltage_v = bus_voltage_v
        self.t_start_s = t_start_s
        self._sat_since: float | None = None
        self._band_since: float | None = None
        self._mu_since: float | None = None
        self._found = np.empty(ik.SLOTS, dtype=np.int64)

    @staticmethod
    def arm(spec: TestSpec, health: RigHealth, bus_voltage_v: float) -> Trip | None:
        """Checks before the coil is driven: link up and not stale, limits coherent."""
        if not health.connected:
            return Trip("link_lost", {"connected": False})
        age = health.last_sample_age_s
        if age is not None and age > spec.limits.link_timeout_s:
            return Trip("link_lost", {"last_sample_age_s": age})
        if spec.voltage_amplitude_v is not None and spec.voltage_amplitude_v > bus_voltage_v:
            return Trip(
                "voltage",
                {"voltage_amplitude_v": spec.voltage_amplitude_v, "bus_voltage_v": bus_voltage_v},
            )
        return None

    def check(self, block: SampleBlock) -> Trip | None:
        """Check one block; returns the first trip, or None."""
        c = block.columns
        if block.trip is not None:
            return Trip(block.trip, dict(block.trip_values))
        t = c["t_s"]
        x = c["position_m"]
        limit_m = self.lim.travel_limit_um * 1e-6
        settle_end = self.t_start_s + self.spec.ramp_s + self.lim.settle_s
        found = self._found
        ik.scan(
            t,
            x,
            c["voltage_v"],
            c["amplitude_m"],
            c["target_m"],
            limit_m,
            0.999 * self.bus_voltage_v,
            self.lim.amplitude_band_pct / 100.0,
            settle_end,
            found,
        )
        for name, slot in _FINITE_SLOTS:
            if found[slot] >= 0:
                return Trip("non_finite", {"column": name, "t_s": float(t[found[slot]])})
        if found[ik.OVER_TRAVEL] >= 0:
            j = int(found[ik.OVER_TRAVEL])
            return Trip(
                "travel",
                {
                    "position_um": float(x[j]) * 1e6,
                    "limit_um": self.lim.travel_limit_um,
                    "t_s": float(t[j]),
                },
            )
        trip = self._dwell_voltage(t, int(found[ik.LAST_UNSATURATED]))
        if trip is not None:
            return trip
        if t[-1] < settle_end:
            self._band_since = None
            return None
        return self._dwell_band(t, c["amplitude_m"], c["target_m"], int(found[ik.LAST_INSIDE]))

    def _dwell_voltage(self, t: np.ndarray, last_unsaturated: int) -> Trip | None:
        start, end = _dwell(last_unsaturated, t, self._sat_since)
        self._sat_since = start
        if start is not None and end is not None and end - start > self.lim.voltage_dwell_s:
            return Trip(
                "voltage",
                {
                    "bus_voltage_v": self.bus_voltage_v,
                    "at_bus_for_s": end - start,
                    "dwell_s": self.lim.voltage_dwell_s,
                    "t_s": end,
                },
            )
        return None

    def _dwell_band(
        self, t: np.ndarray, amp: np.ndarray, target: np.ndarray, last_inside: int
    ) -> Trip | None:
        start, end = _dwell(last_inside, t, self._band_since)
        self._band_since = start
        if start is not None and end is not None and end - start > self.lim.amplitude_dwell_s:
            return Trip(
                "amplitude_band",
                {
                    "amplitude_um": float(amp[-1]) * 1e6,
                    "target_um": float(target[-1]) * 1e6,
                    "band_pct": self.lim.amplitude_band_pct,
                    "outside_for_s": end - start,
                    "t_s": end,
                },
            )
        return None

    def check_cycles(self, rows: Sequence[CycleMetrics]) -> Trip | None:
        """Friction cut-offs on the per-cycle friction coefficient, after ramp + settle.

        ``friction_mu_spike``: trip on the first cycle above it. ``friction_mu_limit``: trip
        when mu stays above it for longer than ``friction_mu_hold_s``.
        """
        lim = self.lim
        if lim.friction_mu_limit is None and lim.friction_mu_spike is None:
            return None
        settle_end = self.spec.ramp_s + lim.settle_s
        c = CycleBatch.from_rows(rows).columns
        mu_all = c["friction_coefficient"]
        judged = (c["t_s"] >= settle_end) & np.isfinite(mu_all)
        cut = min(x for x in (lim.friction_mu_limit, lim.friction_mu_spike) if x is not None)
        if not np.any(judged & (mu_all > cut)):  # the common case, without a row object
            if judged.any():
                self._mu_since = None
            return None
        for r in rows:
            if r.t_s < settle_end or not math.isfinite(r.friction_coefficient):
                continue
            mu = r.friction_coefficient
            if lim.friction_mu_spike is not None and mu > lim.friction_mu_spike:
                return Trip(
                    "friction_spike",
                    {"friction_coefficient": mu, "spike": lim.friction_mu_spike, "t_s": r.t_s},
                )
            if lim.friction_mu_limit is None:
                continue
            if mu > lim.friction_mu_limit:
                if self._mu_since is None:
                    self._mu_since = r.t_s
                if r.t_s - self._mu_since > lim.friction_mu_hold_s:
                    return Trip(
                        "friction_cutoff",
                        {
                            "friction_coefficient": mu,
                            "limit": lim.friction_mu_limit,
                            "above_for_s": r.t_s - self._mu_since,
                            "t_s": r.t_s,
                        },
                    )
            else:
                self._mu_since = None
        return None

    def link_timeout(self, silent_for_s: float) -> Trip | None:
        """Link health: no samples for longer than the timeout."""
        return link_timeout(self.lim, silent_for_s)


def link_timeout(limits: InterlockLimits, silent_for_s: float) -> Trip | None:
    """Link health: no samples for longer than ``limits.link_timeout_s`` (also before the
    run's first sample, when the per-run interlock state does not exist yet)."""
    if silent_for_s > limits.link_timeout_s:
        return Trip("link_lost", {"no_samples_for_s": round(silent_for_s, 4)})
    return None


def _dwell(
    last_false: int, t: np.ndarray, since: float | None
) -> tuple[float | None, float | None]:
    """Track a condition across blocks from the block's last sample where it is false
    (-1: none): (time it became continuously true, time of last sample), or (None, None)
    when it is false at the block's end."""
    if last_false == t.shape[0] - 1:
        return None, None
    if last_false >= 0:
        start = float(t[last_false + 1])
    else:
        start = since if since is not None else float(t[0])
    return start, float(t[-1])
