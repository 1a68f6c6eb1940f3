"""Exports of a run: samples and cycles as CSV (streamed, constant memory), cycles as JSON.

CSV files start with ``#`` comment lines (run id, spec JSON, recipe, outcome, units, software
versions), then one header row whose names carry the units (``t_s``, ``position_um``, ...),
then RFC 4180 rows (CRLF). They load with ``pandas.read_csv(path, comment="#")``.

Samples are exported in the units of the live display: lengths in µm (stored in m), the rest
in SI. ``t_s`` is the time since the run's first sample. Fixed decimals per column (see
:func:`sample_export_columns`), chosen below the resolution of the stored values (float32
carries ~7 significant digits: 0.001 µm up to 8 mm of travel).
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
from sqlalchemy.engine import Row

from server import __version__
from server.devices.rig import SAMPLE_COLUMNS
from server.model.cycles import CYCLE_FIELDS
from server.model.runlog import CycleColumns, RunDescription, RunDetail
from server.storage.csvfmt import comment_lines, csv_line, format_rows
from server.storage.db import RunDatabase, clean_json
from server.storage.prefetch import prefetched
from server.storage.rawfile import RawColumn, RawFormatError, RawReader, unit_of
from server.storage.slow import decimated, read_slow

#: Rows formatted per CSV chunk: ~1.2 MB of text, ~5 ms of formatting; larger chunks are
#: no faster and multiply the copies the HTTP stack holds (measured in bench/csv_export.py).
ROWS_PER_CHUNK = 16_384

_DESCRIPTIONS = {
    "t_s": "time since motion start (the heating phase before it is negative)",
    "position_um": "measured (encoder) position",
    "voltage_v": "applied coil voltage",
    "friction_n": "friction sensor (contact friction)",
    "normal_force_n": "load cell",
    "amplitude_um": "controller's amplitude estimate",
    "offset_um": "controller's offset estimate",
    "target_um": "target amplitude (after the soft ramp)",
    "true_position_um": "true position of the simulated plant (sim only)",
    "contact_potential_v": "ball/disc contact potential (0 = metal contact; empty: no channel)",
}

#: Decimals of the exported columns that differ from their unit's default.
_DECIMALS = {"contact_potential_v": 5}  # 10 µV: the film threshold is 7.5 mV

#: Decimals of the cycle and slow exports by unit (the name's, :func:`unit_of`).
_UNIT_DECIMALS = {"": 0, "s": 6, "µm": 4, "1": 6, "N": 5, "V": 4, "%": 2, "°C": 3}


def _export_columns(
    descriptions: dict[str, str], decimals: dict[str, int] | None = None
) -> tuple[tuple[str, int, str, str], ...]:
    """(name, decimals, unit, description) of each column: the unit from the name, the
    decimals from the unit unless ``decimals`` says otherwise."""
    own = decimals or {}
    return tuple(
        (name, own.get(name, _UNIT_DECIMALS[unit_of(name)]), unit_of(name), text)
        for name, text in descriptions.items()
    )


#: Cycle CSV / JSON columns: name, decimals, unit, description.
CYCLE_COLUMNS = _export_columns(
    {
        "index": "cycle number since the run started",
        "t_s": "end of the cycle, since the run started",
        "amplitude_um": "fitted first-harmonic amplitude",
        "target_um": "target amplitude at the end of the cycle",
        "offset_um": "fitted mean position",
        "thd": "total harmonic distortion, harmonics 2-4 over the first",
        "friction_mean_n": "mean |friction| over the cycle",
        "friction_coefficient": "mean |friction| / mean normal force",
        "normal_force_n": "mean normal force",
        "peak_voltage_v": "peak |coil voltage|",
        "film_pct": "share of samples with the contact electrically open",
        "fluid_temperature_c": "bath reading at the end of the cycle",
    }
)
#: The cycles export's own header items (CSV and Parquet): the units of its columns.
CYCLE_ITEMS = (("units", "; ".join(f"{n} [{u or '1'}] {d}" for n, _, u, d in CYCLE_COLUMNS)),)

#: Slow channel CSV / JSON columns (10 Hz): name, decimals, unit, description.
SLOW_EXPORT_COLUMNS = _export_columns(
    {
        "t_s": "time since motion start (the heating phase before it is negative)",
        "fluid_temperature_c": "bath (fluid) temperature",
        "heater_duty": "heater duty the loop commanded, 0-1",
        "ambient_temperature_c": "lab air temperature",
        "ambient_rh_pct": "lab relative humidity",
    },
    decimals={"t_s": 3, "heater_duty": 4, "ambient_rh_pct": 3},
)

#: The end-of-test summary figures every CSV header carries (None: "not measured").
SUMMARY_HEADER = (
    "friction_coefficient_mean",
    "film_pct_mean",
    "fluid_temperature_c_mean",
    "fluid_temperature_c_min",
    "fluid_temperature_c_max",
    "ambient_temperature_c_start",
    "ambient_temperature_c_end",
    "ambient_rh_pct_start",
    "ambient_rh_pct_end",
    "heating_time_s",
    "simulated_mwsd_um",
    "simulated_scar_x_um",
    "simulated_scar_y_um",
)


@dataclass(frozen=True)
class ExportColumn:
    """A stored column as exported: source name, exported name, scale, decimals, unit."""

    source: str
    name: str
    scale: float
    decimals: int
    unit: str


def sample_export_columns(stored: Sequence[RawColumn], rate_hz: float) -> list[ExportColumn]:
    """Exported columns for stored ones: ``*_m`` -> ``*_um`` (x1e6, 3 decimals = 1 nm),
    ``t_s`` at the decimals of the sample period, V at 4 and N at 5 decimals."""
    t_dec = max(0, math.ceil(math.log10(rate_hz) - 1e-9)) if rate_hz > 0 else 6
    out = []
    for c in stored:
        unit = unit_of(c.name)
        if c.name == "t_s":
            out.append(ExportColumn(c.name, "t_s", 1.0, t_dec, "s"))
        elif unit == "m":
            out.append(ExportColumn(c.name, c.name[:-2] + "_um", 1e6, 3, "µm"))
        elif unit == "V":
            out.append(ExportColumn(c.name, c.name, 1.0, _DECIMALS.get(c.name, 4), "V"))
        elif unit == "N":
            out.append(ExportColumn(c.name, c.name, 1.0, 5, "N"))
        else:
            out.append(ExportColumn(c.name, c.name, 1.0, 6, unit))
    return out


def iso(t: float | None) -> str:
    """Unix seconds as ISO 8601 UTC (``...Z``), '' for None."""
    if t is None:
        return ""
    return datetime.fromtimestamp(t, UTC).isoformat().replace("+00:00", "Z")


def _describe_fields(row: Row[Any], spec: dict[str, object]) -> dict[str, object]:
    return {
        "run_id": row.id,
        "rig_id": row.rig_id,
        "outcome": row.state,
        "reason": row.reason,
        "started_at": row.started_at,
        "started_at_iso": iso(row.started_at),
        "ended_at": row.ended_at,
        "ended_at_iso": iso(row.ended_at),
        "operator": row.operator,
        "sample_label": row.sample_label,
        "specimen_label": row.specimen_label,
        "recipe": row.recipe,
        "controller": row.controller,
        "frequency_hz": spec.get("frequency_hz"),
        "amplitude_um": spec.get("amplitude_um"),
        "duration_s": spec.get("duration_s"),
        "elapsed_s": row.elapsed_s,
        "samples": row.samples,
        "size_bytes": row.raw_bytes + (row.slow_bytes or 0) + (row.cycles_bytes or 0),
        "summary": json.loads(row.summary_json or "{}"),
        "storage_error": row.storage_error,
        "result": json.loads(row.result_json) if row.result_json else None,
        "conformance": json.loads(row.conformance_json) if row.conformance_json else None,
    }


def describe_run(row: Row[Any]) -> RunDescription:
    """A run row as the run list returns it."""
    spec = json.loads(row.spec_json)
    return RunDescription.model_validate(clean_json(_describe_fields(row, spec)))


def describe_run_detail(row: Row[Any]) -> RunDetail:
    """A run row with its spec, gains, trip values and provenance (events added by the
    caller)."""
    spec = json.loads(row.spec_json)
    out = _describe_fields(row, spec)
    out.update(
        spec=spec,
        gains=json.loads(row.gains_json or "{}"),
        values=json.loads(row.values_json or "{}"),
        started_by=row.started_by,
        software_version=row.software_version,
        raw_path=row.raw_path,
    )
    return RunDetail.model_validate(clean_json(out))


def _header(row: Row[Any], kind: str, items: Sequence[tuple[str, str]], live: bool) -> str:
    return comment_lines(header_items(row, kind, items, live))


#: The last header item of an export of a run still being recorded.
LIVE_ITEM = ("live", "run still going: exported up to the last flush")


def header_items(
    row: Row[Any], kind: str, items: Sequence[tuple[str, str]], live: bool = False
) -> list[tuple[str, str]]:
    """The (key, value) pairs an export starts with: the run, its spec and outcome, then
    ``items``, then :data:`LIVE_ITEM` if ``live`` (the CSV's ``#`` lines, the Parquet
    schema's key-value metadata)."""
    outcome = row.state + (f" ({row.reason})" if row.reason else "")
    base = [
        ("HFRR Dashboard run export", kind),
        ("run_id", row.id),
        ("rig_id", row.rig_id),
        ("outcome", outcome),
        ("started_at", iso(row.started_at)),
        ("ended_at", iso(row.ended_at)),
        ("recipe", row.recipe or "(none)"),
        ("operator", row.operator),
        ("sample_label", row.sample_label),
        ("specimen_label", row.specimen_label),
        ("spec", row.spec_json),
        ("recorded_by_software_version", row.software_version),
        ("exported_by_software_version", __version__),
        ("exported_at", iso(datetime.now(UTC).timestamp())),
    ]
    base.append(("motion_started_at_rig_s", _num(row.t_motion_s, 6, "motion never started")))
    base += summary_items(row)
    if row.storage_error:
        base.append(("storage_error", row.storage_error))
    if row.raw_retained:
        base.append(("raw_retention", f"{row.raw_retained} (full-rate samples past retention)"))
    if row.conformance_json:
        conf = json.loads(row.conformance_json)
        base.append(("conformance", f"{conf.get('status')}: {row.conformance_json}"))
    if row.result_json:
        res = json.loads(row.result_json)
        verdicts = "; ".join(v.get("text", "") for v in res.get("verdicts", []))
        base.append(("result", f"{res.get('result_basis')} {res.get('result_um')} um; {verdicts}"))
        base.append(("result_json", row.result_json))
    return [*base, *items, *([LIVE_ITEM] if live else [])]


def _num(v: Any, digits: int, missing: str = "not measured") -> str:
    if isinstance(v, int | float) and math.isfinite(v):
        return f"{v:.{digits}f}".rstrip("0").rstrip(".") if digits else f"{v:.0f}"
    return missing


def summary_items(row: Row[Any]) -> list[tuple[str, str]]:
    """The end-of-test summary as header items (``summary.<figure>``)."""
    summary = json.loads(row.summary_json or "{}")
    return [(f"summary.{name}", _num(summary.get(name), 6)) for name in SUMMARY_HEADER]


def run_origin(row: Row[Any], first_t_s: float) -> float:
    """Rig time that run time 0 stands for: motion start, else the first sample (s)."""
    t = row.t_motion_s
    return float(t) if t is not None and math.isfinite(t) else first_t_s


def open_raw(row: Row[Any], data_dir: Path) -> RawReader | None:
    """The run's raw file, or None when it has none (no samples, or a torn file header)."""
    try:
        return RawReader(data_dir / row.raw_path) if row.raw_path else None
    except (FileNotFoundError, RawFormatError):
        return None


@dataclass(frozen=True)
class SampleWindow:
    """Which samples an export holds: every ``decimate``-th (by sample index since the run's
    first sample) with ``start_s <= t_s < end_s`` (s; None: no bound)."""

    decimate: int = 1
    start_s: float | None = None
    end_s: float | None = None

    @property
    def suffix(self) -> str:
        """The file name's mark of a decimated download."""
        return f"-every{self.decimate}" if self.decimate > 1 else ""


#: Every sample of the run.
WHOLE_RUN = SampleWindow()


def iter_samples_csv(
    row: Row[Any],
    data_dir: Path,
    window: SampleWindow = WHOLE_RUN,
    *,
    live: bool = False,
    rows_per_chunk: int = ROWS_PER_CHUNK,
) -> Iterator[bytes]:
    """The samples CSV of a run, in pieces of about ``rows_per_chunk`` rows.

    ``t_s`` counts from motion start (heating before it: negative), or from the first
    sample when the motion never started; ``window`` says which samples. A run still being
    written is exported up to its last complete chunk on disk.
    The next pieces are made in a thread while the caller sends the current one
    (:func:`server.storage.prefetch.prefetched`).
    """
    return prefetched(lambda: _samples_csv(row, data_dir, window, live, rows_per_chunk))


def _samples_csv(
    row: Row[Any], data_dir: Path, window: SampleWindow, live: bool, rows_per_chunk: int
) -> Iterator[bytes]:
    with SampleExport(row, data_dir, window) as ex:
        names = [c.name for c in ex.columns]
        head = _header(row, "raw samples", ex.items(), live) + csv_line(names)
        yield head.encode()
        decimals = [c.decimals for c in ex.columns]
        for block in ex.blocks(rows_per_chunk):
            yield format_rows(block, decimals)


class SampleExport:
    """The exported sample columns of a run, read from its raw file in blocks.

    Shared by the CSV and the Parquet downloads: the same columns, units, window and
    decimation. Use as a context manager (it holds the raw file open).
    """

    def __init__(self, row: Row[Any], data_dir: Path, window: SampleWindow = WHOLE_RUN) -> None:
        self.row = row
        self.window = window
        self.reader = open_raw(row, data_dir)
        if self.reader is None:
            stored = [RawColumn(c, "<f8", unit_of(c)) for c in SAMPLE_COLUMNS]
            self.rate_hz = 10_000.0
        else:
            stored = list(self.reader.columns)
            self.rate_hz = float(self.reader.meta.get("sample_rate_hz", 10_000.0))
        self.columns = sample_export_columns(stored, self.rate_hz)

    def __enter__(self) -> SampleExport:
        return self

    def __exit__(self, *exc: object) -> None:
        if self.reader is not None:
            self.reader.close()

    def items(self) -> list[tuple[str, str]]:
        """Header items of the samples export (rate, decimation, window, units)."""
        units = "; ".join(
            f"{c.name} [{c.unit or '1'}] {describe(c.name)}".rstrip() for c in self.columns
        )
        start, end, decimate = self.window.start_s, self.window.end_s, self.window.decimate
        items = [
            ("sample_rate_hz", f"{self.rate_hz:g}"),
            ("decimate", f"{decimate} (every {decimate}-th sample)"),
            (
                "window_s",
                f"{start if start is not None else 0} to "
                f"{end if end is not None else 'end'} (start <= t_s < end)",
            ),
            ("units", units),
        ]
        return items

    def blocks(self, min_rows: int) -> Iterator[np.ndarray]:
        """The exported columns (float64, export units) as (columns, rows) blocks of at least
        ``min_rows`` rows (the last one shorter)."""
        pending: list[np.ndarray] = []
        n_pending = 0
        for block in self._chunks():
            pending.append(block)
            n_pending += block.shape[1]
            if n_pending >= min_rows:
                yield pending[0] if len(pending) == 1 else np.concatenate(pending, axis=1)
                pending, n_pending = [], 0
        if pending:
            yield pending[0] if len(pending) == 1 else np.concatenate(pending, axis=1)

    def _chunks(self) -> Iterator[np.ndarray]:
        reader = self.reader
        if reader is None:
            return
        chunks = reader.chunks()
        if not chunks:
            return
        start_s, end_s, decimate = self.window.start_s, self.window.end_s, self.window.decimate
        t0 = run_origin(self.row, chunks[0].t_first_s)
        base = chunks[0].first_index
        eps = 0.25 / self.rate_hz
        t_from = None if start_s is None else t0 + start_s - eps
        t_to = None if end_s is None else t0 + end_s
        for info, data in reader.iter_chunks(t_from, t_to):
            t = data["t_s"].astype(np.float64) - t0
            keep: np.ndarray | None = None
            if start_s is not None:
                keep = t >= start_s - eps
            if end_s is not None:
                k = t < end_s - eps
                keep = k if keep is None else keep & k
            if decimate > 1:
                first = info.first_index - base
                k = (np.arange(first, first + info.n_rows) % decimate) == 0
                keep = k if keep is None else keep & k
            n = info.n_rows if keep is None else int(np.count_nonzero(keep))
            if n == 0:
                continue
            block = np.empty((len(self.columns), n), dtype=np.float64)
            for j, c in enumerate(self.columns):
                a = t if c.source == "t_s" else data[c.source]
                np.multiply(a if keep is None else a[keep], c.scale, out=block[j])
            yield block


def describe(name: str) -> str:
    """What an exported sample column is ('' when unknown)."""
    return _DESCRIPTIONS.get(name, "")


def iter_cycles_csv(
    db: RunDatabase, row: Row[Any], *, live: bool = False, page: int = 50_000
) -> Iterator[bytes]:
    """The per-cycle metrics CSV of a run, a page of cycles at a time."""
    head = _header(row, "cycles", CYCLE_ITEMS, live) + csv_line([c[0] for c in CYCLE_COLUMNS])
    yield head.encode()
    decimals = [c[1] for c in CYCLE_COLUMNS]
    for cols in cycle_pages(db, row.id, page):
        yield format_rows([cols[c[0]].astype(np.float64) for c in CYCLE_COLUMNS], decimals)


def cycle_pages(db: RunDatabase, run_id: str, page: int) -> Iterator[dict[str, np.ndarray]]:
    """A run's cycles as columns, ``page`` cycles at a time (``index`` = ``idx``)."""
    after = -1
    while True:
        cols = db.cycle_arrays(run_id, after, page)
        if cols["idx"].size == 0:
            return
        cols["index"] = cols["idx"]
        yield cols
        after = int(cols["idx"][-1])


def cycles_columns(db: RunDatabase, run_id: str, max_points: int | None) -> CycleColumns:
    """Columnar cycles for plots; with ``max_points``, every k-th cycle index so that at
    most ``max_points`` cycles come back (``stride`` = k)."""
    last = db.last_cycle_index(run_id)
    stride = 1
    if max_points is not None and last is not None and last + 1 > max_points:
        stride = math.ceil((last + 1) / max_points)
    names = ["index", *CYCLE_FIELDS]
    cols = db.cycle_arrays(run_id, stride=stride)
    cols["index"] = cols["idx"]
    columns: dict[str, list[int | float | None]] = {}
    for name in names:
        a = cols[name]
        values: list[Any] = a.tolist()
        if a.dtype.kind == "f" and not np.isfinite(a).all():
            values = [None if v != v or v in (math.inf, -math.inf) else v for v in values]
        columns[name] = values
    return CycleColumns(
        run_id=run_id,
        stride=stride,
        points=len(columns["index"]),
        units={n: u for n, _, u, _ in CYCLE_COLUMNS},
        columns=columns,
    )


def open_slow(row: Row[Any], data_dir: Path) -> dict[str, np.ndarray] | None:
    """The run's slow series (float64 columns, rig time), or None when it has none."""
    try:
        return read_slow(data_dir / row.slow_path) if row.slow_path else None
    except (FileNotFoundError, RawFormatError):
        return None


def iter_slow_csv(row: Row[Any], data_dir: Path, *, live: bool = False) -> Iterator[bytes]:
    """The slow channels CSV of a run (10 Hz rows; ``t_s`` since motion start)."""
    units = "; ".join(f"{n} [{u}] {d}" for n, _, u, d in SLOW_EXPORT_COLUMNS)
    items = [("sample_rate_hz", "10 (slow channels)"), ("units", units)]
    cols = open_slow(row, data_dir)
    if cols is None:
        items.append(("slow_channels", "none recorded (the rig has no temperature channel)"))
    names = [c[0] for c in SLOW_EXPORT_COLUMNS]
    yield (_header(row, "slow channels", items, live) + csv_line(names)).encode()
    if cols is None or cols["t_s"].size == 0:
        return
    t0 = run_origin(row, float(cols["t_s"][0]))
    out = [cols["t_s"] - t0 if n == "t_s" else cols[n] for n in names]
    decimals = [c[1] for c in SLOW_EXPORT_COLUMNS]
    for i in range(0, out[0].size, ROWS_PER_CHUNK):
        yield format_rows([a[i : i + ROWS_PER_CHUNK] for a in out], decimals)


def slow_columns_json(row: Row[Any], data_dir: Path, max_points: int | None) -> CycleColumns:
    """The slow series, columnar for plots (``t_s`` since motion start); with
    ``max_points``, every k-th row (``stride`` = k)."""
    names = [c[0] for c in SLOW_EXPORT_COLUMNS]
    cols = open_slow(row, data_dir)
    columns: dict[str, list[int | float | None]] = {n: [] for n in names}
    stride = 1
    if cols is not None and cols["t_s"].size:
        stride, cols = decimated(cols, max_points)
        t0 = run_origin(row, float(cols["t_s"][0]))
        for n in names:
            a = cols["t_s"] - t0 if n == "t_s" else cols[n]
            columns[n] = [round(float(v), 4) if math.isfinite(v) else None for v in a]
    return CycleColumns(
        run_id=row.id,
        stride=stride,
        points=len(columns["t_s"]),
        units={n: u for n, _, u, _ in SLOW_EXPORT_COLUMNS},
        columns=columns,
    )
