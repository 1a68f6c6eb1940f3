"""Versioned schema: a ``schema_version`` table and ordered migration functions.

At startup :func:`migrate` applies, in order, every migration whose version is above the
highest one recorded; each migration and the insert of its version row run in one
transaction (DDL is transactional on SQLite, with the engine set up by
:func:`server.storage.db.make_engine`, and on PostgreSQL), so a crash mid-migration leaves
the database at the previous version, and a re-run is a no-op. A database newer than this
code is refused rather than guessed at.

Why not Alembic: the schema is three tables, migrations must run unattended at every start
of the server (no ``alembic upgrade`` step for the operator), and this is ~60 lines that a
test exercises end to end. Each migration keeps its own frozen table declarations (a line of
text a column, read by :func:`_table`); never edit an applied migration, add the next one.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from sqlalchemy import (
    BigInteger,
    Column,
    Connection,
    Engine,
    Float,
    Index,
    Integer,
    MetaData,
    String,
    Table,
    Text,
    inspect,
    select,
)

from server.storage import schema


class SchemaError(RuntimeError):
    """The database's schema cannot be brought to this code's version."""


@dataclass(frozen=True)
class Migration:
    """One step of the schema: version number (1, 2, ...), a name, and the DDL to run."""

    version: int
    name: str
    apply: Callable[[Connection], None]


#: The SQL type names a frozen column line may use.
_TYPES: dict[str, Callable[..., Any]] = {
    "VARCHAR": String,
    "TEXT": Text,
    "FLOAT": Float,
    "BIGINT": BigInteger,
    "INTEGER": Integer,
}


def _table(name: str, md: MetaData, columns: str, *more: Column[Any]) -> Table:
    """A frozen table declaration in ``md``: ``columns`` one a line, ``name TYPE[(size)]``
    then any of ``PRIMARY KEY``, ``AUTOINCREMENT``, ``NOT NULL``, ``UNIQUE``; ``more``
    after them."""
    return Table(name, md, *(_column(line) for line in columns.strip().splitlines()), *more)


def _column(line: str) -> Column[Any]:
    name, type_name, *words = line.split()
    base, _, size = type_name.rstrip(")").partition("(")
    type_: Any = _TYPES[base](int(size)) if size else _TYPES[base]
    constraints = " ".join(words)
    kw: dict[str, Any] = {
        key: value
        for key, word, value in (
            ("primary_key", "PRIMARY KEY", True),
            ("autoincrement", "AUTOINCREMENT", True),
            ("nullable", "NOT NULL", False),
            ("unique", "UNIQUE", True),
        )
        if word in constraints
    }
    return Column(name, type_, **kw)


#: The cycle columns of version 1 (CycleMetrics' fields then; later ones come by migration).
_V1_CYCLE_FIELDS = (
    "t_s",
    "amplitude_um",
    "target_um",
    "offset_um",
    "thd",
    "friction_mean_n",
    "friction_coefficient",
    "normal_force_n",
    "peak_voltage_v",
)


#: The cycle columns at version 5 (the v1 ones, then v4's film and fluid temperature).
_V7_CYCLE_FIELDS = (*_V1_CYCLE_FIELDS, "film_pct", "fluid_temperature_c")


def _v1_initial(conn: Connection) -> None:
    """Version 1: runs, cycles, events (frozen copy of the declarations at version 1)."""
    md = MetaData()
    runs = _table(
        "runs",
        md,
        """
        id               VARCHAR(100) PRIMARY KEY
        rig_id           VARCHAR(40)  NOT NULL
        spec_json        TEXT         NOT NULL
        recipe           VARCHAR(100)
        controller       VARCHAR(20)  NOT NULL
        gains_json       TEXT         NOT NULL
        operator         VARCHAR(100) NOT NULL
        sample_label     VARCHAR(200) NOT NULL
        specimen_label   VARCHAR(200) NOT NULL
        started_by       VARCHAR(200)
        software_version VARCHAR(40)  NOT NULL
        started_at       FLOAT        NOT NULL
        ended_at         FLOAT
        state            VARCHAR(20)  NOT NULL
        reason           VARCHAR(200)
        values_json      TEXT         NOT NULL
        summary_json     TEXT         NOT NULL
        raw_path         VARCHAR(400)
        raw_bytes        BIGINT       NOT NULL
        samples          BIGINT       NOT NULL
        elapsed_s        FLOAT        NOT NULL
        storage_error    TEXT
        """,
    )
    Index("ix_runs_started_at", runs.c.started_at)
    Index("ix_runs_state", runs.c.state)
    Index("ix_runs_operator", runs.c.operator)
    Index("ix_runs_sample_label", runs.c.sample_label)
    _table(
        "cycles",
        md,
        """
        run_id VARCHAR(100) PRIMARY KEY
        idx    INTEGER      PRIMARY KEY
        """,
        *(Column(name, Float) for name in _V1_CYCLE_FIELDS),
    )
    events = _table(
        "events",
        md,
        """
        id        INTEGER      PRIMARY KEY AUTOINCREMENT
        run_id    VARCHAR(100)
        at        FLOAT        NOT NULL
        type      VARCHAR(20)  NOT NULL
        by        VARCHAR(200)
        data_json TEXT         NOT NULL
        """,
    )
    Index("ix_events_run_id", events.c.run_id)
    md.create_all(conn)


def _v2_queue_and_results(conn: Connection) -> None:
    """Version 2: the test queue, a key/value table, and each run's result and conformance."""
    md = MetaData()
    _table(
        "queue_items",
        md,
        """
        id           VARCHAR(40)  PRIMARY KEY
        rig_id       VARCHAR(40)  NOT NULL
        position     FLOAT        NOT NULL
        status       VARCHAR(30)  NOT NULL
        spec_json    TEXT         NOT NULL
        run_id       VARCHAR(100)
        outcome      VARCHAR(30)
        created_at   FLOAT        NOT NULL
        created_by   VARCHAR(200)
        confirmed_by VARCHAR(200)
        note         TEXT
        """,
    )
    _table(
        "kv",
        md,
        """
        key   VARCHAR(100) PRIMARY KEY
        value TEXT         NOT NULL
        """,
    )
    md.create_all(conn)
    conn.exec_driver_sql("ALTER TABLE runs ADD COLUMN result_json TEXT")
    conn.exec_driver_sql("ALTER TABLE runs ADD COLUMN conformance_json TEXT")


