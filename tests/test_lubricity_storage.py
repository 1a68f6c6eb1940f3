"""Storage of the issue-12 channels: the contact potential in the raw file, the slow series in
its own file, the heating phase, the new cycle and summary fields, the CSVs (read back with
pandas), and a SIGKILL of a recording process (real recorder, real SQLite, real files)."""

from __future__ import annotations

import io
import math
import os
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest

from server.devices.rig import SLOW_COLUMNS
from server.model.events import StateChange
from server.model.states import RunState
from server.model.summary import RunSummary
from server.storage.db import RunDatabase, default_url
from server.storage.export import (
    SampleWindow,
    iter_cycles_csv,
    iter_samples_csv,
    iter_slow_csv,
    slow_columns_json,
)
from server.storage.rawfile import RawReader
from server.storage.recorder import StorageRecorder
from server.storage.slow import read_slow
from tests.conftest import SAMPLE_COLUMNS_CSV
from tests.lubricity_blocks import bath_c, block, cycle, run_record

MOTION_AT_S = 1.0  # rig time of motion start in the recorded run, s


def _record(rec: StorageRecorder, *, slow: bool = True) -> str:
    """One run: 1 s heating (coil undriven), then 1.5 s of motion with cycles."""
    run = run_record("sim-1-20260101T000000-000001", duration_s=1.5, operator="ann")
    run.state = RunState.HEATING
    rec.begin(run)
    first = 0
    for _ in range(25):  # 25 blocks of 1000 samples = 2.5 s of rig time
        b = block(first, 1000, with_slow=slow)
        if first >= MOTION_AT_S * 10_000 and math.isnan(run.t_start_s):
            run.t_start_s = MOTION_AT_S
            run.state = RunState.RUNNING
        first += b.n
        run.samples = first
        rec.samples(run, b)
    rows = [
        cycle(i, 0.02 * (i + 1), film_pct=40.0 + i, fluid_temperature_c=59.5 + 0.01 * i)
        for i in range(75)
    ]
    run.add_cycles(rows)
    rec.cycles(run, rows)
    run.elapsed_s = 1.5
    run.state = RunState.COMPLETED
    run.reason = "duration_reached"
    run.summary = RunSummary(cycles=75, samples=first, film_pct_mean=74.0)
    rec.end(run)
    rec.flush()
    return run.run_id


@pytest.fixture
def rec(tmp_path: Path) -> Any:
    r = StorageRecorder(tmp_path / "data", rig_id="sim-1")
    yield r
    r.close()


