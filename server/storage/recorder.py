"""The run log's ``RunRecorder``: a writer thread owns the files and the database.

The control worker calls ``begin`` / ``samples`` / ``cycles`` / ``event`` / ``end`` at up to
~200 blocks/s; each call only puts a message on a queue (``samples`` also counts the queued
rows against a backlog cap), so the worker never waits on a disk. Blocks are queued without
a copy: a ``SampleBlock`` must not be changed after it is handed over (the rigs make fresh
arrays for every block). The writer thread:

* appends samples to the run's raw file (:mod:`server.storage.rawfile`) as a chunk at least
  every ``write_interval_s`` (0.2 s) or every ``chunk_rows`` rows, and ``fsync`` s it at least
  every ``flush_interval_s`` (0.5 s);
* commits the batched cycles, events and the run's progress (samples, size on disk, state)
  to the database at the same cadence, and the run row itself at ``begin`` and ``end``.

A storage error (disk full, I/O error, database error, writer backlog over the cap) is
logged, recorded on the run's row (``storage_error``) and kept as :attr:`error`; then
``check_start`` refuses new runs (:class:`StorageError`) until a probe of the database and
the data directory succeeds again. ``check_start`` also refuses a run when the free disk
space is below its expected raw-data size plus a margin.

At startup, runs the database still shows as ``starting`` / ``running`` (the server died
during them) are marked ``interrupted``; their data stays readable up to the last flush.
"""

from __future__ import annotations

import concurrent.futures
import logging
import os
import queue
import shutil
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Literal, Protocol

import numpy as np
from sqlalchemy import Connection

from server.config import Settings
from server.devices.rig import SampleBlock
from server.model.cycles import CycleBatch
from server.model.errors import StorageError
from server.model.events import (
    ControlAction,
    Event,
    RetentionEvent,
    StateChange,
    StorageErrorEvent,
)
from server.model.record import RunRecord
from server.model.runlog import Deleted
from server.model.states import ACTIVE, RunState
from server.model.summary import RunSummary
from server.recipes import ConformanceReport
from server.reports.digest import store_digest as store_raw_digest
from server.runs.commands import wait_answer
from server.spec import TestSpec
from server.storage.budget import (
    DEFAULT_MIN_FREE_MB,
    MB,
    DiskUsage,
    check_free_space,
    expected_bytes,
)
from server.storage.cyclefile import CYCLES_SUFFIX, batch_of, read_cycles, second_means
from server.storage.db import RunColumns, RunDatabase, default_url, dumps
from server.storage.memory import limit_arenas, release_free_memory
from server.storage.queue_store import SqlQueueStore
from server.storage.rawfile import RawColumn, RawWriter, _fsync_dir
from server.storage.recovery import recover_interrupted
from server.storage.replica import attach_shared
from server.storage.retention import RetentionPolicy, RetentionTask
from server.storage.runfile import OpenRun, RunSnap, motion_time, spec_columns, stored_columns
from server.storage.slow import fill_summary

log = logging.getLogger("hfrr.storage")

#: Queued but unwritten samples beyond which new blocks are dropped (and the run marked).
MAX_BACKLOG_ROWS = 3_000_000
RAW_DIR = "runs"
#: A run's slow-channel file: ``runs/<run_id>.slow.hfrr`` beside its raw sample file.
SLOW_SUFFIX = ".slow.hfrr"

__all__ = [
    "MB",
    "DiskUsage",
    "RunInProgress",
    "StorageRecorder",
    "UnknownRun",
    "expected_bytes",
    "make_recorder",
    "recover_interrupted",
    "stored_columns",
]

#: Recipe conformance of a finished run from all its stored cycles (None: no recipe).
Conformance = Callable[[TestSpec, CycleBatch], ConformanceReport | None]


class _FreeSpace(Protocol):
    @property
    def free(self) -> int: ...


class RunInProgress(RuntimeError):
    """The run is still being recorded; it cannot be deleted."""


