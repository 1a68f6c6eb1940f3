"""The vectorised cycle analyzer against a straightforward per-cycle reference.

The reference fits each cycle on its own with ``numpy.linalg.lstsq`` in local time and takes
means and maxima with plain numpy calls; the analyzer must report the same cycles with the
same values (1e-9 relative) on a simulated run, fed in live-sized and large blocks, also when
a page of samples is missing.
"""

from __future__ import annotations

import math
from dataclasses import astuple, fields

import numpy as np
import pytest

from server.devices.rig import DriveConfig, SampleBlock
from server.devices.sim import simulated_rig
from server.params import CONTROL_PERIOD_S
from server.runs.cycles import CycleAnalyzer, CycleMetrics

FIELDS = [f.name for f in fields(CycleMetrics)]


def dac_record(
    frequency_hz: float, duration_s: float, amplitude_m: float, **config: float
) -> dict[str, np.ndarray]:
    """Columns of a simulated closed-loop DAC run of ``duration_s`` s at 6 N (``config``:
    more DriveConfig fields; bench/cycle_metrics.py records its run here too)."""
    drive = DriveConfig(
        controller="dac",
        frequency_hz=frequency_hz,
        amplitude_m=amplitude_m,
        normal_force_n=6.0,
        travel_limit_m=1e-3,
        **config,
    )
    return simulated_rig.record(drive, duration_s)


def _reference(
    cols: dict[str, np.ndarray], f: float, period: float, t0: float
) -> tuple[list[CycleMetrics], int]:
    """Per-cycle metrics of the whole record, one cycle at a time; and the skipped count."""
    t = cols["t_s"]
    cycle = 1.0 / f
    min_n = max(1, math.floor(cycle / period) - 1)
    out: list[CycleMetrics] = []
    skipped = 0
    j = 0
    a = int(np.searchsorted(t, t0 - 0.5 * period))
    while True:
        end = t0 + (j + 1) * cycle
        b = int(np.searchsorted(t, end - 0.5 * period))
        if b >= t.size:
            return out, skipped
        seg = slice(a, b)
        gapless = b - a < 2 or float(np.max(np.diff(t[seg]))) < 1.5 * period
        if b - a >= 9 and b - a >= min_n and gapless:
            tau = np.arange(b - a) * period
            w = 2 * math.pi * f
            basis = [np.ones(b - a)]
            for k in range(1, 5):
                basis += [np.sin(k * w * tau), np.cos(k * w * tau)]
            coef = np.linalg.lstsq(np.column_stack(basis), cols["position_m"][seg], rcond=None)[0]
            amps = [math.hypot(coef[2 * k - 1], coef[2 * k]) for k in range(1, 5)]
            fr = float(np.mean(np.abs(cols["friction_n"][seg])))
            fn = float(np.mean(cols["normal_force_n"][seg]))
            out.append(
                CycleMetrics(
                    index=j,
                    t_s=round(end - t0, 9),
                    amplitude_um=amps[0] * 1e6,
                    target_um=float(cols["target_m"][b - 1]) * 1e6,
                    offset_um=float(coef[0]) * 1e6,
                    thd=math.sqrt(sum(x * x for x in amps[1:])) / amps[0],
                    friction_mean_n=fr,
                    friction_coefficient=fr / fn,
                    normal_force_n=fn,
                    peak_voltage_v=float(np.max(np.abs(cols["voltage_v"][seg]))),
                )
            )
        else:
            skipped += 1
        j += 1
        a = b


def _feed(cols: dict[str, np.ndarray], analyzer: CycleAnalyzer, block_n: int) -> list:
    out: list[CycleMetrics] = []
    for a in range(0, cols["t_s"].size, block_n):
        block = SampleBlock(first_index=a, columns={c: v[a : a + block_n] for c, v in cols.items()})
        out += analyzer.feed(block)
    return out


@pytest.mark.parametrize("frequency_hz", [50.0, 30.0, 170.0])
@pytest.mark.parametrize("block_s", [0.02, 0.5])
@pytest.mark.parametrize("lost_page", [False, True])
def test_vectorised_cycles_match_the_per_cycle_reference(
    frequency_hz: float, block_s: float, lost_page: bool
) -> None:
    cols = dac_record(frequency_hz, 2.0, 150e-6, ramp_s=0.05)
    if lost_page:
        keep = np.ones(cols["t_s"].size, dtype=bool)
        keep[7000:7400] = False  # a lost page of 40 ms
        cols = {c: v[keep] for c, v in cols.items()}
    t0 = float(cols["t_s"][120])  # the run starts after the first samples
    ref, ref_skipped = _reference(cols, frequency_hz, CONTROL_PERIOD_S, t0)
    analyzer = CycleAnalyzer(frequency_hz, CONTROL_PERIOD_S, t0)
    got = _feed(cols, analyzer, round(block_s / CONTROL_PERIOD_S))
    assert len(ref) > 0.9 * 2.0 * frequency_hz - 20
    assert [c.index for c in got] == [c.index for c in ref]
    assert analyzer.skipped == ref_skipped
    assert (ref_skipped > 0) == lost_page
    for g, r in zip(got, ref, strict=True):
        got_v = [v for k, v in zip(FIELDS, astuple(g), strict=True) if k != "offset_um"]
        expected = [v for k, v in zip(FIELDS, astuple(r), strict=True) if k != "offset_um"]
        np.testing.assert_allclose(got_v, expected, rtol=1e-9, atol=0.0)
        # the offset is round-off (1e-15 µm) once converged: relative to the amplitude
        assert abs(g.offset_um - r.offset_um) <= 1e-9 * r.amplitude_um