def test_new_channels_round_trip_through_the_recorder(rec: StorageRecorder) -> None:
    run_id = _record(rec)
    row = rec.db.get_run(run_id)
    assert row is not None and row.storage_error is None
    assert row.t_motion_s == MOTION_AT_S
    assert row.samples == 25_000  # the heating phase is recorded too
    assert row.elapsed_s == pytest.approx(1.4999, abs=1e-3)  # from motion start
    # the fast file: contact potential as its last column, every value back
    with RawReader(rec.data_dir / row.raw_path) as r:
        names = [c.name for c in r.columns]
        cp = np.concatenate([c["contact_potential_v"] for _, c in r.iter_chunks()])
    assert names[-1] == "contact_potential_v" and names[:2] == ["t_s", "position_m"]
    idx = np.arange(25_000)
    assert np.array_equal(cp, np.where((idx // 37) % 3 == 0, 0.015, 0.0).astype(np.float32))
    # the slow file: 10 Hz rows of every slow column, heating included
    assert row.slow_path == f"runs/{run_id}.slow.hfrr"
    slow_file = rec.data_dir / row.slow_path
    assert row.slow_bytes == slow_file.stat().st_size > 0
    slow = read_slow(slow_file)
    assert list(slow) == list(SLOW_COLUMNS)
    assert slow["t_s"].size == 25 and slow["t_s"][0] == 0.0
    assert np.allclose(slow["fluid_temperature_c"], bath_c(slow["t_s"]), atol=1e-5)
    # cycles keep the new fields; the summary gets the slow figures the worker left out
    cyc = rec.db.cycle_batch(run_id)
    assert [c.film_pct for c in cyc[:3]] == [40.0, 41.0, 42.0]
    assert cyc[-1].fluid_temperature_c == pytest.approx(59.5 + 0.74)
    summary = RunSummary.model_validate_json(row.summary_json)
    assert summary.film_pct_mean == 74.0  # the worker's figure is kept
    from_motion = bath_c(slow["t_s"][slow["t_s"] >= MOTION_AT_S])
    assert summary.fluid_temperature_c_min == pytest.approx(from_motion.min(), abs=1e-4)
    assert summary.fluid_temperature_c_max == pytest.approx(from_motion.max(), abs=1e-4)
    # the start readings are those at motion start, as the worker takes them (not heating's)
    assert summary.ambient_temperature_c_start == pytest.approx(22.0 + 0.01 * MOTION_AT_S)
    assert summary.ambient_rh_pct_start == pytest.approx(45.0 - 0.02 * MOTION_AT_S, abs=1e-4)
    assert summary.ambient_rh_pct_end == pytest.approx(45.0 - 0.02 * 2.4, abs=1e-4)
    assert summary.heating_time_s == pytest.approx(MOTION_AT_S)


def _csv(chunks: Any) -> tuple[pd.DataFrame, dict[str, str]]:
    body = b"".join(chunks).decode()
    header = {}
    for line in body.splitlines():
        if line.startswith("# "):
            key, _, value = line[2:].partition(": ")
            header[key] = value
    return pd.read_csv(io.StringIO(body), comment="#"), header


def test_csvs_carry_the_new_columns_at_the_end_and_the_summary(rec: StorageRecorder) -> None:
    run_id = _record(rec)
    row = rec.db.get_run(run_id)
    samples, head = _csv(iter_samples_csv(row, rec.data_dir))
    assert list(samples.columns)[:8] == SAMPLE_COLUMNS_CSV[:8]
    assert list(samples.columns)[-1] == "contact_potential_v"
    assert len(samples) == 25_000
    # t_s counts from motion start: the heating phase is negative
    assert samples["t_s"].iloc[0] == -1.0 and samples["t_s"].iloc[10_000] == 0.0
    assert set(samples["contact_potential_v"].round(5)) == {0.0, 0.015}
    assert head["summary.film_pct_mean"] == "74"
    assert head["summary.heating_time_s"] == "1"
    assert head["summary.simulated_mwsd_um"] == "not measured"
    assert head["motion_started_at_rig_s"] == "1"
    window, _ = _csv(iter_samples_csv(row, rec.data_dir, SampleWindow(start_s=-0.5, end_s=0.0)))
    assert len(window) == 5_000 and window["t_s"].max() < 0

    cycles, head = _csv(iter_cycles_csv(rec.db, row))
    assert list(cycles.columns)[-2:] == ["film_pct", "fluid_temperature_c"]
    assert list(cycles.columns)[:3] == ["index", "t_s", "amplitude_um"]
    assert cycles["film_pct"].tolist()[:2] == [40.0, 41.0]
    assert cycles["fluid_temperature_c"].iloc[-1] == pytest.approx(60.24)
    assert float(head["summary.fluid_temperature_c_max"]) == pytest.approx(bath_c(2.4), abs=1e-3)

    slow, head = _csv(iter_slow_csv(row, rec.data_dir))
    assert list(slow.columns) == [
        "t_s",
        "fluid_temperature_c",
        "heater_duty",
        "ambient_temperature_c",
        "ambient_rh_pct",
    ]
    assert len(slow) == 25 and slow["t_s"].iloc[0] == -1.0 and slow["t_s"].iloc[-1] == 1.4
    assert slow["fluid_temperature_c"].to_numpy() == pytest.approx(
        bath_c(slow["t_s"].to_numpy() + 1.0), abs=1e-3
    )
    assert head["summary.ambient_temperature_c_start"] == "22.01"

    plot = slow_columns_json(row, rec.data_dir, max_points=10)
    assert plot.stride == 3 and plot.points == 9 and plot.columns["t_s"][0] == -1.0


def test_a_rig_without_slow_channels_has_no_slow_file_and_says_so(rec: StorageRecorder) -> None:
    run_id = _record(rec, slow=False)
    row = rec.db.get_run(run_id)
    assert row.slow_bytes == 0 and not (rec.data_dir / row.slow_path).exists()
    slow, head = _csv(iter_slow_csv(row, rec.data_dir))
    assert len(slow) == 0 and slow.columns[0] == "t_s"
    assert "none recorded" in head["slow_channels"]
    summary = RunSummary.model_validate_json(row.summary_json)
    assert summary.fluid_temperature_c_mean is None and summary.ambient_rh_pct_start is None
    assert head["summary.fluid_temperature_c_mean"] == "not measured"


def test_database_bytes_per_slow_row_are_zero(tmp_path: Path) -> None:
    """The slow series goes to its file: the database grows by the run row only."""
    rec = StorageRecorder(tmp_path / "a", rig_id="sim-1")
    try:
        _record(rec, slow=False)
    finally:
        rec.close()
    rec2 = StorageRecorder(tmp_path / "b", rig_id="sim-1")
    try:
        _record(rec2, slow=True)
    finally:
        rec2.close()

    def rows(p: Path) -> int:
        db = RunDatabase(default_url(p))
        try:
            with db.engine.connect() as conn:
                tables = ("runs", "cycles", "events")
                return sum(
                    int(conn.exec_driver_sql(f"SELECT count(*) FROM {t}").scalar() or 0)
                    for t in tables
                )
        finally:
            db.dispose()

    assert rows(tmp_path / "a") == rows(tmp_path / "b")


def test_sigkill_while_recording_keeps_the_slow_series_readable(tmp_path: Path) -> None:
    data = tmp_path / "data"
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    child = subprocess.Popen(
        [sys.executable, "-m", "tests.lubricity_blocks", str(data)],
        stdout=subprocess.PIPE,
        env=env,
    )
    try:
        assert child.stdout is not None
        flushed = 0
        while flushed < 40_000:  # 4 s of rig time flushed: past motion start at 2 s
            line = child.stdout.readline()
            assert line, "the recording child died"
            flushed = int(line)
        child.send_signal(signal.SIGKILL)
        child.wait(10)
    finally:
        if child.poll() is None:
            child.kill()
            child.wait(10)
    assert child.returncode == -signal.SIGKILL

    rec = StorageRecorder(data, rig_id="crash")
    try:
        assert len(rec.recovered) == 1
        row = rec.db.get_run(rec.recovered[0])
        assert row.state == "interrupted" and row.t_motion_s == 2.0
        assert row.samples >= flushed
        slow = read_slow(data / row.slow_path)
        n = slow["t_s"].size
        assert n >= flushed // 1000  # one slow row per 1000 samples, nothing lost
        assert np.allclose(np.diff(slow["t_s"]), 0.1)  # contiguous, no torn row read
        assert row.slow_bytes == (data / row.slow_path).stat().st_size
        summary = RunSummary.model_validate_json(row.summary_json)
        assert summary.recovered is True and summary.heating_time_s == pytest.approx(2.0)
        assert summary.fluid_temperature_c_min == pytest.approx(bath_c(2.0), abs=1e-4)
        assert summary.ambient_temperature_c_start == pytest.approx(22.0 + 0.01 * 2.0)
        df, _ = _csv(iter_slow_csv(row, data))
        assert len(df) == n and df["t_s"].iloc[0] == -2.0
        samples, _ = _csv(iter_samples_csv(row, data, SampleWindow(decimate=1000)))
        assert samples["contact_potential_v"].notna().all()
    finally:
        rec.close()


def test_a_run_turns_terminal_in_the_log_only_with_its_end(rec: StorageRecorder) -> None:
    """The progress commits keep the live state: a reader never sees a run tripped before its
    last events and summary are stored (they come with the end, in one commit)."""
    run = run_record("sim-1-20260101T000000-000002", duration_s=10.0)
    run.state = RunState.RUNNING
    rec.begin(run)
    rec.samples(run, block(0, 1000))
    start = StateChange(previous=RunState.STARTING, state=RunState.RUNNING, run_id=run.run_id)
    trip = StateChange(previous=RunState.RUNNING, state=RunState.TRIPPED, run_id=run.run_id)
    rec.event(run, start)
    rec.event(run, trip)
    rec.flush()  # a progress commit after the trip's state change, before the end
    row = rec.db.get_run(run.run_id)
    assert row is not None and row.state == "running" and row.ended_at is None
    run.state, run.reason, run.ended_at = RunState.TRIPPED, "travel", 1.0
    run.summary = RunSummary(samples=1000)
    rec.end(run)
    rec.flush()
    row = rec.db.get_run(run.run_id)
    assert row is not None and row.state == "tripped" and row.ended_at == 1.0
    assert [e.type for e in rec.db.events(run.run_id)] == ["state", "state"]
