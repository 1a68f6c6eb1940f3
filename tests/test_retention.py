"""Raw retention (issue 15): past N days a run's full-rate samples are decimated or dropped;
its cycles, summary, result, events and slow channels stay."""

from __future__ import annotations

import io
import json
import time
from pathlib import Path
from typing import Any

import pandas as pd
import pytest

from server.storage.export import SampleWindow, iter_cycles_csv, iter_samples_csv
from server.storage.rawfile import RawReader
from server.storage.recorder import StorageRecorder
from server.storage.retention import RetentionPolicy, RetentionTask
from tests.conftest import start_server, wait_for
from tests.test_storage import _recorded_run


def _recorded(tmp_path: Path, duration_s: float = 1.0) -> tuple[StorageRecorder, str]:
    rec = StorageRecorder(tmp_path / "d", rig_id="sim-1")
    return rec, _recorded_run(rec, duration_s=duration_s)


def _age(rec: StorageRecorder, run_id: str, days: float) -> None:
    row = rec.db.get_run(run_id)
    assert row is not None
    with rec.db.engine.begin() as conn:
        rec.db.update_run(conn, run_id, {"ended_at": row.ended_at - days * 86400.0})


def _task(rec: StorageRecorder, policy: RetentionPolicy) -> RetentionTask:
    return RetentionTask(rec.db, rec.data_dir, policy, rec.is_recording, rec.retain_swap)


def _csv(chunks: Any) -> tuple[str, pd.DataFrame]:
    body = b"".join(chunks)
    return body.decode(), pd.read_csv(io.BytesIO(body), comment="#")


def test_decimate_keeps_every_nth_sample_and_everything_else(tmp_path: Path) -> None:
    rec, run_id = _recorded(tmp_path)
    try:
        before = rec.db.get_run(run_id)
        assert before is not None
        _, full = _csv(iter_samples_csv(before, rec.data_dir))
        cycles_before = _csv(iter_cycles_csv(rec.db, before))[1]
        task = _task(rec, RetentionPolicy(days=30, action="decimate", factor=10))
        assert task.run_once() == []  # ended just now: not due
        _age(rec, run_id, 31)
        assert task.run_once() == [run_id]
        assert task.run_once() == []  # applied once only
        row = rec.db.get_run(run_id)
        assert row is not None and row.raw_retained == "decimated 1 in 10"
        path = rec.data_dir / row.raw_path
        assert row.raw_bytes == path.stat().st_size < before.raw_bytes
        assert not list(path.parent.glob("*.tmp"))
        with RawReader(path) as r:
            assert r.count() == 1000 and r.meta["decimated_by"] == 10
            assert r.meta["sample_rate_hz"] == 1000.0
        text, dec = _csv(iter_samples_csv(row, rec.data_dir))
        assert "# raw_retention: decimated 1 in 10" in text and "sample_rate_hz: 1000" in text
        assert len(dec) == 1000
        pd.testing.assert_frame_equal(
            dec.reset_index(drop=True), full.iloc[::10].reset_index(drop=True), check_exact=False
        )
        _, every2 = _csv(iter_samples_csv(row, rec.data_dir, SampleWindow(decimate=2)))
        assert len(every2) == 500 and every2["t_s"].iloc[1] == pytest.approx(0.002)
        # cycles, summary, events and the run row stay
        pd.testing.assert_frame_equal(_csv(iter_cycles_csv(rec.db, row))[1], cycles_before)
        assert json.loads(row.summary_json) == json.loads(before.summary_json)
        assert (row.samples, row.state) == (before.samples, before.state)
        ev = [e for e in rec.db.events(run_id) if e.type == "retention"]
        assert len(ev) == 1 and ev[0].model_dump()["factor"] == 10
        assert ev[0].model_dump()["bytes_after"] == row.raw_bytes
    finally:
        rec.close()


def test_drop_removes_the_samples_and_downloads_still_answer(tmp_path: Path) -> None:
    rec, run_id = _recorded(tmp_path)
    try:
        _age(rec, run_id, 8)
        assert _task(rec, RetentionPolicy(days=7, action="drop")).run_once() == [run_id]
        row = rec.db.get_run(run_id)
        assert row is not None and row.raw_retained == "dropped" and row.raw_bytes == 0
        assert not (rec.data_dir / row.raw_path).exists()
        assert (rec.data_dir / row.cycles_path).exists()
        text, df = _csv(iter_samples_csv(row, rec.data_dir))
        assert "# raw_retention: dropped" in text and len(df) == 0 and "t_s" in df.columns
        assert len(_csv(iter_cycles_csv(rec.db, row))[1]) == rec.db.cycle_count(run_id) > 40
    finally:
        rec.close()


def test_server_applies_retention_while_running_and_never_to_a_live_run(
    tmp_path: Path,
) -> None:
    env = {
        "HFRR_RAW_RETENTION_DAYS": str(3.0 / 86400.0),  # 3 s after a run ends
        "HFRR_RAW_RETENTION_ACTION": "drop",
        "HFRR_RAW_RETENTION_INTERVAL_S": "0.3",
    }
    srv = start_server(tmp_path / "data", "--speed", "5", env=env)
    try:
        with srv.op() as c:
            spec = {"amplitude_um": 200.0, "frequency_hz": 50.0, "duration_s": 1.0}
            first = c.post("/api/rig/start", json=spec).json()["run"]["run_id"]
            wait_for(lambda: not c.get(f"/api/runs/{first}").json()["live"], 30)
            r = c.post("/api/rig/start", json={**spec, "duration_s": 60.0})
            live = r.json()["run"]["run_id"]

            def retained() -> Any:
                d = c.get(f"/api/runs/{first}").json()
                return d if any(e["type"] == "retention" for e in d["events"]) else None

            d = wait_for(retained, 30)
            assert d["summary"]["cycles"] == d["cycles"] > 40 and d["size_bytes"] > 0
            assert not (srv.data_dir / d["raw_path"]).exists()
            samples = c.get(f"/api/runs/{first}/samples.csv")
            assert samples.status_code == 200 and "raw_retention: dropped" in samples.text
            assert c.get(f"/api/runs/{first}/samples.parquet").status_code == 200
            cyc = c.get(f"/api/runs/{first}/cycles.csv")
            assert len(pd.read_csv(io.BytesIO(cyc.content), comment="#")) == d["cycles"]
            time.sleep(1.0)  # several retention passes while the second run records
            now = c.get(f"/api/runs/{live}").json()
            assert now["live"] and (srv.data_dir / now["raw_path"]).exists()
            assert not any(e["type"] == "retention" for e in now["events"])
            c.post("/api/rig/stop")
        assert "raw retention: run" in srv.log()
    finally:
        srv.stop()