class UnknownRun(KeyError):
    """No such run in the run log."""


class StorageRecorder:
    """``RunRecorder`` over a :class:`RunDatabase` and per-run raw files; see the module
    docstring. ``disk_usage`` is injectable (tests), ``min_free_mb`` is the margin (MB)."""

    def __init__(
        self,
        data_dir: Path,
        database_url: str | None = None,
        *,
        rig_id: str = "",
        min_free_mb: float = DEFAULT_MIN_FREE_MB,
        disk_usage: Callable[[Path], _FreeSpace] = shutil.disk_usage,
        write_interval_s: float = 0.2,
        flush_interval_s: float = 0.5,
        chunk_rows: int = 16_384,
        max_backlog_rows: int = MAX_BACKLOG_ROWS,
        conformance: Conformance | None = None,
        retention: RetentionPolicy | None = None,
        shared_dir: Path | None = None,
    ) -> None:
        self.data_dir = Path(data_dir)
        self.runs_dir = self.data_dir / RAW_DIR
        self.runs_dir.mkdir(parents=True, exist_ok=True)
        self.rig_id = rig_id
        self.min_free_mb = min_free_mb
        self.disk_usage = disk_usage
        self.write_interval_s = write_interval_s
        self.flush_interval_s = flush_interval_s
        self.chunk_rows = chunk_rows
        self.max_backlog_rows = max_backlog_rows
        self.conformance = conformance
        self.db = RunDatabase(database_url or default_url(self.data_dir), self.data_dir)
        #: the last storage error (None while healthy)
        self.error: str | None = None
        self.recovered = recover_interrupted(self.db, self.data_dir, rig_id)
        self.files, self.replica = attach_shared(self.db, self.data_dir, shared_dir, rig_id)
        self._q: queue.SimpleQueue[tuple[Any, ...]] = queue.SimpleQueue()  # (kind, args...)
        self._lock = threading.Lock()
        self._backlog_rows = 0
        self._active: set[str] = set()  # begun and not ended (caller side)
        self._moving: set[str] = set()  # motion start sent to the writer (caller side)
        self._live: set[str] = set()  # begun, end not yet committed by the writer
        self._open: dict[str, OpenRun] = {}  # writer side
        self._events: list[tuple[str | None, Event]] = []
        self._errors: list[tuple[str, str]] = []
        #: run ends whose commit failed (disk full): retried until the database takes them
        self._pending_ends: dict[str, RunColumns] = {}
        self._last_sync = time.monotonic()
        self._closed = False
        limit_arenas()  # before the writer and the run threads allocate (server.storage.memory)
        self._thread = threading.Thread(target=self._loop, name="hfrr-run-log", daemon=True)
        self._thread.start()
        self.retention: RetentionTask | None = None
        if retention is not None:
            self.retention = RetentionTask(
                self.db, self.data_dir, retention, self.is_recording, self.retain_swap, rig_id
            )
            self.retention.start()

    # -- the RunRecorder protocol (any thread; never blocks) -----------------------------
    def check_start(self, spec: TestSpec) -> None:
        """Raise :class:`StorageError` when the run log cannot take this run."""
        if self._closed or not self._thread.is_alive():
            raise StorageError(f"the run log writer is not running ({self.error or 'stopped'})")
        if self.error is not None:
            self._probe()
        try:
            free = int(self.disk_usage(self.data_dir).free)
        except OSError as exc:
            raise StorageError(f"cannot read the free space of {self.data_dir}: {exc}") from exc
        check_free_space(spec, self.data_dir, free, self.min_free_mb)

    def begin(self, run: RunRecord) -> None:
        if self._closed:
            return
        self._active.add(run.run_id)
        self._live.add(run.run_id)
        self._q.put(("begin", RunSnap.of(run)))

    def samples(self, run: RunRecord, block: SampleBlock) -> None:
        if self._closed or (block.n == 0 and not block.slow):
            return
        if run.run_id not in self._moving and (t := motion_time(run)) is not None:
            self._moving.add(run.run_id)
            self._q.put(("motion", run.run_id, t))
        n = block.n
        with self._lock:
            drop = self._backlog_rows + n > self.max_backlog_rows
            if not drop:
                self._backlog_rows += n
        if drop:
            self._q.put(("dropped", run.run_id, n))
        else:
            self._q.put(("samples", run.run_id, block))

    def cycles(self, run: RunRecord, rows: CycleBatch) -> None:
        if self._closed or not rows:
            return
        self._q.put(("cycles", run.run_id, CycleBatch.from_rows(rows)))

    def event(self, run: RunRecord | None, event: Event) -> None:
        """Log an event: tied to its own ``run_id`` if it names one, else to ``run`` while
        that run is being recorded, else to no run (the global log)."""
        if self._closed:
            return
        run_id = event.run_id
        if run_id is None and run is not None and run.run_id in self._active:
            run_id = run.run_id
        self._q.put(("event", run_id, event))

    def end(self, run: RunRecord) -> None:
        if self._closed:
            return
        run_id = run.run_id
        self._active.discard(run_id)
        self._moving.discard(run_id)
        self._q.put(("end", RunSnap.of(run)))

    # -- for the API and tests -----------------------------------------------------------
    def is_recording(self, run_id: str) -> bool:
        """True from ``begin`` until the writer has committed the run's ``end``."""
        return run_id in self._live

    def raw_path(self, run_id: str) -> Path:
        return self.runs_dir / f"{run_id}.hfrr"

    def cycles_path(self, run_id: str) -> Path:
        """The run's cycles file (exists once its first cycles are written)."""
        return self.runs_dir / f"{run_id}{CYCLES_SUFFIX}"

    def slow_path(self, run_id: str) -> Path:
        """The run's slow-channel file (exists once the rig has sent slow rows)."""
        return self.runs_dir / f"{run_id}{SLOW_SUFFIX}"

    def flush(self, timeout_s: float = 30.0) -> None:
        """Wait until everything queued so far is written, synced and committed."""
        fut: concurrent.futures.Future[None] = concurrent.futures.Future()
        self._q.put(("flush", fut))
        fut.result(timeout_s)

    def delete(
        self, run_id: str, by: str, timeout_s: float = 30.0
    ) -> tuple[Deleted, ControlAction]:
        """Delete a run (raw file, cycles, events, row) through the writer, so nothing
        queued for it lands afterwards; logs a ``delete_run`` event (returned with the
        result). Raises :class:`RunInProgress` or :class:`UnknownRun`, or
        :class:`~server.model.errors.Unanswered` when the writer did not take it within
        ``timeout_s`` (then it is withdrawn: the run stays) or did not finish it."""
        fut: concurrent.futures.Future[tuple[Deleted, ControlAction]] = concurrent.futures.Future()
        self._q.put(("delete", run_id, by, fut))
        return wait_answer(fut, timeout_s, "the run log writer")

    def retain_swap(
        self, run_id: str, tmp: Path | None, rel: str, factor: int | None, timeout_s: float = 600.0
    ) -> None:
        """Apply raw retention to a finished run on the writer thread (see
        :mod:`server.storage.retention`): ``tmp`` (its decimated raw file) replaces the raw
        file atomically, or with ``factor`` None the raw file is dropped."""
        fut: concurrent.futures.Future[None] = concurrent.futures.Future()
        self._q.put(("retain", run_id, tmp, rel, factor, fut))
        fut.result(timeout_s)

    def put_result(self, run_id: str, result_json: str) -> None:
        """Store a run's scar result (JSON of :class:`server.results.ResultRecord`)."""
        with self.db.engine.begin() as conn:
            self.db.update_run(conn, run_id, {"result_json": result_json})

    def queue_store(self) -> SqlQueueStore:
        """The test queue, persisted in the same database."""
        return SqlQueueStore(self.db.engine, self.rig_id or "default")

    def close(self, timeout_s: float = 120.0) -> None:
        """Drain the queue, sync and close every file, stop the writer thread."""
        if self._closed:
            return
        if self.retention is not None:
            self.retention.stop()
        self._closed = True
        self._q.put(("close",))
        self._thread.join(timeout_s)
        if self._thread.is_alive():
            log.error("run log writer did not finish within %.0f s", timeout_s)
        else:
            self.db.dispose()
        self.replica.close(timeout_s)

    # -- writer thread -------------------------------------------------------------------
    def _loop(self) -> None:
        while True:
            try:
                msg = self._q.get(timeout=self._wait_s())
            except queue.Empty:
                msg = None
            if msg is not None and msg[0] == "close":
                self._final()
                return
            try:
                if msg is not None:
                    self._handle(msg)
                self._tick(force=False)
            except Exception as exc:
                target = msg[1] if msg is not None and len(msg) > 1 else None
                self._fail(
                    target if isinstance(target, str) else getattr(target, "run_id", None), exc
                )

    def _wait_s(self) -> float:
        now = time.monotonic()
        due = [self._last_sync + self.flush_interval_s]
        due += [o.pending_since + self.write_interval_s for o in self._open.values() if o.pending]
        cycles = any(o.pending_cycles for o in self._open.values())
        idle = not (cycles or self._events or self._errors) and len(due) == 1
        if idle and not any(o.dirty for o in self._open.values()):
            return 1.0
        return max(0.0, min(due) - now)

    def _handle(self, msg: tuple[Any, ...]) -> None:
        kind = msg[0]
        if kind == "samples":
            _, run_id, block = msg
            with self._lock:
                self._backlog_rows -= block.n
            self._on_samples(run_id, block)
        elif kind == "cycles":
            o = self._open.get(msg[1])
            if o is not None:
                o.pending_cycles.append(msg[2])
        elif kind == "event":
            _, run_id, ev = msg
            self._events.append((run_id, ev))
            o = self._open.get(run_id) if run_id else None
            # the row's outcome turns final only with the end's commit (summary, events, end
            # time at once): a reader never sees a terminal run without its last events
            if o is not None and isinstance(ev, StateChange) and ev.state in ACTIVE:
                o.state = ev.state
        elif kind == "motion":
            o = self._open.get(msg[1])
            if o is not None:
                o.t_motion = msg[2]  # the next progress commit carries it
        elif kind == "begin":
            self._on_begin(msg[1])
        elif kind == "end":
            self._on_end(msg[1])
            release_free_memory()  # the run's buffers back to the OS (server.storage.memory)
        elif kind == "dropped":
            self._on_dropped(msg[1], msg[2])
        elif kind == "flush":
            try:
                self._tick(force=True)
            finally:
                msg[1].set_result(None)
        elif kind == "delete":
            self._on_delete(msg[1], msg[2], msg[3])
        elif kind == "retain":
            fut = msg[-1]
            try:
                self._on_retain(*msg[1:-1])
                fut.set_result(None)
            except BaseException as exc:
                fut.set_exception(exc)

    def _on_begin(self, snap: RunSnap) -> None:
        if snap.run_id in self._open:
            return
        path = self.raw_path(snap.run_id)
        slow = self.slow_path(snap.run_id)
        cyc = self.cycles_path(snap.run_id)
        o = OpenRun(snap=snap, path=path, state=snap.state, rig_id=self.rig_id, slow_path=slow)
        o.cycles_path = cyc
        o.t_motion = snap.t_motion_s
        self._open[snap.run_id] = o
        spec = snap.spec
        values: RunColumns = {
            "id": snap.run_id,
            "rig_id": self.rig_id or snap.run_id.rsplit("-", 2)[0],
            **spec_columns(spec),
            "started_by": snap.by,
            "started_at": snap.started_at,
            "state": snap.state.value,
            "values_json": "{}",
            "summary_json": "{}",
            "raw_path": f"{RAW_DIR}/{path.name}",
            "raw_bytes": 0,
            "slow_path": f"{RAW_DIR}/{slow.name}",
            "slow_bytes": 0,
            "cycles_bytes": 0,
            "cycles_path": f"{RAW_DIR}/{cyc.name}",
            "t_motion_s": snap.t_motion_s,
            "samples": 0,
            "elapsed_s": 0.0,
        }
        with self.db.engine.begin() as conn:
            self.db.insert_run(conn, values)
            self._commit_batches(conn)

    def _on_samples(self, run_id: str, block: SampleBlock) -> None:
        o = self._open.get(run_id)
        if o is None:
            return
        if o.failed is not None:
            o.dropped += block.n
            return
        o.add(block)
        if o.pending_rows >= self.chunk_rows:
            self._raw_error(o, o.write_chunk())

    def _raw_error(self, o: OpenRun, message: str | None) -> None:
        if message is not None:
            self._set_error(o.snap.run_id, message)

    def _on_dropped(self, run_id: str, n: int) -> None:
        o = self._open.get(run_id)
        first = o is None or o.dropped == 0
        if o is not None:
            o.dropped += n
        if first:  # log and mark once per run; the total goes on the run at its end
            self._set_error(
                run_id,
                f"run log writer fell behind: samples dropped (backlog over "
                f"{self.max_backlog_rows} samples)",
            )

    def _set_error(self, run_id: str | None, message: str) -> None:
        log.error("run log: %s%s", message, f" (run {run_id})" if run_id else "")
        self.error = message
        self._events.append((run_id, StorageErrorEvent(message=message, by="run log")))
        if run_id is not None:
            self._errors.append((run_id, message))

    def _fail(self, run_id: str | None, exc: BaseException) -> None:
        log.exception("run log writer error")
        message = f"{type(exc).__name__}: {exc}"
        if run_id is None and len(self._open) == 1:
            run_id = next(iter(self._open))
        self._set_error(run_id, message)
        if run_id is not None:
            try:
                with self.db.engine.begin() as conn:
                    self.db.mark_error(conn, run_id, message)
            except Exception:
                log.exception("run log: cannot record the error on run %s", run_id)

    def _tick(self, *, force: bool) -> None:
        now = time.monotonic()
        if self._pending_ends:
            self._retry_ends()
        for o in self._open.values():
            if o.pending and (force or now - o.pending_since >= self.write_interval_s):
                self._raw_error(o, o.write_chunk())
        if force or now - self._last_sync >= self.flush_interval_s:
            self._sync()
            self._last_sync = now

    def _sync(self) -> None:
        """Write out pending samples and cycles, fsync, then commit: what the database holds
        (progress, events) never runs ahead of the files on disk."""
        for o in self._open.values():
            self._raw_error(o, o.sync())
            self.replica.note_run(o)  # the lab's shared copy (issue 16)
        if not (self._events or self._errors or self._open):
            return
        with self.db.engine.begin() as conn:
            self._commit_batches(conn)
            for run_id, o in self._open.items():
                self.db.update_run(conn, run_id, self._progress(o))

    def _commit_batches(self, conn: Connection) -> None:
        events, self._events = self._events, []
        errors, self._errors = self._errors, []
        self.db.insert_events(conn, events)
        for run_id, message in errors:
            self.db.mark_error(conn, run_id, message)

    @staticmethod
    def _progress(o: OpenRun) -> RunColumns:
        return {
            "state": o.state.value,
            "samples": o.rows,
            "raw_bytes": o.size,
            "slow_bytes": o.slow_size,
            "cycles_bytes": o.cyc.size if o.cyc else 0,
            "elapsed_s": o.elapsed_s,
            "t_motion_s": o.t_motion,
        }

    def _on_end(self, snap: RunSnap) -> None:
        o = self._open.pop(snap.run_id, None)
        values: RunColumns = {
            "state": snap.state.value,
            "ended_at": snap.ended_at if snap.ended_at is not None else time.time(),
            "reason": snap.reason,
            "values_json": dumps(snap.values),
            "summary_json": snap.summary.model_dump_json(),
        }
        # registered first: whatever fails below (a full disk), the end is retried, never lost
        self._pending_ends[snap.run_id] = values
        if o is not None:
            if snap.t_motion_s is not None:
                o.t_motion = snap.t_motion_s
            self._raw_error(o, o.close())
            try:  # SHA-256 beside the raw file, for the test report (else made on demand)
                known = o.raw.sha256.hexdigest() if o.raw is not None and not o.failed else None
                store_raw_digest(o.path, known)
            except OSError as exc:
                log.warning("run log: SHA-256 of %s not stored: %s", o.path.name, exc)
            self.replica.note_run(o, ended=True)
            fill_summary(snap.summary, o.slow_path if o.slow else None, o.t_motion)
            values["summary_json"] = snap.summary.model_dump_json()
            values.update(self._progress(o))
            values["state"] = snap.state.value
            if o.dropped:
                self._errors.append((snap.run_id, f"{o.dropped} samples not stored (see the log)"))
        try:
            cols = read_cycles(o.cycles_path) if o is not None and o.cycles_path else None
            with self.db.engine.begin() as conn:
                self._commit_batches(conn)
                self.db.update_run(conn, snap.run_id, values)
                if cols is not None:
                    self.db.insert_cycle_seconds(conn, second_means(cols, snap.run_id))
            del self._pending_ends[snap.run_id]
        finally:
            self._live.discard(snap.run_id)
        self._store_conformance(snap, cols)

    def _retry_ends(self) -> None:
        """Write the run ends an earlier commit could not (space may have come back)."""
        for run_id, values in list(self._pending_ends.items()):
            try:
                with self.db.engine.begin() as conn:
                    self.db.update_run(conn, run_id, values)
                    if values.get("state") == "failed" and self.error:
                        self.db.mark_error(conn, run_id, self.error)
            except Exception as exc:
                log.debug("run log: end of run %s still not written: %s", run_id, exc)
                return
            del self._pending_ends[run_id]
            log.warning("run log: end of run %s written after an earlier failure", run_id)

    def _store_conformance(self, snap: RunSnap, cols: dict[str, np.ndarray] | None) -> None:
        """Recipe conformance from the stored cycles (all of them, however long the run)."""
        if snap.spec.recipe is None or self.conformance is None:
            return
        try:
            batch = batch_of(cols) if cols is not None else self.db.cycle_batch(snap.run_id)
            report = self.conformance(snap.spec, batch)
            del batch
        except Exception:
            log.exception("conformance of %s failed", snap.run_id)
            return
        if report is not None:
            with self.db.engine.begin() as conn:
                self.db.update_run(
                    conn, snap.run_id, {"conformance_json": report.model_dump_json()}
                )

    def _on_delete(
        self, run_id: str, by: str, fut: concurrent.futures.Future[tuple[Deleted, ControlAction]]
    ) -> None:
        if not fut.set_running_or_notify_cancel():
            log.warning("deletion of run %s withdrawn by its caller: not done", run_id)
            return
        try:
            if run_id in self._open:
                raise RunInProgress(f"run {run_id} is still being recorded")
            self._tick(force=True)  # nothing queued for the run may land after the delete
            row = self.db.get_run(run_id)
            if row is None:
                raise UnknownRun(run_id)
            files = self.files.local(row)
            size = sum(p.stat().st_size for p in files if p.exists())
            ev = ControlAction(
                action="delete_run",
                deleted_run_id=run_id,
                outcome=RunState(row.state),
                started_at=row.started_at,
                by=by,
            )
            with self.db.engine.begin() as conn:
                self.db.delete_run(conn, run_id)
                self.db.insert_events(conn, [(None, ev)])
            for p in files:
                p.unlink(missing_ok=True)
            self.replica.remove_run(row, self.rig_id)
            log.info("run %s deleted by %s (%d bytes freed)", run_id, by, size)
            fut.set_result((Deleted(deleted=run_id, freed_bytes=size), ev))
        except BaseException as exc:
            fut.set_exception(exc)

    def _on_retain(self, run_id: str, tmp: Path | None, rel: str, factor: int | None) -> None:
        """Swap in a decimated raw file (or drop it) and record it, unless the run is being
        recorded, was deleted or retained meanwhile."""
        row = self.db.get_run(run_id)
        if run_id in self._open or row is None or row.raw_path != rel or row.raw_retained:
            return
        path = self.data_dir / rel
        before = path.stat().st_size if path.exists() else 0
        if tmp is not None:
            os.replace(tmp, path)  # atomic: readers see the old file or the new one
            _fsync_dir(path.parent)
        elif factor is None:
            path.unlink(missing_ok=True)
        after = path.stat().st_size if path.exists() else 0
        self.replica.replace(path)  # the shared copy follows: decimated or dropped too
        action: Literal["decimate", "drop"] = "drop" if factor is None else "decimate"
        what = "dropped" if factor is None else f"decimated 1 in {factor}"
        ev = RetentionEvent(
            run_id=run_id,
            action=action,
            factor=factor,
            bytes_before=before,
            bytes_after=after,
            by="raw retention",
        )
        with self.db.engine.begin() as conn:
            self.db.update_run(conn, run_id, {"raw_retained": what, "raw_bytes": after})
            self.db.insert_events(conn, [(run_id, ev)])
        log.info("raw retention: run %s samples %s (%d -> %d bytes)", run_id, what, before, after)

    def _final(self) -> None:
        """The close message: everything before it is handled; finish open runs."""
        try:
            self._retry_ends()
            self._tick(force=True)
            for run_id in list(self._open):
                o = self._open[run_id]
                log.warning("run %s still open at shutdown: marked interrupted", run_id)
                new = RunState.INTERRUPTED
                ev = StateChange(
                    previous=o.state,
                    state=new,
                    reason="server_shutdown",
                    by="run log",
                    run_id=run_id,
                )
                self._events.append((run_id, ev))
                snap = o.snap
                snap.state, snap.reason, snap.ended_at = new, "server_shutdown", None
                snap.summary = RunSummary(samples=o.rows, elapsed_s=o.elapsed_s)
                self._on_end(snap)
        except Exception as exc:
            self._fail(None, exc)

    # -- recovery from an error ----------------------------------------------------------
    def _probe(self) -> None:
        """After an error: raise StorageError unless the database answers and a raw file
        can be written, synced and removed again (then the error is cleared)."""
        probe = self.runs_dir / ".probe.hfrr"
        try:
            self.db.ping()
            probe.unlink(missing_ok=True)
            w = RawWriter(probe, [RawColumn("t_s", "<f8", "s")], {"probe": True})
            try:
                w.append(0, {"t_s": np.zeros(16)})
            finally:
                w.close()
            probe.unlink()
        except Exception as exc:
            raise StorageError(
                f"the run log is failing: {self.error} (still failing: {exc})"
            ) from exc
        log.warning("run log works again after: %s", self.error)
        self.error = None


def make_recorder(settings: Settings, *, conformance: Conformance | None = None) -> StorageRecorder:
    """The server's recorder: database at ``settings.database_url`` (default SQLite in the
    data directory), raw files in ``data_dir/runs``; ``HFRR_MIN_FREE_MB`` sets the margin;
    ``conformance`` judges a finished recipe run (the app passes the scheduler's)."""
    return StorageRecorder(
        settings.data_dir,
        settings.database_url,
        rig_id=settings.rig_id,
        min_free_mb=settings.min_free_mb,
        conformance=conformance,
        retention=RetentionPolicy.from_settings(settings),
        shared_dir=settings.shared_data_dir,
    )
