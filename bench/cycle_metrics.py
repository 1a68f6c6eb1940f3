"""Cost of the per-cycle metrics (``server.runs.cycles.CycleAnalyzer``): cycles per second.

A closed-loop DAC run at 50 Hz / 200 µm / 6 N on the simulated rig (``--duration`` s of
simulated time) is recorded once; its samples are then fed to a fresh analyzer in blocks of
``--block-s`` s (the live worker feeds ~0.02 s blocks, a fast batch run 0.5 s blocks), and the
wall time of ``feed`` alone is measured. The best of ``--repeats`` counts.

Run: ``.venv/bin/python bench/cycle_metrics.py``. Figures on a shared machine are noisy.
The last line is ``cycles_per_s=<number> cycles_per_s_small=<number>`` (blocks of 0.5 s, and
of 0.02 s).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from server.devices.rig import SampleBlock
from server.params import CONTROL_PERIOD_S
from server.runs.cycles import CycleAnalyzer
from tests.test_cycle_metrics import dac_record


def feed_time(cols: dict[str, np.ndarray], frequency_hz: float, block_n: int) -> tuple[float, int]:
    """Wall time (s) of feeding every sample in blocks of ``block_n``, and cycles reported."""
    an = CycleAnalyzer(frequency_hz, CONTROL_PERIOD_S, float(cols["t_s"][0]))
    total = cols["t_s"].size
    blocks = [
        SampleBlock(first_index=a, columns={c: v[a : a + block_n] for c, v in cols.items()})
        for a in range(0, total, block_n)
    ]
    t0 = time.perf_counter()
    cycles = 0
    for b in blocks:
        cycles += len(an.feed(b))
    return time.perf_counter() - t0, cycles


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--duration", type=float, default=20.0, help="simulated s")
    ap.add_argument("--frequency", type=float, default=50.0, help="drive frequency, Hz")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    cols = dac_record(args.frequency, args.duration, 200e-6)
    rates = []
    for block_s in (0.02, 0.5):
        block_n = round(block_s / CONTROL_PERIOD_S)
        best = min(feed_time(cols, args.frequency, block_n)[0] for _ in range(args.repeats))
        _, cycles = feed_time(cols, args.frequency, block_n)
        rates.append(cycles / best)
        print(f"blocks of {block_s:g} s: {cycles} cycles in {best * 1e3:.2f} ms, {rates[-1]:.0f}/s")
    print(f"cycles_per_s={rates[1]:.0f} cycles_per_s_small={rates[0]:.0f}")


if __name__ == "__main__":
    main()
