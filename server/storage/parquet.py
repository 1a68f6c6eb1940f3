"""Samples and cycles of a run as Parquet, streamed one row group at a time.

The same columns, units, window and decimation as the CSV exports (:mod:`server.storage.export`),
but the values at full float64 precision (the CSV rounds to fixed decimals). The CSV header's
``#`` lines are the schema's key-value metadata (``run_id``, ``spec``, ``outcome``, ``units``,
...), and each field carries its ``unit`` and ``description`` in its field metadata. Columns
are zstd-compressed. ``pandas.read_parquet`` and ``polars.read_parquet`` read the files as
they are.

Memory stays flat: a row group is written as soon as its rows are read from the raw file and
its bytes are handed to the caller before the next one is read.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from sqlalchemy.engine import Row

from server.storage.db import RunDatabase
from server.storage.export import (
    CYCLE_COLUMNS,
    CYCLE_ITEMS,
    SampleExport,
    SampleWindow,
    cycle_pages,
    describe,
    header_items,
)

#: Rows per row group: ~8 MB of float64 columns before compression.
ROWS_PER_GROUP = 131_072
#: Cycles per database page (and row group).
CYCLES_PER_GROUP = 50_000


class _Sink:
    """A write-only file that keeps what was written until :meth:`take` hands it out."""

    def __init__(self) -> None:
        self._parts: list[bytes] = []
        self._pos = 0
        self.closed = False

    def write(self, data: Any) -> int:
        b = bytes(data)
        self._parts.append(b)
        self._pos += len(b)
        return len(b)

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        return None

    def close(self) -> None:
        self.closed = True

    def take(self) -> bytes:
        out = b"".join(self._parts)
        self._parts = []
        return out


def _metadata(items: list[tuple[str, str]]) -> dict[bytes, bytes]:
    out: dict[bytes, bytes] = {}
    for key, value in items:
        k = "export" if key == "HFRR Dashboard run export" else key
        out[k.encode()] = str(value).encode()
    return out


def _field(name: str, type_: pa.DataType, unit: str, description: str) -> pa.Field:
    return pa.field(name, type_, metadata={"unit": unit or "1", "description": description})


def _stream(
    schema: pa.Schema, groups: Iterator[dict[str, np.ndarray]], empty: dict[str, np.ndarray]
) -> Iterator[bytes]:
    sink = _Sink()
    # no dictionary pages: sampled floats rarely repeat, and trying costs 4x the time
    writer = pq.ParquetWriter(sink, schema, compression="zstd", use_dictionary=False)
    try:
        wrote = False
        for cols in groups:
            writer.write_table(pa.table(cols, schema=schema))
            wrote = True
            chunk = sink.take()
            if chunk:
                yield chunk
        if not wrote:
            writer.write_table(pa.table(empty, schema=schema))
    finally:
        writer.close()
    yield sink.take()


def iter_samples_parquet(
    row: Row[Any],
    data_dir: Path,
    window: SampleWindow,
    *,
    live: bool = False,
    rows_per_group: int = ROWS_PER_GROUP,
) -> Iterator[bytes]:
    """The samples of a run in ``window`` as a Parquet file, in pieces (one row group each)."""
    with SampleExport(row, data_dir, window) as ex:
        fields = [_field(c.name, pa.float64(), c.unit, describe(c.name)) for c in ex.columns]
        meta = _metadata(header_items(row, "raw samples", ex.items(), live))
        schema = pa.schema(fields, metadata=meta)
        names = [c.name for c in ex.columns]
        groups = (dict(zip(names, b, strict=True)) for b in ex.blocks(rows_per_group))
        empty = {n: np.zeros(0) for n in names}
        yield from _stream(schema, groups, empty)


def iter_cycles_parquet(
    db: RunDatabase, row: Row[Any], *, live: bool = False, page: int = CYCLES_PER_GROUP
) -> Iterator[bytes]:
    """The per-cycle metrics of a run as a Parquet file (``index`` int64, the rest float64)."""
    fields = [
        _field(n, pa.int64() if n == "index" else pa.float64(), u, d)
        for n, _, u, d in CYCLE_COLUMNS
    ]
    schema = pa.schema(fields, metadata=_metadata(header_items(row, "cycles", CYCLE_ITEMS, live)))
    names = [c[0] for c in CYCLE_COLUMNS]
    groups = ({n: cols[n] for n in names} for cols in cycle_pages(db, row.id, page))
    empty = {n: np.zeros(0, dtype=np.int64 if n == "index" else np.float64) for n in names}
    yield from _stream(schema, groups, empty)
