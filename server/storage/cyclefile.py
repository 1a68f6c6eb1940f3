"""A run's per-cycle metrics in a raw file beside its samples, and their per-second means.

Since issue 15 the cycles are not database rows: the recorder appends them to
``runs/<run_id>.cycles.hfrr``, a raw file of :mod:`server.storage.rawfile` (format v2: CRC'd,
zstd chunks; torn tail ignored) with the columns ``idx`` (int64, the cycle index) and every
``CycleMetrics`` field as float64 (lossless: what the database held), written and synced in
the same writer tick as the samples, before the database commit. Each chunk's
``first_index`` is its first cycle index, so a page after a given index skips chunks by
their headers. The database keeps per-second means (:func:`second_means`, table
``cycle_seconds``) for browsing. Runs recorded before keep their rows in the ``cycles``
table and are read from there (:class:`server.storage.db.RunDatabase`).
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from server.model.cycles import CYCLE_FIELDS, CycleBatch, CycleMetrics
from server.storage.rawfile import RawColumn, RawFormatError, RawReader, unit_of

#: A run's cycles file: ``runs/<run_id>.cycles.hfrr`` beside its raw sample file.
CYCLES_SUFFIX = ".cycles.hfrr"
#: Column names in the file and in :func:`read_cycles`' arrays (``idx`` = CycleMetrics.index).
NAMES = ("idx", *CYCLE_FIELDS)
#: The CycleMetrics attributes of NAMES, in order.
NAMES_OF_FIELDS = ("index", *CYCLE_FIELDS)


def cycle_columns() -> list[RawColumn]:
    """The file's columns: ``idx`` int64, the metrics float64 (bit for bit the values)."""
    return [RawColumn("idx", "<i8", "")] + [RawColumn(n, "<f8", unit_of(n)) for n in CYCLE_FIELDS]


def file_columns(batch: CycleBatch) -> dict[str, np.ndarray]:
    """A batch as the file's columns (``idx`` int64, the rest float64)."""
    return {
        name: np.ascontiguousarray(batch.columns[field])
        for name, field in zip(NAMES, NAMES_OF_FIELDS, strict=True)
    }


def batch_of(cols: dict[str, np.ndarray]) -> CycleBatch:
    """The file's columns as a batch (NaN stays NaN)."""
    return CycleBatch(
        {field: cols[name] for name, field in zip(NAMES, NAMES_OF_FIELDS, strict=True)}
    )


def to_arrays(rows: Sequence[CycleMetrics]) -> dict[str, np.ndarray]:
    """Cycles as the file's columns."""
    return file_columns(CycleBatch.from_rows(rows))


def empty() -> dict[str, np.ndarray]:
    return {n: np.zeros(0, dtype=np.int64 if n == "idx" else np.float64) for n in NAMES}


def iter_cycle_chunks(path: Path, after_idx: int = -1) -> Iterator[dict[str, np.ndarray]]:
    """The good chunks of a cycles file with some index above ``after_idx``, in order (rows
    at or below it removed); nothing when the file does not exist or is unreadable."""
    try:
        reader = RawReader(path)
    except (FileNotFoundError, RawFormatError):
        return
    with reader:
        chunks = reader.chunks()
        for k, info in enumerate(chunks):
            if k + 1 < len(chunks) and chunks[k + 1].first_index <= after_idx + 1:
                continue  # every index of this chunk is below the next chunk's first
            cols = reader.read(info)
            if cols is None:
                return  # a torn tail
            if info.first_index <= after_idx:
                keep = cols["idx"] > after_idx
                cols = {n: a[keep] for n, a in cols.items()}
            yield cols


def read_cycles(
    path: Path, after_idx: int = -1, limit: int | None = None, stride: int = 1
) -> dict[str, np.ndarray]:
    """Cycles with ``idx > after_idx`` (every ``stride``-th index), at most ``limit``."""
    parts: list[dict[str, np.ndarray]] = []
    have = 0
    for cols in iter_cycle_chunks(path, after_idx):
        if stride > 1:
            keep = cols["idx"] % stride == 0
            cols = {n: a[keep] for n, a in cols.items()}
        parts.append(cols)
        have += int(cols["idx"].size)
        if limit is not None and have >= limit:
            break
    if not parts:
        return empty()
    out = {n: np.concatenate([p[n] for p in parts]) for n in NAMES}
    if limit is not None:
        out = {n: a[:limit] for n, a in out.items()}
    return out


def count_and_last(path: Path) -> tuple[int, int | None]:
    """(cycles in the good chunks, the last cycle index or None)."""
    n, last = 0, None
    for cols in iter_cycle_chunks(path):
        if cols["idx"].size:
            n += int(cols["idx"].size)
            last = int(cols["idx"][-1])
    return n, last


def to_metrics(cols: dict[str, np.ndarray]) -> list[CycleMetrics]:
    """Columns back to CycleMetrics (NaN stays NaN)."""
    return batch_of(cols).rows()


def second_means(cols: dict[str, np.ndarray], run_id: str) -> list[dict[str, Any]]:
    """Rows of ``cycle_seconds``: per whole second of test time (``second`` = floor(t_s)),
    the cycle count ``n``, the first cycle index ``first_idx`` and each metric's mean over
    its finite values (None when there is none). At most one row per second of test."""
    t = cols["t_s"]
    if t.size == 0:
        return []
    sec = np.floor(np.where(np.isfinite(t), t, -1.0)).astype(np.int64)
    bounds = np.flatnonzero(np.diff(sec)) + 1
    starts = np.concatenate(([0], bounds))
    counts = np.diff(np.concatenate((starts, [t.size])))
    means: dict[str, np.ndarray] = {}
    for name in CYCLE_FIELDS:
        v = cols[name]
        ok = np.isfinite(v)
        s = np.add.reduceat(np.where(ok, v, 0.0), starts)
        k = np.add.reduceat(ok.astype(np.int64), starts)
        means[name] = np.divide(s, k, out=np.full(s.shape, math.nan), where=k > 0)
    rows = []
    for j, start in enumerate(starts.tolist()):
        row: dict[str, Any] = {
            "run_id": run_id,
            "second": int(sec[start]),
            "n": int(counts[j]),
            "first_idx": int(cols["idx"][start]),
        }
        for name in CYCLE_FIELDS:
            mean = float(means[name][j])
            row[name] = mean if math.isfinite(mean) else None
        rows.append(row)
    return rows
