"""The run database: engine set-up, migrations at open, and the queries of the run log.

SQLite (the default, ``data_dir/runs.db``) runs in WAL mode with ``synchronous=FULL``: the
web side reads while the writer thread commits, and a committed transaction survives a
crash or power loss. pysqlite is switched to explicit ``BEGIN`` so DDL is transactional too
(SQLAlchemy's documented recipe), which the migrations rely on. The SQL itself is SQLAlchemy
Core, portable to PostgreSQL (``Settings.database_url``).
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from sqlalchemy import (
    Connection,
    Engine,
    create_engine,
    delete,
    event,
    func,
    insert,
    select,
    update,
)
from sqlalchemy.engine import Row

from server.model.cycles import CYCLE_FIELDS, CycleBatch, CycleMetrics
from server.model.events import Event, event_json, parse_event
from server.storage import cyclefile, schema
from server.storage.migrations import migrate
from server.storage.replica import RunFiles
from server.storage.schema import RunColumns


def default_url(data_dir: Path) -> str:
    """SQLite file ``runs.db`` in the data directory."""
    return f"sqlite:///{(data_dir / 'runs.db').resolve()}"


def _sqlite_dir(url: str) -> Path | None:
    prefix = "sqlite:///"
    if not url.startswith(prefix) or url == prefix or ":memory:" in url:
        return None
    return Path(url[len(prefix) :].split("?", 1)[0]).parent


class CycleRow(tuple[Any, ...]):
    """A cycle as :meth:`RunDatabase.cycle_page` gives it: (idx, *CYCLE_FIELDS)."""

    __slots__ = ()

    @property
    def idx(self) -> int:
        return int(self[0])


def make_engine(url: str) -> Engine:
    """An engine for ``url``; SQLite gets WAL, FULL sync, a busy timeout, explicit BEGIN."""
    if not url.startswith("sqlite"):
        return create_engine(url, pool_pre_ping=True)
    engine = create_engine(url, connect_args={"check_same_thread": False, "timeout": 30.0})

    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_conn: Any, _record: Any) -> None:
        dbapi_conn.isolation_level = None  # we emit BEGIN ourselves (transactional DDL)
        cur = dbapi_conn.cursor()
        cur.execute("PRAGMA journal_mode=WAL")
        cur.execute("PRAGMA synchronous=FULL")
        cur.execute("PRAGMA busy_timeout=30000")
        cur.close()

    @event.listens_for(engine, "begin")
    def _on_begin(conn: Connection) -> None:
        conn.exec_driver_sql("BEGIN")

    return engine


def clean_json(value: Any) -> Any:
    """``value`` with non-finite floats replaced by None (strict JSON), recursively."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): clean_json(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [clean_json(v) for v in value]
    return value


def dumps(value: Any) -> str:
    """Strict JSON text (NaN and inf become null) for a text column."""
    return json.dumps(clean_json(value), default=str)


@dataclass(frozen=True)
class RunFilter:
    """Filters of the run list; None means "any". Times are unix s, ``until`` exclusive."""

    outcome: str | None = None
    since: float | None = None
    until: float | None = None
    operator: str | None = None
    sample: str | None = None
    rig: str | None = None


