"""Run log storage without a server: raw file format, CSV formatting, migrations, recorder."""

from __future__ import annotations

import errno
import io
import json
import math
import os
import sqlite3
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
from sqlalchemy import create_engine, inspect, text

from server.devices.sim.simulated_rig import SimulatedRig
from server.model.errors import Unanswered
from server.model.events import ControlAction, StateChange
from server.model.states import RunState
from server.runs.manager import RigService, StorageError
from server.spec import TestSpec
from server.storage import schema
from server.storage.csvfmt import format_rows
from server.storage.db import RunDatabase, default_url, make_engine
from server.storage.export import iter_samples_csv
from server.storage.migrations import MIGRATIONS, Migration, SchemaError, migrate
from server.storage.rawfile import (
    CHUNK_HEADER_SIZE,
    RawColumn,
    RawFormatError,
    RawReader,
    RawWriter,
)
from server.storage.recorder import (
    MB,
    DiskUsage,
    StorageRecorder,
    expected_bytes,
    recover_interrupted,
)
from tests.conftest import postgres_database, wait_for


@pytest.fixture(params=["sqlite", "postgresql"])
def db_url(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[str]:
    """A fresh, empty database: a SQLite file, or a new PostgreSQL database."""
    if request.param == "sqlite":
        (tmp_path / "data").mkdir(exist_ok=True)
        yield default_url(tmp_path / "data")
        return
    with postgres_database("hfrr_test") as url:
        yield url


COLS = [RawColumn("t_s", "<f8", "s"), RawColumn("x_m", "<f4", "m"), RawColumn("u_v", "<f4", "V")]


def get_row(db: RunDatabase, run_id: str) -> Any:
    row = db.get_run(run_id)
    assert row is not None, run_id
    return row


def chunk(first: int, n: int) -> dict[str, np.ndarray]:
    """Deterministic data for sample indices first .. first+n-1."""
    k = np.arange(first, first + n)
    return {"t_s": k * 1e-4, "x_m": np.sin(k * 0.01) * 2e-4, "u_v": np.cos(k * 0.003) * 10}


def write_file(path: Path, sizes: list[int]) -> int:
    w = RawWriter(path, COLS, {"run_id": "r1", "sample_rate_hz": 10_000.0})
    first = 0
    for n in sizes:
        w.append(first, chunk(first, n))
        first += n
    w.close()
    return first


def read_all(path: Path) -> dict[str, np.ndarray]:
    with RawReader(path) as r:
        parts = [cols for _, cols in r.iter_chunks()]
    if not parts:
        return {c.name: np.zeros(0) for c in COLS}
    return {c.name: np.concatenate([p[c.name] for p in parts]) for c in COLS}


def check_prefix(data: dict[str, np.ndarray]) -> None:
    """``data`` is exactly the first samples written by ``chunk`` (after float32 rounding)."""
    n = data["t_s"].size
    ref = chunk(0, n)
    assert np.array_equal(data["t_s"], ref["t_s"])
    assert np.array_equal(data["x_m"], ref["x_m"].astype("<f4"))
    assert np.array_equal(data["u_v"], ref["u_v"].astype("<f4"))


# -- raw file -----------------------------------------------------------------------------
def test_raw_round_trip(tmp_path: Path) -> None:
    path = tmp_path / "r.hfrr"
    total = write_file(path, [1000, 1, 5000, 333])
    with RawReader(path) as r:
        assert r.meta["run_id"] == "r1" and r.meta["sample_rate_hz"] == 10_000.0
        assert [c.name for c in r.columns] == ["t_s", "x_m", "u_v"]
        chunks = r.chunks()
        assert [c.n_rows for c in chunks] == [1000, 1, 5000, 333]
        assert [c.first_index for c in chunks] == [0, 1000, 1001, 6001]
        assert chunks[2].t_first_s == pytest.approx(1001e-4)
        assert r.count() == total and r.torn_bytes == 0 and r.torn_reason is None
    data = read_all(path)
    assert data["t_s"].dtype == np.float64 and data["x_m"].dtype == np.float32
    check_prefix(data)
    assert data["t_s"].size == total


def test_raw_writer_never_overwrites(tmp_path: Path) -> None:
    path = tmp_path / "r.hfrr"
    write_file(path, [10])
    with pytest.raises(FileExistsError):
        RawWriter(path, COLS)


def _good_prefix_size(path: Path, good_chunks: int) -> int:
    with RawReader(path) as r:
        return r.chunks()[good_chunks - 1].end


@pytest.mark.parametrize(
    "cut",
    [1, CHUNK_HEADER_SIZE - 1, CHUNK_HEADER_SIZE, CHUNK_HEADER_SIZE + 5, -1],
    ids=["header-1B", "header-short", "header-only", "payload-short", "last-byte-missing"],
)
def test_torn_tail_is_ignored(tmp_path: Path, cut: int) -> None:
    path = tmp_path / "r.hfrr"
    write_file(path, [700, 700, 700])
    good = _good_prefix_size(path, 2)
    full = path.stat().st_size
    os.truncate(path, good + cut if cut > 0 else full + cut)
    data = read_all(path)
    assert data["t_s"].size == 1400
    check_prefix(data)
    with RawReader(path) as r:
        assert r.count() == 1400 and r.torn_reason is not None and r.torn_bytes > 0


def test_zero_filled_and_garbage_tails_are_ignored(tmp_path: Path) -> None:
    """After a power loss a filesystem may show the file longer, filled with zeros, or
    the last chunk's payload may not have reached the disk: never mis-read either."""
    path = tmp_path / "r.hfrr"
    write_file(path, [500, 500])
    with path.open("ab") as fh:
        fh.write(b"\0" * 4096)
    assert read_all(path)["t_s"].size == 1000

    path2 = tmp_path / "r2.hfrr"
    write_file(path2, [500, 500, 500])
    last = _good_prefix_size(path2, 2)
    with path2.open("r+b") as fh:  # garble the last chunk's payload (header intact)
        fh.seek(last + CHUNK_HEADER_SIZE + 100)
        fh.write(b"\xff" * 64)
    data = read_all(path2)
    assert data["t_s"].size == 1000
    check_prefix(data)
    with RawReader(path2) as r:
        assert r.count() == 1000 and r.torn_reason == "payload CRC mismatch"


def test_corrupt_file_header_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "r.hfrr"
    write_file(path, [10])
    raw = bytearray(path.read_bytes())
    raw[20] ^= 0xFF
    path.write_bytes(bytes(raw))
    with pytest.raises(RawFormatError):
        RawReader(path)
    os.truncate(path, 5)
    with pytest.raises(RawFormatError):
        RawReader(path)


def test_reading_while_writing(tmp_path: Path) -> None:
    path = tmp_path / "r.hfrr"
    w = RawWriter(path, COLS)
    done = threading.Event()
    n_chunks, rows = 300, 257

    def writer() -> None:
        for i in range(n_chunks):
            w.append(i * rows, chunk(i * rows, rows))
            if i % 50 == 0:
                w.sync()
        w.close()
        done.set()

    th = threading.Thread(target=writer)
    th.start()
    seen: list[int] = []
    while not done.is_set() or not seen or seen[-1] < n_chunks * rows:
        data = read_all(path)  # a fresh reader each time, as an export does
        check_prefix(data)
        seen.append(data["t_s"].size)
    th.join()
    assert seen == sorted(seen) and seen[-1] == n_chunks * rows
    assert all(s % rows == 0 for s in seen)  # only whole chunks, never a torn one


# -- CSV formatting -----------------------------------------------------------------------
def test_format_rows_matches_python_formatting() -> None:
    rng = np.random.default_rng(7)
    n = 5000
    cols = [
        np.arange(n) * 1e-4 + 4321.0,
        rng.normal(0, 300, n),
        rng.normal(0, 1e-3, n),  # many values round to (-)0
        np.round(rng.normal(0, 50, n)),
    ]
    cols[1][:4] = [0.0, -0.0, 999.9996, -999.9996]
    decimals = [4, 3, 5, 0]
    text_ = format_rows(cols, decimals).decode()
    lines = text_.split("\r\n")
    assert lines[-1] == "" and len(lines) == n + 1
    for i, line in enumerate(lines[:-1]):
        fields = line.split(",")
        for j, (c, d) in enumerate(zip(cols, decimals, strict=True)):
            expect = format(float(c[i]), f".{d}f")
            if expect.lstrip("-").strip("0.") == "":
                expect = expect.lstrip("-")  # we never write "-0.000"
            assert fields[j] == expect, (i, j, c[i])


def test_format_rows_non_finite_and_huge_values() -> None:
    x = np.array([1.5, np.nan, -np.inf, 3e30, -2.25])
    out = format_rows([x, np.arange(1.0, 6.0)], [2, 0]).decode()
    assert out.split("\r\n")[:-1] == [
        "1.50,1",
        ",2",
        ",3",
        f"{3e30:.2f},4",
        "-2.25,5",
    ]
    df = pd.read_csv(io.StringIO("a,b\r\n" + out))
    assert math.isnan(df["a"][1]) and df["a"][3] == pytest.approx(3e30)


def test_format_rows_compiled_and_vectorised_paths_agree() -> None:
    """The compiled formatter and the numpy one (kept for values beyond 2^52) write the same
    bytes, over 17 orders of magnitude, signs, halves and digit-count boundaries."""
    from server.storage.csvfmt import _format_numpy

    rng = np.random.default_rng(3)
    n = 20_000
    cols = [rng.normal(0, 1, n) * 10.0 ** rng.integers(-6, 11, n) for _ in range(6)]
    cols[0][:12] = [np.nan, np.inf, -0.0, -0.0004, 0.5, -0.5, 2.5, 9.9995, 99.9996, 1e9, -1e9, 0]
    decimals = [3, 6, 0, 4, 2, 1]
    out = format_rows(cols, decimals)
    assert out == _format_numpy(np.array(cols), np.array(decimals), b",", b"\r\n")
    assert format_rows(np.array(cols), decimals) == out  # one (columns, rows) block


# -- migrations ---------------------------------------------------------------------------
def _columns(url: str) -> dict[str, set[str]]:
    eng = create_engine(url)
    insp = inspect(eng)
    out = {t: {c["name"] for c in insp.get_columns(t)} for t in insp.get_table_names()}
    eng.dispose()
    return out


def test_migrations_from_empty_db_match_the_declared_schema(db_url: str) -> None:
    url = db_url
    engine = make_engine(url)
    assert migrate(engine) == [m.version for m in MIGRATIONS]
    declared = {t.name: {c.name for c in t.columns} for t in schema.metadata.sorted_tables}
    assert _columns(url) == declared
    with engine.connect() as conn:
        rows = conn.execute(text("SELECT version, name FROM schema_version")).all()
    assert [r.version for r in rows] == [m.version for m in MIGRATIONS]
    engine.dispose()


def test_migrations_are_idempotent_and_keep_data(db_url: str) -> None:
    url = db_url
    db = RunDatabase(url)
    assert db.applied_migrations == [m.version for m in MIGRATIONS]
    with db.engine.begin() as conn:
        db.insert_events(conn, [(None, ControlAction(action="stop", at=1.0, by="me"))])
    db.dispose()
    db2 = RunDatabase(url)  # the next start of the server
    assert db2.applied_migrations == []
    assert db2.log_events() == [ControlAction(id=1, action="stop", at=1.0, by="me")]
    db2.dispose()


def test_a_later_migration_is_applied_in_order_and_a_failing_one_rolls_back(
    db_url: str,
) -> None:
    url = db_url
    engine = make_engine(url)
    migrate(engine)
    with engine.begin() as conn:
        conn.execute(text("INSERT INTO events (at, type, data_json) VALUES (1, 'x', '{}')"))

    def add_note(conn: Any) -> None:
        conn.execute(text("ALTER TABLE events ADD COLUMN note VARCHAR(20)"))

    def broken(conn: Any) -> None:
        conn.execute(text("CREATE TABLE half_done (x INTEGER)"))
        raise RuntimeError("migration bug")

    n = len(MIGRATIONS)
    v2 = (*MIGRATIONS, Migration(n + 1, "events.note", add_note))
    v3 = (*v2, Migration(n + 2, "broken", broken))
    with pytest.raises(RuntimeError, match="migration bug"):
        migrate(engine, v3)
    with engine.connect() as conn:  # n+1 is in, n+2 left nothing behind (transactional DDL)
        assert conn.execute(text("SELECT max(version) FROM schema_version")).scalar() == n + 1
        assert not inspect(conn).has_table("half_done")
        assert conn.execute(text("SELECT count(*) FROM events")).scalar() == 1
    assert "note" in _columns(url)["events"]
    assert migrate(engine, v2) == []
    with pytest.raises(SchemaError, match="newer than this software"):
        migrate(engine, MIGRATIONS)
    with pytest.raises(SchemaError, match="numbered"):
        migrate(engine, (Migration(2, "x", add_note),))
    engine.dispose()


# -- the recorder with a simulated rig and the real worker --------------------------------
def _service(rec: StorageRecorder) -> RigService:
    svc = RigService(SimulatedRig(speed=None), lambda m: None, rig_id="sim-1", recorder=rec)
    svc.start_worker()
    return svc


def _run(svc: RigService, **spec: Any) -> str:
    svc.command("start", spec=TestSpec(**spec), by="tester@local").result(60)
    assert svc.run is not None
    run_id = svc.run.run_id
    wait_for(lambda: svc.machine.state not in (RunState.STARTING, RunState.RUNNING), 60)
    return run_id


def _recorded_run(rec: StorageRecorder, **spec: Any) -> str:
    """One run of ``spec`` on a fresh simulated service, its rows written out; its id."""
    svc = _service(rec)
    try:
        run_id = _run(svc, **spec)
    finally:
        svc.shutdown()
    rec.flush()
    return run_id


@pytest.fixture
def recorder(tmp_path: Path, db_url: str) -> Any:
    rec = StorageRecorder(tmp_path / "data", db_url, rig_id="sim-1")
    yield rec
    rec.close()


def test_recorder_end_to_end(recorder: StorageRecorder) -> None:
    svc = _service(recorder)
    try:
        run_id = _run(svc, duration_s=2.0, operator="ann", sample_label="S-7", recipe="iso-12156-1")
        run = svc.run
        assert run is not None and run.state is RunState.COMPLETED
        recorder.flush()
        row = get_row(recorder.db, run_id)
        assert row is not None
        assert (row.state, row.reason) == ("completed", "duration_reached")
        assert (row.operator, row.sample_label, row.recipe) == ("ann", "S-7", "iso-12156-1")
        assert row.started_by == "tester@local" and row.rig_id == "sim-1"
        assert row.controller == "dac" and row.software_version
        assert json.loads(row.spec_json)["duration_s"] == 2.0
        assert row.ended_at >= row.started_at and row.storage_error is None
        assert row.samples == run.samples == 20_000
        path = recorder.data_dir / row.raw_path
        assert row.raw_bytes == path.stat().st_size
        assert 0 < row.raw_bytes < 20_000 * 12  # compact: format v2 (docs/storage.md)
        with RawReader(path) as r:
            assert r.count() == 20_000
            names = [c.name for c in r.columns]
        assert names[:8] == [
            "t_s",
            "position_m",
            "voltage_v",
            "friction_n",
            "normal_force_n",
            "amplitude_m",
            "offset_m",
            "target_m",
        ]
        assert "true_position_m" in names
        summary = json.loads(row.summary_json)
        assert summary["cycles"] == recorder.db.cycle_count(run_id) == len(run.cycles) > 90
        assert abs(summary["amplitude_um"] - 200.0) < 2.0
        cycles = recorder.db.cycle_batch(run_id)
        assert [c.index for c in cycles] == [c.index for c in run.cycles]
        assert cycles[-1].amplitude_um == pytest.approx(run.cycles[-1].amplitude_um)
        states = [(e.previous, e.state) for e in recorder.db.events(run_id) if e.type == "state"]
        assert states == [("idle", "starting"), ("starting", "running"), ("running", "completed")]
        assert recorder.db.events(run_id)[0].by == "tester@local"
    finally:
        svc.shutdown()


def test_recorder_samples_csv_of_a_recorded_run(recorder: StorageRecorder) -> None:
    run_id = _recorded_run(recorder, duration_s=1.0)
    row = get_row(recorder.db, run_id)
    body = b"".join(iter_samples_csv(row, recorder.data_dir, rows_per_chunk=3000))
    df = pd.read_csv(io.BytesIO(body), comment="#")
    assert len(df) == 10_000
    assert list(df.columns)[:3] == ["t_s", "position_um", "voltage_v"]
    assert df["t_s"].iloc[0] == 0.0 and df["t_s"].iloc[-1] == pytest.approx(0.9999)
    with RawReader(recorder.data_dir / row.raw_path) as r:
        raw = np.concatenate([c["position_m"] for _, c in r.iter_chunks()])
    assert np.allclose(df["position_um"].to_numpy(), raw * 1e6, atol=6e-4)


def test_operator_actions_are_logged_with_who(recorder: StorageRecorder) -> None:
    svc = _service(recorder)
    try:
        svc.command("start", spec=TestSpec(duration_s=600.0), by="op@a").result(60)
        assert svc.run is not None
        run_id = svc.run.run_id
        svc.audit("stop", "op@a")
        svc.command("stop", by="op@a").result(60)
    finally:
        svc.shutdown()
    recorder.flush()
    events = recorder.db.events(run_id)
    actions = [i for i, e in enumerate(events) if isinstance(e, ControlAction)]
    assert len(actions) == 1
    assert (events[actions[0]].action, events[actions[0]].by) == ("stop", "op@a")
    last = events[-1]
    assert isinstance(last, StateChange) and (last.state, last.by) == ("stopped", "op@a")
    assert actions[0] < len(events) - 1  # logged before the state change it caused
    assert get_row(recorder.db, run_id).state == "stopped"


def test_a_deletion_the_busy_writer_did_not_take_in_time_is_withdrawn(tmp_path: Path) -> None:
    """The writer is stuck on a commit (another connection holds SQLite's write lock) when a
    deletion comes: the caller gets Unanswered after its timeout, and once the writer is
    free the run is still there (before, it was deleted later, after the 503)."""
    rec = StorageRecorder(tmp_path / "data", rig_id="sim-1")
    try:
        run_id = _recorded_run(rec, duration_s=0.2)
        lock = sqlite3.connect(tmp_path / "data" / "runs.db", isolation_level=None)
        lock.execute("BEGIN EXCLUSIVE")
        try:
            rec.event(None, ControlAction(action="queue_pause", by="test"))
            stuck = threading.Thread(target=rec.flush)  # the writer blocks in its commit
            stuck.start()
            with pytest.raises(Unanswered, match="withdrawn and will not run"):
                rec.delete(run_id, "ann", timeout_s=0.5)
        finally:
            lock.rollback()
            lock.close()
        stuck.join(30.0)
        rec.flush()
        assert rec.db.get_run(run_id) is not None  # not deleted behind the operator's back
        deleted, _ = rec.delete(run_id, "ann")  # a deletion it takes goes through
        assert deleted.deleted == run_id and rec.db.get_run(run_id) is None
    finally:
        rec.close()


def test_disk_space_refusal(tmp_path: Path) -> None:
    free = [10 * MB]
    rec = StorageRecorder(
        tmp_path / "d",
        rig_id="sim-1",
        min_free_mb=50,
        disk_usage=lambda p: DiskUsage(10**12, 0, free[0]),
    )
    svc = _service(rec)
    try:
        spec = TestSpec(duration_s=60.0)
        need = expected_bytes(spec) + 50 * MB
        with pytest.raises(StorageError, match=r"needs \d+\.\d MB .* 10\.0 MB free"):
            svc.command("start", spec=spec, by="x").result(60)
        assert svc.machine.state is RunState.IDLE and svc.run is None
        free[0] = need + 1
        rec.check_start(spec)
        assert expected_bytes(TestSpec(duration_s=3600.0)) > 1400 * MB  # ~1.44 GB/h
    finally:
        svc.shutdown()
        rec.close()


def test_storage_error_marks_the_run_and_blocks_the_next_start(
    recorder: StorageRecorder, monkeypatch: pytest.MonkeyPatch
) -> None:
    def failing_append(self: RawWriter, first_index: int, arrays: Any) -> int:
        raise OSError(errno.EIO, "Input/output error")

    svc = _service(recorder)
    try:
        with monkeypatch.context() as m:
            m.setattr(RawWriter, "append", failing_append)
            run_id = _run(svc, duration_s=1.0)
            recorder.flush()
            row = get_row(recorder.db, run_id)
            assert "Input/output error" in (row.storage_error or "")
            assert recorder.error is not None
            with pytest.raises(StorageError, match="run log is failing"):
                svc.command("start", spec=TestSpec(duration_s=1.0), by="x").result(60)
        recorder.check_start(TestSpec(duration_s=1.0))  # the disk works again
        assert recorder.error is None
    finally:
        svc.shutdown()


def test_writer_backlog_drops_are_recorded(tmp_path: Path) -> None:
    rec = StorageRecorder(tmp_path / "d", rig_id="sim-1", max_backlog_rows=100)
    try:
        run_id = _recorded_run(rec, duration_s=1.0)
    finally:
        rec.close()
    db = RunDatabase(default_url(tmp_path / "d"))
    row = get_row(db, run_id)
    assert "fell behind" in (row.storage_error or "") and row.samples < 10_000
    db.dispose()


def test_recovery_marks_running_runs_interrupted(tmp_path: Path, db_url: str) -> None:
    data = tmp_path / "data"
    (data / "runs").mkdir(parents=True)
    db = RunDatabase(db_url)
    spec = TestSpec(duration_s=100.0)
    with db.engine.begin() as conn:
        for run_id, state in (("r-run", "running"), ("r-done", "completed")):
            db.insert_run(
                conn,
                {
                    "id": run_id,
                    "rig_id": "sim-1",
                    "spec_json": spec.model_dump_json(),
                    "controller": "dac",
                    "gains_json": "{}",
                    "operator": "",
                    "sample_label": "",
                    "specimen_label": "",
                    "software_version": "0",
                    "started_at": time.time() - 10,
                    "state": state,
                    "values_json": "{}",
                    "summary_json": "{}",
                    "raw_path": f"runs/{run_id}.hfrr",
                    "raw_bytes": 0,
                    "samples": 0,
                    "elapsed_s": 0.0,
                },
            )
    path = data / "runs" / "r-run.hfrr"
    write_file(path, [4000, 4000])
    with path.open("ab") as fh:
        fh.write(b"HFCK" + b"\1" * 30)  # a torn chunk
    assert recover_interrupted(db, data) == ["r-run"]
    row = get_row(db, "r-run")
    assert (row.state, row.reason, row.samples) == ("interrupted", "server_died", 8000)
    assert row.raw_bytes == path.stat().st_size and row.elapsed_s == pytest.approx(0.7999)
    assert json.loads(row.summary_json)["recovered"] is True
    ev = db.events("r-run")[-1]
    assert (ev.previous, ev.state, ev.values["samples"]) == ("running", "interrupted", 8000)
    assert get_row(db, "r-done").state == "completed"
    assert recover_interrupted(db, data) == []
    db.dispose()