def _v3_queue_times(conn: Connection) -> None:
    """Version 3: when each queue item started and finished (unix s)."""
    conn.exec_driver_sql("ALTER TABLE queue_items ADD COLUMN started_at FLOAT")
    conn.exec_driver_sql("ALTER TABLE queue_items ADD COLUMN finished_at FLOAT")


def _v4_lubricity(conn: Connection) -> None:
    """Version 4 (issue 12): each cycle's bath temperature and film share; each run's rig
    time of motion start (s; the heating phase lies before it) and its slow-channel file."""
    conn.exec_driver_sql("ALTER TABLE cycles ADD COLUMN fluid_temperature_c FLOAT")
    conn.exec_driver_sql("ALTER TABLE cycles ADD COLUMN film_pct FLOAT")
    conn.exec_driver_sql("ALTER TABLE runs ADD COLUMN t_motion_s FLOAT")
    conn.exec_driver_sql("ALTER TABLE runs ADD COLUMN slow_path VARCHAR(400)")
    conn.exec_driver_sql("ALTER TABLE runs ADD COLUMN slow_bytes BIGINT")


def _v5_lab_status(conn: Connection) -> None:
    """Version 5 (issue 16, the lab): each rig's published status, verification results on
    the reference fluids, calibration records (frozen copy of the declarations)."""
    md = MetaData()
    _table(
        "lab_status",
        md,
        """
        rig_id      VARCHAR(40) PRIMARY KEY
        last_seen   FLOAT       NOT NULL
        state       VARCHAR(20) NOT NULL
        status_json TEXT        NOT NULL
        """,
    )
    ver = _table(
        "lab_verifications",
        md,
        """
        run_id      VARCHAR(100) PRIMARY KEY
        rig_id      VARCHAR(40)  NOT NULL
        fluid       VARCHAR(40)  NOT NULL
        at          FLOAT        NOT NULL
        value_um    FLOAT        NOT NULL
        source      VARCHAR(20)  NOT NULL
        accepted_um FLOAT        NOT NULL
        band_um     FLOAT        NOT NULL
        passed      INTEGER      NOT NULL
        by          VARCHAR(200)
        """,
    )
    Index("ix_lab_verifications_rig", ver.c.rig_id, ver.c.at)
    cal = _table(
        "lab_calibrations",
        md,
        """
        id          VARCHAR(40)  PRIMARY KEY
        rig_id      VARCHAR(40)  NOT NULL
        kind        VARCHAR(20)  NOT NULL
        at          FLOAT        NOT NULL
        by          VARCHAR(200) NOT NULL
        record_json TEXT         NOT NULL
        passed      INTEGER      NOT NULL
        due_at      FLOAT        NOT NULL
        """,
    )
    Index("ix_lab_calibrations_rig", cal.c.rig_id, cal.c.at)
    md.create_all(conn)


def _v6_users_sessions(conn: Connection) -> None:
    """Version 6 (issue 13): named users and server-side sessions (server.storage.users);
    secrets stored as SHA-256."""
    md = MetaData()
    _table(
        "users",
        md,
        """
        name          VARCHAR(100) PRIMARY KEY
        role          VARCHAR(20)  NOT NULL
        secret_sha256 VARCHAR(64)  NOT NULL UNIQUE
        created_at    FLOAT        NOT NULL
        revoked_at    FLOAT
        source        VARCHAR(20)  NOT NULL
        """,
    )
    sessions = _table(
        "sessions",
        md,
        """
        id_sha256    VARCHAR(64)  PRIMARY KEY
        user_name    VARCHAR(100) NOT NULL
        created_at   FLOAT        NOT NULL
        expires_at   FLOAT        NOT NULL
        ended_at     FLOAT
        ended_reason VARCHAR(40)
        """,
    )
    Index("ix_sessions_user_name", sessions.c.user_name)
    md.create_all(conn)