class RunDatabase:
    """The run log's database; thread-safe (one engine, pooled connections)."""

    def __init__(self, url: str, data_dir: Path | None = None) -> None:
        self.url = url
        #: where the runs' files are (relative paths in the rows); a SQLite file's directory
        #: unless given (the default layout: ``data_dir/runs.db``)
        self.data_dir = data_dir if data_dir is not None else _sqlite_dir(url)
        #: finds a file that is not here in the lab's shared copy (set by the recorder)
        self.files: RunFiles | None = None
        self.engine = make_engine(url)
        self.applied_migrations = migrate(self.engine)

    def dispose(self) -> None:
        self.engine.dispose()

    def ping(self) -> None:
        """Raise if the database cannot be reached."""
        with self.engine.connect() as conn:
            conn.exec_driver_sql("SELECT 1")

    # -- reads --------------------------------------------------------------------------
    def list_runs(self, flt: RunFilter, limit: int, offset: int) -> tuple[int, list[Row[Any]]]:
        """(total matching, one page of rows newest first)."""
        r = schema.runs
        conds = []
        if flt.outcome is not None:
            conds.append(r.c.state == flt.outcome)
        if flt.since is not None:
            conds.append(r.c.started_at >= flt.since)
        if flt.until is not None:
            conds.append(r.c.started_at < flt.until)
        if flt.operator is not None:
            conds.append(r.c.operator == flt.operator)
        if flt.sample is not None:
            conds.append(r.c.sample_label == flt.sample)
        if flt.rig is not None:
            conds.append(r.c.rig_id == flt.rig)
        with self.engine.connect() as conn:
            total = conn.execute(select(func.count()).select_from(r).where(*conds)).scalar()
            rows = conn.execute(
                select(r)
                .where(*conds)
                .order_by(r.c.started_at.desc(), r.c.id.desc())
                .limit(limit)
                .offset(offset)
            ).all()
        return int(total or 0), list(rows)

    def get_run(self, run_id: str) -> Row[Any] | None:
        with self.engine.connect() as conn:
            return conn.execute(select(schema.runs).where(schema.runs.c.id == run_id)).first()

    def runs_in_states(self, states: Sequence[str]) -> list[Row[Any]]:
        r = schema.runs
        with self.engine.connect() as conn:
            return list(conn.execute(select(r).where(r.c.state.in_(states))).all())

    def events(self, run_id: str) -> list[Event]:
        """The run's events in order, as recorded (with their row ``id``)."""
        e = schema.events
        with self.engine.connect() as conn:
            rows = conn.execute(select(e).where(e.c.run_id == run_id).order_by(e.c.id)).all()
        return [parse_event(row.data_json, row.id) for row in rows]

    def log_events(self, limit: int = 200) -> list[Event]:
        """The newest events not tied to a run (deletions, link changes), newest last."""
        e = schema.events
        with self.engine.connect() as conn:
            rows = conn.execute(
                select(e).where(e.c.run_id.is_(None)).order_by(e.c.id.desc()).limit(limit)
            ).all()
        return [parse_event(row.data_json, row.id) for row in reversed(rows)]

    # -- cycles: the run's cycles file (v5), else rows of the old ``cycles`` table ----------
    def cycles_file(self, run_id: str) -> Path | None:
        """The run's cycles file when it has one on this machine or in the lab's shared copy
        (None: its cycles are rows of the ``cycles`` table, from before v5, or the file is
        on another rig's disk only)."""
        if self.data_dir is None:
            return None
        r = schema.runs
        with self.engine.connect() as conn:
            got = conn.execute(select(r.c.cycles_path, r.c.rig_id).where(r.c.id == run_id)).first()
        if got is None or not got[0]:
            return None
        rel, rig_id = got
        path = self.files.path(rig_id, rel) if self.files else self.data_dir / rel
        return path if path.exists() else None

    def cycle_arrays(
        self, run_id: str, after_idx: int = -1, limit: int | None = None, stride: int = 1
    ) -> dict[str, np.ndarray]:
        """Cycles with ``idx > after_idx`` in order (every ``stride``-th index), at most
        ``limit``, as columns (``idx`` int64, the CYCLE_FIELDS float64, NaN = none)."""
        path = self.cycles_file(run_id)
        if path is not None:
            return cyclefile.read_cycles(path, after_idx, limit, stride)
        rows = self._table_page(run_id, after_idx, limit, stride)
        out = cyclefile.empty()
        if rows:
            arr = np.array(
                [[math.nan if v is None else v for v in r] for r in rows], dtype=np.float64
            )
            out = {n: arr[:, j] for j, n in enumerate(cyclefile.NAMES)}
            out["idx"] = out["idx"].astype(np.int64)
        return out

    def cycle_count(self, run_id: str) -> int:
        path = self.cycles_file(run_id)
        if path is not None:
            return cyclefile.count_and_last(path)[0]
        c = schema.cycles
        with self.engine.connect() as conn:
            n = conn.execute(select(func.count()).select_from(c).where(c.c.run_id == run_id))
            return int(n.scalar() or 0)

    def last_cycle_index(self, run_id: str) -> int | None:
        path = self.cycles_file(run_id)
        if path is not None:
            return cyclefile.count_and_last(path)[1]
        c = schema.cycles
        with self.engine.connect() as conn:
            v = conn.execute(select(func.max(c.c.idx)).where(c.c.run_id == run_id)).scalar()
        return None if v is None else int(v)

    def _table_page(
        self, run_id: str, after_idx: int, limit: int | None, stride: int
    ) -> list[Row[Any]]:
        c = schema.cycles
        q = select(c.c.idx, *(c.c[name] for name in CYCLE_FIELDS)).where(
            c.c.run_id == run_id, c.c.idx > after_idx
        )
        if stride > 1:
            q = q.where(c.c.idx % stride == 0)
        q = q.order_by(c.c.idx)
        if limit is not None:
            q = q.limit(limit)
        with self.engine.connect() as conn:
            return list(conn.execute(q).all())

    def cycle_page(
        self, run_id: str, after_idx: int, limit: int, stride: int = 1
    ) -> list[tuple[Any, ...]]:
        """Cycles with ``idx > after_idx`` in order (every ``stride``-th index), at most
        ``limit`` rows (``.idx`` and the CYCLE_FIELDS; None = none): keyset paging."""
        cols = self.cycle_arrays(run_id, after_idx, limit, stride)
        lists = [cols[n].tolist() for n in cyclefile.NAMES]
        return [
            CycleRow((r[0], *(None if v != v else v for v in r[1:])))
            for r in zip(*lists, strict=True)
        ]

    def cycle_batch(self, run_id: str) -> CycleBatch:
        """Every stored cycle of a run (conformance at its end, a recovered run's summary)."""
        return cyclefile.batch_of(self.cycle_arrays(run_id))

    def cycle_seconds(self, run_id: str) -> list[Row[Any]]:
        """The run's per-second cycle means (``second``, ``n``, ``first_idx``, metrics)."""
        cs = schema.cycle_seconds
        with self.engine.connect() as conn:
            q = select(cs).where(cs.c.run_id == run_id).order_by(cs.c.second)
            return list(conn.execute(q).all())

    # -- writes (the recorder's writer thread, and recovery) ----------------------------
    @staticmethod
    def insert_run(conn: Connection, values: RunColumns) -> None:
        conn.execute(insert(schema.runs).values(**values))

    @staticmethod
    def update_run(conn: Connection, run_id: str, values: RunColumns) -> None:
        conn.execute(update(schema.runs).where(schema.runs.c.id == run_id).values(**values))

    @staticmethod
    def mark_error(conn: Connection, run_id: str, message: str) -> None:
        """Record a storage error on a run (the first one is kept)."""
        r = schema.runs
        conn.execute(
            update(r)
            .where(r.c.id == run_id, r.c.storage_error.is_(None))
            .values(storage_error=message)
        )

    @staticmethod
    def insert_cycles(conn: Connection, run_id: str, rows: Iterable[CycleMetrics]) -> int:
        params = [
            {
                "run_id": run_id,
                "idx": r.index,
                **{
                    name: (v if math.isfinite(v := float(getattr(r, name))) else None)
                    for name in CYCLE_FIELDS
                },
            }
            for r in rows
        ]
        if params:
            conn.execute(insert(schema.cycles), params)
        return len(params)

    @staticmethod
    def insert_cycle_seconds(conn: Connection, rows: Sequence[dict[str, Any]]) -> None:
        """Per-second cycle means of a run (:func:`server.storage.cyclefile.second_means`)."""
        for start in range(0, len(rows), 2000):
            conn.execute(insert(schema.cycle_seconds), list(rows[start : start + 2000]))

    @staticmethod
    def insert_events(conn: Connection, rows: Sequence[tuple[str | None, Event]]) -> None:
        params = [
            {
                "run_id": run_id,
                "at": ev.at,
                "type": ev.type,
                "by": None if ev.by is None else ev.by[:200],
                "data_json": event_json(ev),
            }
            for run_id, ev in rows
        ]
        if params:
            conn.execute(insert(schema.events), params)

    @staticmethod
    def delete_run(conn: Connection, run_id: str) -> None:
        conn.execute(delete(schema.cycles).where(schema.cycles.c.run_id == run_id))
        cs = schema.cycle_seconds
        conn.execute(delete(cs).where(cs.c.run_id == run_id))
        conn.execute(delete(schema.events).where(schema.events.c.run_id == run_id))
        conn.execute(delete(schema.runs).where(schema.runs.c.id == run_id))
