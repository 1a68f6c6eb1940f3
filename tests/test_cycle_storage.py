"""Cycles out of the database (issue 15): the per-run cycles file, the per-second means, and
runs recorded before (cycle rows in the old ``cycles`` table) still read."""

from __future__ import annotations

import io
import math
import os
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from sqlalchemy import insert

from server.model.cycles import CYCLE_FIELDS, CycleMetrics
from server.storage import cyclefile, schema
from server.storage.db import RunDatabase, default_url, make_engine
from server.storage.export import cycles_columns, iter_cycles_csv
from server.storage.migrations import MIGRATIONS, migrate
from server.storage.rawfile import RawWriter
from server.storage.recorder import StorageRecorder
from tests.lubricity_blocks import cycle


def _cycle(i: int, f: float = 50.0) -> CycleMetrics:
    return cycle(
        i,
        (i + 1) / f,
        amplitude_um=200.0 + 0.001 * i,
        offset_um=0.5,
        friction_mean_n=0.3 + 1e-5 * i,
        friction_coefficient=0.15,
        film_pct=math.nan if i % 7 == 0 else 80.0,
        fluid_temperature_c=60.0,
    )


def _run_row(run_id: str, cycles_path: str | None) -> dict[str, object]:
    return {
        "id": run_id,
        "rig_id": "sim-1",
        "spec_json": "{}",
        "controller": "dac",
        "gains_json": "{}",
        "operator": "",
        "sample_label": "",
        "specimen_label": "",
        "software_version": "test",
        "started_at": 1.0,
        "state": "completed",
        "values_json": "{}",
        "summary_json": "{}",
        "raw_bytes": 0,
        "samples": 0,
        "elapsed_s": 0.0,
        **({"cycles_path": cycles_path} if cycles_path else {}),
    }


def test_cycles_file_round_trip_paging_stride_and_torn_tail(tmp_path: Path) -> None:
    path = tmp_path / "r.cycles.hfrr"
    w = RawWriter(path, cyclefile.cycle_columns(), {"stream": "cycles"})
    rows = [_cycle(i) for i in range(1000) if i != 500]  # one skipped cycle (a lost page)
    for start in range(0, len(rows), 37):
        part = rows[start : start + 37]
        w.append(part[0].index, cyclefile.to_arrays(part))
    w.close()
    back = cyclefile.to_metrics(cyclefile.read_cycles(path))
    assert [r.index for r in back] == [r.index for r in rows]
    for a, b in zip(back, rows, strict=True):  # bit for bit, NaN kept
        for name in CYCLE_FIELDS:
            x, y = getattr(a, name), getattr(b, name)
            assert x == y or (math.isnan(x) and math.isnan(y)), name
    page = cyclefile.read_cycles(path, after_idx=498, limit=3)
    assert page["idx"].tolist() == [499, 501, 502]
    assert cyclefile.read_cycles(path, stride=100)["idx"].tolist() == [
        0,
        100,
        200,
        300,
        400,
        600,
        700,
        800,
        900,
    ]
    assert cyclefile.count_and_last(path) == (999, 999)
    size = path.stat().st_size
    with open(path, "r+b") as f:  # a torn last chunk: the cycles before it still read
        f.truncate(size - 10)
    n, last = cyclefile.count_and_last(path)
    assert 0 < n < 999 and last is not None and last < 999
    with open(path, "ab") as f:  # a zero-filled tail (power loss) is ignored too
        f.write(b"\0" * 4096)
    assert cyclefile.count_and_last(path) == (n, last)


def test_second_means_one_row_per_second_with_nan_left_out() -> None:
    rows = [_cycle(i) for i in range(250)]  # 5 s at 50 Hz
    means = cyclefile.second_means(cyclefile.to_arrays(rows), "r1")
    assert [m["second"] for m in means] == [0, 1, 2, 3, 4, 5]
    assert sum(m["n"] for m in means) == 250 and means[0]["n"] == 49  # t_s = (i + 1) / 50
    assert means[1]["first_idx"] == 49
    film = [r.film_pct for r in rows[49:99] if not math.isnan(r.film_pct)]
    assert means[1]["film_pct"] == pytest.approx(float(np.mean(film)))
    amp = [r.amplitude_um for r in rows[49:99]]
    assert means[1]["amplitude_um"] == pytest.approx(float(np.mean(amp)))
    assert all(m["run_id"] == "r1" for m in means)


def test_old_database_cycle_rows_still_read_after_the_migration(tmp_path: Path) -> None:
    data = tmp_path / "data"
    data.mkdir()
    url = default_url(data)
    engine = make_engine(url)  # a database at version 4 (before issue 15), with cycle rows
    assert migrate(engine, MIGRATIONS[:4]) == [1, 2, 3, 4]
    rows = [_cycle(i) for i in range(120)]
    with engine.begin() as conn:
        conn.execute(insert(schema.runs).values(**_run_row("old-1", None)))
        RunDatabase.insert_cycles(conn, "old-1", rows)
    engine.dispose()
    db = RunDatabase(url)  # the new software: migration 5 applied, the rows still there
    try:
        assert db.cycles_file("old-1") is None
        assert db.cycle_count("old-1") == 120 and db.last_cycle_index("old-1") == 119
        got = db.cycle_batch("old-1")
        assert [c.index for c in got] == list(range(120))
        assert got[7].film_pct != got[7].film_pct  # NaN (stored as NULL) stays NaN
        assert got[8].film_pct == 80.0
        assert [r.idx for r in db.cycle_page("old-1", 100, 5)] == [101, 102, 103, 104, 105]
        row = db.get_run("old-1")
        df = pd.read_csv(io.BytesIO(b"".join(iter_cycles_csv(db, row))), comment="#")
        assert df["index"].tolist() == list(range(120))
        plot = cycles_columns(db, "old-1", max_points=30)
        assert plot.stride == 4 and plot.columns["index"][:3] == [0, 4, 8]
    finally:
        db.dispose()


def test_recorded_run_keeps_cycles_in_its_file_not_in_the_database(tmp_path: Path) -> None:
    from tests.test_storage import _run, _service

    rec = StorageRecorder(tmp_path / "d", rig_id="sim-1")
    svc = _service(rec)
    try:
        run_id = _run(svc, duration_s=3.0)
        run = svc.run
        assert run is not None
    finally:
        svc.shutdown()
    rec.flush()
    try:
        row = rec.db.get_run(run_id)
        assert row is not None and row.cycles_path == f"runs/{run_id}.cycles.hfrr"
        path = rec.data_dir / row.cycles_path
        assert row.cycles_bytes == path.stat().st_size > 0
        with rec.db.engine.connect() as conn:
            n_rows = conn.execute(
                schema.cycles.select().where(schema.cycles.c.run_id == run_id)
            ).all()
        assert n_rows == []  # nothing in the old table
        n = rec.db.cycle_count(run_id)
        assert n == run.n_cycles > 140
        secs = rec.db.cycle_seconds(run_id)
        assert [s.second for s in secs] == [0, 1, 2, 3][: len(secs)] and len(secs) >= 3
        assert sum(s.n for s in secs) == n
        stored = rec.db.cycle_batch(run_id)
        a, b = stored[-1].as_dict(), run.cycles[-1].as_dict()  # bit for bit, NaN as NaN
        assert {k: v for k, v in a.items() if v == v} == {k: v for k, v in b.items() if v == v}
        assert [k for k, v in a.items() if v != v] == [k for k, v in b.items() if v != v]
    finally:
        rec.close()
    assert os.path.exists(path)