def _v7_cycles_out_of_db(conn: Connection) -> None:
    """Version 7 (issue 15): a run's cycles go to its cycles file (``runs.cycles_path``,
    ``cycles_bytes``); the database keeps their per-second means (``cycle_seconds``). Rows
    of runs recorded before stay in ``cycles`` and are still read from there. And
    ``raw_retained``: what the raw retention did to the run's samples file."""
    md = MetaData()
    _table(
        "cycle_seconds",
        md,
        """
        run_id    VARCHAR(100) PRIMARY KEY
        second    INTEGER      PRIMARY KEY
        n         INTEGER      NOT NULL
        first_idx BIGINT       NOT NULL
        """,
        *(Column(name, Float) for name in _V7_CYCLE_FIELDS),
    )
    md.create_all(conn)
    conn.exec_driver_sql("ALTER TABLE runs ADD COLUMN cycles_path VARCHAR(400)")
    conn.exec_driver_sql("ALTER TABLE runs ADD COLUMN cycles_bytes BIGINT")
    conn.exec_driver_sql("ALTER TABLE runs ADD COLUMN raw_retained VARCHAR(100)")


def _v8_run_list_indexes(conn: Connection) -> None:
    """Version 8 (issue 15): the run list's filters each with the start time (its order), so
    a filtered page of ``GET /api/runs`` reads only its rows however many runs there are;
    the rig id had no index at all."""
    for name, col in (
        ("ix_runs_rig_started", "rig_id"),
        ("ix_runs_state_started", "state"),
        ("ix_runs_operator_started", "operator"),
        ("ix_runs_sample_started", "sample_label"),
    ):
        conn.exec_driver_sql(f"CREATE INDEX {name} ON runs ({col}, started_at)")


#: Every migration, in order. Append only.
MIGRATIONS: tuple[Migration, ...] = (
    Migration(1, "runs, cycles, events", _v1_initial),
    Migration(2, "queue, kv, run result and conformance", _v2_queue_and_results),
    Migration(3, "queue item start and finish times", _v3_queue_times),
    Migration(4, "cycle fluid temperature and film, run motion start and slow file", _v4_lubricity),
    Migration(5, "lab status, verifications, calibrations", _v5_lab_status),
    Migration(6, "users and sessions", _v6_users_sessions),
    Migration(7, "cycles out of the database, raw retention", _v7_cycles_out_of_db),
    Migration(8, "run list indexes", _v8_run_list_indexes),
)


def current_version(conn: Connection) -> int:
    """The highest applied migration (0 for an empty database)."""
    if not inspect(conn).has_table("schema_version"):
        return 0
    sv = schema.schema_version
    v = conn.execute(select(sv.c.version).order_by(sv.c.version.desc()).limit(1)).scalar()
    return int(v or 0)


#: Key of the PostgreSQL advisory lock that serialises migrations of several rig servers.
MIGRATION_LOCK_KEY = 0x48465252  # "HFRR"


def migrate(engine: Engine, migrations: Sequence[Migration] = MIGRATIONS) -> list[int]:
    """Bring the database to the last of ``migrations``; returns the versions applied.

    Several servers may start at once against one PostgreSQL: a session advisory lock makes
    them migrate one after another (the others then find nothing to do). On SQLite the
    engine's immediate transactions serialise the version check and the migration.
    """
    versions = [m.version for m in migrations]
    if versions != list(range(1, len(versions) + 1)):
        raise SchemaError(f"migrations must be numbered 1..n in order, got {versions}")
    with engine.connect() as lock_conn:
        locked = engine.dialect.name == "postgresql"
        if locked:
            lock_conn.exec_driver_sql(f"SELECT pg_advisory_lock({MIGRATION_LOCK_KEY})")
            lock_conn.commit()
        try:
            return _migrate_locked(engine, migrations)
        finally:
            if locked:
                lock_conn.exec_driver_sql(f"SELECT pg_advisory_unlock({MIGRATION_LOCK_KEY})")
                lock_conn.commit()


def _migrate_locked(engine: Engine, migrations: Sequence[Migration]) -> list[int]:
    with engine.begin() as conn:
        schema.schema_version.create(conn, checkfirst=True)
        have = current_version(conn)
    if have > len(migrations):
        raise SchemaError(
            f"database schema version {have} is newer than this software "
            f"(it knows versions up to {len(migrations)}); upgrade the software"
        )
    applied: list[int] = []
    for m in migrations[have:]:
        with engine.begin() as conn:
            if current_version(conn) >= m.version:  # applied meanwhile by another process
                continue
            m.apply(conn)
            conn.execute(
                schema.schema_version.insert().values(
                    version=m.version, name=m.name, applied_at=time.time()
                )
            )
        applied.append(m.version)
    return applied
