"""The lab's shared copy of run files (server/storage/replica.py): prefix, torn tail, resume."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np

from server.storage.rawfile import RawReader, RawWriter, sample_column
from server.storage.replica import Replicator, RunFiles, attach_shared, replica_root

COLS = [sample_column("t_s"), sample_column("voltage_v")]


def chunk(first: int, n: int) -> dict[str, np.ndarray]:
    k = np.arange(first, first + n)
    return {"t_s": k * 1e-4, "voltage_v": np.sin(k * 1e-2).astype(np.float32)}


def rows(path: Path) -> tuple[int, str | None]:
    with RawReader(path) as r:
        n = sum(info.n_rows for info, _ in r.iter_chunks())
        return n, r.torn_reason


def dirs(tmp_path: Path) -> tuple[Path, Path, Path]:
    local, shared = tmp_path / "rig", tmp_path / "share"
    (local / "runs").mkdir(parents=True)
    shared.mkdir()
    return local, shared, local / "runs" / "rig-b-1.hfrr"


def test_copy_is_always_a_prefix_of_the_local_file(tmp_path: Path) -> None:
    local, shared, path = dirs(tmp_path)
    rep = Replicator(local, shared, "rig-b")
    w = RawWriter(path, COLS, {"run_id": "rig-b-1"})
    copy = replica_root(shared, "rig-b") / "runs" / path.name
    try:
        for k in range(8):
            w.append(k * 1000, chunk(k * 1000, 1000))
            w.sync()
            synced = w.size
            w.append(k * 1000 + 500_000, chunk(k * 1000, 10))  # written after the sync
            rep.note(path, synced)
            assert rep.wait(10)
            data, got = path.read_bytes(), copy.read_bytes()
            assert len(got) == synced < len(data)  # never past what was synced
            assert data[: len(got)] == got
        w.close()
        rep.note(path, w.size)
        assert rep.wait(10)
        assert copy.read_bytes() == path.read_bytes()
        assert rows(copy) == rows(path) == (8 * 1010, None)
        assert rep.lags_s and all(lag >= 0 for lag in rep.lags_s)
    finally:
        rep.close()


def test_copy_cut_mid_chunk_reads_to_its_last_chunk_and_resumes(tmp_path: Path) -> None:
    local, shared, path = dirs(tmp_path)
    w = RawWriter(path, COLS, {"run_id": "rig-b-1"})
    for k in range(5):
        w.append(k * 1000, chunk(k * 1000, 1000))
    w.close()
    copy = replica_root(shared, "rig-b") / "runs" / path.name
    copy.parent.mkdir(parents=True)
    copy.write_bytes(path.read_bytes()[:-100])  # the rig died while copying the last chunk
    n, torn = rows(copy)
    assert n == 4000 and torn is not None
    inode = copy.stat().st_ino
    # the restarted rig notes its files: the copy goes on from where it stopped
    _files, rep = attach_shared(SimpleNamespace(), local, shared, "rig-b")
    try:
        assert rep.wait(10)
    finally:
        rep.close()
    assert copy.read_bytes() == path.read_bytes()
    assert copy.stat().st_ino == inode  # appended to, not copied again
    assert rows(copy) == (5000, None)


def test_a_copy_that_is_not_a_prefix_is_made_again_whole(tmp_path: Path) -> None:
    local, shared, path = dirs(tmp_path)
    w = RawWriter(path, COLS, {"run_id": "rig-b-1"})
    w.append(0, chunk(0, 1000))
    w.close()
    copy = replica_root(shared, "rig-b") / "runs" / path.name
    copy.parent.mkdir(parents=True)
    copy.write_bytes(b"x" * 50)  # another file of that name (not this run's bytes)
    rep = Replicator(local, shared, "rig-b")
    try:
        rep.catch_up([path])
        assert rep.wait(10)
        assert copy.read_bytes() == path.read_bytes()
        # a longer copy (the local file was replaced by a shorter one) is replaced too
        copy.write_bytes(path.read_bytes() + b"tail")
        rep.catch_up([path])
        assert rep.wait(10)
        assert copy.read_bytes() == path.read_bytes()
    finally:
        rep.close()


def test_replace_remove_and_a_failing_share(tmp_path: Path) -> None:
    local, shared, path = dirs(tmp_path)
    side = path.with_name(path.name + ".sha256")
    side.write_text("0" * 64 + "  rig-b-1.hfrr\n")
    shared.rmdir()  # the share is not mounted: copies fail, and nothing is made in its place
    rep = Replicator(local, shared, "rig-b", retry_s=0.05)
    try:
        rep.replace(side)
        assert not rep.wait(0.3)
        assert rep.error is not None and "not mounted" in rep.error and not shared.exists()
        shared.mkdir()  # mounted again: the pending copy goes through
        assert rep.wait(10)
        copy = replica_root(shared, "rig-b") / "runs" / side.name
        assert copy.read_text() == side.read_text() and rep.error is None
        rep.remove(side)
        assert rep.wait(10)
        assert not copy.exists()
        other = replica_root(shared, "rig-c") / "runs" / "rig-c-7.hfrr"
        other.parent.mkdir(parents=True)
        other.write_bytes(b"abc")
        rep.remove_run(
            SimpleNamespace(
                rig_id="rig-c", raw_path="runs/rig-c-7.hfrr", slow_path=None, cycles_path=None
            ),
            "rig-b",
        )
        assert rep.wait(10)
        assert not other.exists()
    finally:
        rep.close()


def test_run_files_fall_back_to_the_shared_copy(tmp_path: Path) -> None:
    local, shared, path = dirs(tmp_path)
    files = RunFiles(local, shared)
    row = SimpleNamespace(rig_id="rig-b", raw_path="runs/rig-b-1.hfrr", slow_path=None)
    row.cycles_path = "runs/rig-b-1.cycles.hfrr"
    assert files.base(row) == local  # nowhere yet: the local path (404-free empty export)
    copy = replica_root(shared, "rig-b") / "runs" / "rig-b-1.cycles.hfrr"
    copy.parent.mkdir(parents=True)
    copy.write_bytes(b"c")
    assert files.base(row) == replica_root(shared, "rig-b")
    assert files.path("rig-b", row.cycles_path) == copy
    assert files.path("rig-b", row.raw_path) == local / row.raw_path  # no copy of it
    path.write_bytes(b"r")  # the rig's own file wins
    assert files.base(row) == local
    assert RunFiles(local, None).base(row) == local


def test_recorder_copies_a_run_and_retention_and_delete_follow(tmp_path: Path) -> None:
    from server.storage.recorder import StorageRecorder
    from server.storage.retention import RetentionPolicy, RetentionTask
    from tests.test_retention import _age
    from tests.test_storage import _recorded_run

    share = tmp_path / "share"
    share.mkdir()
    rec = StorageRecorder(tmp_path / "d", rig_id="sim-1", shared_dir=share)
    try:
        run_id = _recorded_run(rec, duration_s=1.0)
        assert isinstance(rec.replica, Replicator) and rec.replica.wait(30)
        local = rec.data_dir / "runs"
        copies = replica_root(share, "sim-1") / "runs"
        names = sorted(p.name for p in local.iterdir() if p.name.startswith(run_id))
        assert names == [f"{run_id}{s}" for s in (".cycles.hfrr", ".hfrr", ".hfrr.sha256")]
        for name in names:
            assert (copies / name).read_bytes() == (local / name).read_bytes(), name
        # retention decimates the rig's file; the shared copy is the decimated file too
        _age(rec, run_id, 31)
        policy = RetentionPolicy(days=30, action="decimate", factor=10)
        # another rig's retention (shared database) leaves this rig's runs alone
        other = RetentionTask(rec.db, rec.data_dir, policy, rec.is_recording, rec.retain_swap, "b")
        assert other.run_once() == []
        task = RetentionTask(
            rec.db, rec.data_dir, policy, rec.is_recording, rec.retain_swap, "sim-1"
        )
        assert task.run_once() == [run_id]
        assert rec.replica.wait(30)
        raw = f"{run_id}.hfrr"
        assert (copies / raw).read_bytes() == (local / raw).read_bytes()
        assert rows(copies / raw)[0] == 1000
        rec.delete(run_id, by="tester")
        assert rec.replica.wait(30)
        assert not any(p.name.startswith(run_id) and p.suffix == ".hfrr" for p in copies.iterdir())
    finally:
        rec.close()


def test_recovery_takes_only_its_own_rigs_runs(tmp_path: Path) -> None:
    """One database, two rigs: rig-a starting up leaves rig-b's active run to rig-b."""
    import sqlalchemy as sa

    from server.storage import schema
    from server.storage.recorder import StorageRecorder
    from tests.test_storage import _recorded_run

    url = f"sqlite:///{tmp_path / 'lab.db'}"
    b = StorageRecorder(tmp_path / "b", url, rig_id="rig-b")
    try:
        run_id = _recorded_run(b, duration_s=0.5)
        with b.db.engine.begin() as conn:  # as if rig-b were still recording it
            b.db.update_run(conn, run_id, {"state": "running"})
            seconds = schema.cycle_seconds
            conn.execute(sa.delete(seconds).where(seconds.c.run_id == run_id))
    finally:
        b.close()
    a = StorageRecorder(tmp_path / "a", url, rig_id="rig-a")
    try:
        assert a.recovered == []
        row = a.db.get_run(run_id)
        assert row is not None and row.state == "running" and row.samples > 0
    finally:
        a.close()
    b2 = StorageRecorder(tmp_path / "b", url, rig_id="rig-b")
    try:
        assert b2.recovered == [run_id]
        row = b2.db.get_run(run_id)
        assert row is not None and row.state == "interrupted" and row.samples > 0
    finally:
        b2.close()
