"""Per-cycle metrics of a run (the analyzer in :mod:`server.runs.cycles` computes them)."""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass, fields
from typing import Annotated, Any, overload

import numpy as np
from pydantic import BeforeValidator, WithJsonSchema


def _none_is_nan(value: Any) -> Any:
    return math.nan if value is None else value


#: A float that may be NaN ("not measured"); JSON carries NaN as null, read back as NaN.
NanFloat = Annotated[
    float,
    BeforeValidator(_none_is_nan),
    WithJsonSchema({"anyOf": [{"type": "number"}, {"type": "null"}]}),
]


@dataclass(frozen=True)
class CycleMetrics:
    """Metrics of one drive cycle (units in the names; t_s is since motion started).

    ``film_pct``: share of the cycle's samples whose contact potential is above the open
    threshold (``server.devices.rig.FILM_THRESHOLD_V``), %, NaN without a contact channel;
    ``fluid_temperature_c``: the slow channel's latest reading at the cycle's end, NaN when
    the rig has none.
    """

    index: int
    t_s: float
    amplitude_um: float
    target_um: float
    offset_um: float
    thd: float
    friction_mean_n: float
    friction_coefficient: NanFloat
    normal_force_n: float
    peak_voltage_v: float
    film_pct: NanFloat = math.nan
    fluid_temperature_c: NanFloat = math.nan

    def as_dict(self) -> dict[str, float | int]:
        return asdict(self)


#: CycleMetrics fields besides ``index``, in order (the run database's cycle columns).
CYCLE_FIELDS = tuple(f.name for f in fields(CycleMetrics) if f.name != "index")

_ALL_FIELDS = ("index", *CYCLE_FIELDS)


def cycle_metrics_from_rows(rows: Iterable[Sequence[Any]]) -> list[CycleMetrics]:
    """CycleMetrics from value rows in field order (index first), without the frozen
    dataclass's per-field ``object.__setattr__`` calls (half the cost per row; 225,000
    rows per ISO run): the instance dict is set in one step."""
    new, setattr_ = object.__new__, object.__setattr__
    out = []
    for row in rows:
        m = new(CycleMetrics)
        setattr_(m, "__dict__", dict(zip(_ALL_FIELDS, row, strict=True)))
        out.append(m)
    return out


class CycleBatch(Sequence[CycleMetrics]):
    """Consecutive cycles of a run as columns: ``index`` (int64) and every
    :data:`CYCLE_FIELDS` (float64), all of one length, oldest first.

    What the analyzer makes per block (225,000 cycles in an ISO run): the recorder, the
    interlocks, the run's statistics and the conformance read the columns; the rows
    (:class:`CycleMetrics`) are made only when asked for (a viewer's ``cycles`` message),
    once, and the batch reads as the sequence of them."""

    __slots__ = ("_rows", "columns")

    def __init__(self, columns: Mapping[str, np.ndarray]) -> None:
        n = len(columns["index"])
        cols: dict[str, np.ndarray] = {"index": np.asarray(columns["index"], dtype=np.int64)}
        for name in CYCLE_FIELDS:
            a = np.asarray(columns[name], dtype=np.float64)
            if a.shape != (n,):
                raise ValueError(f"cycle column {name}: shape {a.shape}, expected ({n},)")
            cols[name] = a
        self.columns: Mapping[str, np.ndarray] = cols
        self._rows: list[CycleMetrics] | None = None

    @classmethod
    def of_table(cls, index: np.ndarray, table: np.ndarray) -> CycleBatch:
        """A batch over ``table`` (float64, one C-contiguous row per :data:`CYCLE_FIELDS`
        field, in that order; a column per cycle) and the cycles' ``index`` (int64), without
        copies or checks: the analyzer's path, once per block."""
        batch = cls.__new__(cls)
        cols = dict(zip(CYCLE_FIELDS, table, strict=True))
        cols["index"] = index
        batch.columns = cols
        batch._rows = None
        return batch

    @classmethod
    def from_rows(cls, rows: Sequence[CycleMetrics]) -> CycleBatch:
        """The batch of ``rows`` (a batch is returned as it is)."""
        if isinstance(rows, CycleBatch):
            return rows
        table = np.array([[getattr(r, f) for f in _ALL_FIELDS] for r in rows], dtype=np.float64)
        table = table.reshape(len(rows), len(_ALL_FIELDS))
        batch = cls(dict(zip(_ALL_FIELDS, table.T, strict=True)))
        batch._rows = list(rows)
        return batch

    @classmethod
    def concat(cls, batches: Sequence[CycleBatch]) -> CycleBatch:
        """One batch of consecutive batches."""
        if len(batches) == 1:
            return batches[0]
        if not batches:
            return cls({f: np.zeros(0) for f in _ALL_FIELDS})
        return cls({f: np.concatenate([b.columns[f] for b in batches]) for f in _ALL_FIELDS})

    def rows(self) -> list[CycleMetrics]:
        """The cycles as CycleMetrics (made on the first call, then kept)."""
        if self._rows is None:
            lists = [self.columns[f].tolist() for f in _ALL_FIELDS]
            self._rows = cycle_metrics_from_rows(zip(*lists, strict=True))
        return self._rows

    def tail(self, n: int) -> CycleBatch:
        """The last ``n`` cycles (all of them when there are fewer)."""
        if n >= len(self):
            return self
        return CycleBatch({f: a[len(self) - n :] for f, a in self.columns.items()})

    def __len__(self) -> int:
        return int(self.columns["index"].shape[0])

    @overload
    def __getitem__(self, i: int) -> CycleMetrics: ...
    @overload
    def __getitem__(self, i: slice) -> list[CycleMetrics]: ...
    def __getitem__(self, i: int | slice) -> CycleMetrics | list[CycleMetrics]:
        if isinstance(i, int) and self._rows is None:
            k = range(len(self))[i]
            return cycle_metrics_from_rows([[self.columns[f][k].item() for f in _ALL_FIELDS]])[0]
        return self.rows()[i]

    def __iter__(self) -> Iterator[CycleMetrics]:
        return iter(self.rows())

    def __repr__(self) -> str:
        return f"CycleBatch({len(self)} cycles)"
