"""Per-cycle metrics of a run (the analyzer in :mod:`server.runs.cycles` computes them)."""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, fields
from typing import Annotated, Any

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
