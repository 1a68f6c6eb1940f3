"""The issue-12 parts of a websocket ``page``: the slow rows and the contact potential.

The worker gathers blocks for a page (every ``page_interval_s``); here their slow rows are
decimated to at most :data:`MAX_SLOW_ROWS` per page (the slow channels are 10 Hz; at
``--speed max`` a page spans many of them), and the latest slow values are kept for
``GET /api/rig``.
"""

from __future__ import annotations

import math

import numpy as np

from server.devices.rig import SLOW_COLUMNS, SampleBlock

#: Slow rows a page carries at most.
MAX_SLOW_ROWS = 10
#: Decimals of the slow columns on the wire (t_s as the fast t_s).
_SLOW_DECIMALS = {"t_s": 6, "heater_duty": 4}


def page_slow(blocks: list[SampleBlock]) -> dict[str, list[float | None]] | None:
    """The blocks' slow rows, every k-th so that at most MAX_SLOW_ROWS remain (the newest
    kept), columnar with SLOW_COLUMNS names; None when there are none. NaN -> null."""
    parts = [b.slow for b in blocks if b.slow and len(b.slow.get("t_s", ())) > 0]
    if not parts:
        return None
    n = sum(len(p["t_s"]) for p in parts)
    stride = max(1, math.ceil(n / MAX_SLOW_ROWS))
    keep = np.arange(n - 1, -1, -stride)[::-1]
    out: dict[str, list[float | None]] = {}
    for name in SLOW_COLUMNS:
        a = np.concatenate([p.get(name, np.full(len(p["t_s"]), np.nan)) for p in parts])[keep]
        nd = _SLOW_DECIMALS.get(name, 3)
        out[name] = [round(float(v), nd) if math.isfinite(v) else None for v in a]
    return out


def latest_slow(slow: dict[str, list[float | None]] | None) -> dict[str, float | None] | None:
    """The newest row of a page's slow columns."""
    if not slow or not slow.get("t_s"):
        return None
    return {name: values[-1] for name, values in slow.items()}


def strided(blocks: list[SampleBlock], name: str, stride: int) -> np.ndarray:
    """Every ``stride``-th sample of a column over consecutive blocks, from the first: the
    same as slicing their concatenation, without concatenating the whole blocks."""
    parts, offset = [], 0
    for b in blocks:
        parts.append(b.columns[name][(-offset) % stride :: stride])
        offset += b.n
    return parts[0] if len(parts) == 1 else np.concatenate(parts)


def contact_column(a: np.ndarray) -> list[float] | None:
    """The page's ``contact_potential_v`` (V, 5 decimals) from its decimated samples, or
    None when the rig has no contact channel (all NaN)."""
    if a.size == 0 or not np.isfinite(a).all():
        return None
    out: list[float] = np.round(a, 5).tolist()
    return out
