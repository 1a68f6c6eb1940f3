"""The run database's tables as the code uses them (SQLAlchemy Core, portable SQL).

This declares the *current* schema; :mod:`server.storage.migrations` builds it step by step
(a test checks that the migrated database has exactly these tables and columns). Times are
unix seconds (float, UTC); JSON is stored as text so SQLite and PostgreSQL behave the same.
There are no foreign keys: events can arrive before their run's row (the "starting" state
event precedes ``begin``), and a deleted run's audit event outlives it.
"""

from __future__ import annotations

from typing import TypedDict

from sqlalchemy import BigInteger, Column, Float, Index, Integer, MetaData, String, Table, Text

from server.model.cycles import CYCLE_FIELDS

metadata = MetaData()

#: Column types of the identifiers that several tables hold (run ids are time-stamped names).
RUN_ID = String(100)
RIG_ID = String(40)

runs = Table(
    "runs",
    metadata,
    Column("id", RUN_ID, primary_key=True),
    Column("rig_id", RIG_ID, nullable=False),
    Column("spec_json", Text, nullable=False),
    Column("recipe", String(100)),
    Column("controller", String(20), nullable=False),
    Column("gains_json", Text, nullable=False),
    Column("operator", String(100), nullable=False, default=""),
    Column("sample_label", String(200), nullable=False, default=""),
    Column("specimen_label", String(200), nullable=False, default=""),
    Column("started_by", String(200)),
    Column("software_version", String(40), nullable=False),
    Column("started_at", Float, nullable=False),  # unix s
    Column("ended_at", Float),  # unix s
    Column("state", String(20), nullable=False),
    Column("reason", String(200)),
    Column("values_json", Text, nullable=False, default="{}"),  # trip values etc.
    Column("summary_json", Text, nullable=False, default="{}"),
    Column("raw_path", String(400)),  # relative to the data directory
    Column("raw_bytes", BigInteger, nullable=False, default=0),  # size on disk, bytes
    Column("samples", BigInteger, nullable=False, default=0),
    Column("elapsed_s", Float, nullable=False, default=0.0),
    Column("storage_error", Text),
    Column("result_json", Text),  # scar measurement and verdicts (server.results), v2
    Column("conformance_json", Text),  # recipe conformance report, v2
    Column("t_motion_s", Float),  # rig time of motion start, s (None: never started), v4
    Column("slow_path", String(400)),  # slow channels' raw file, relative to data_dir, v4
    Column("slow_bytes", BigInteger),  # its size on disk, bytes, v4
    Column("cycles_path", String(400)),  # per-cycle metrics' raw file, relative to data_dir, v7
    Column("cycles_bytes", BigInteger),  # its size on disk, bytes, v7
    Column("raw_retained", String(100)),  # raw retention applied ("decimated 1 in 10"), v7
)
Index("ix_runs_started_at", runs.c.started_at)
Index("ix_runs_state", runs.c.state)
Index("ix_runs_operator", runs.c.operator)
Index("ix_runs_sample_label", runs.c.sample_label)
Index("ix_runs_rig_started", runs.c.rig_id, runs.c.started_at)  # v8
Index("ix_runs_state_started", runs.c.state, runs.c.started_at)  # v8
Index("ix_runs_operator_started", runs.c.operator, runs.c.started_at)  # v8
Index("ix_runs_sample_started", runs.c.sample_label, runs.c.started_at)  # v8

#: The cycle columns are CycleMetrics' fields; ``idx`` is CycleMetrics.index (``index`` is
#: reserved SQL).
__all__ = [
    "CYCLE_FIELDS",
    "RunColumns",
    "cycle_seconds",
    "cycles",
    "events",
    "kv",
    "queue_items",
    "runs",
    "sessions",
    "users",
]


class RunColumns(TypedDict, total=False):
    """Values of a ``runs`` row as the recorder writes them (any subset for an update)."""

    id: str
    rig_id: str
    spec_json: str
    recipe: str | None
    controller: str
    gains_json: str
    operator: str
    sample_label: str
    specimen_label: str
    started_by: str | None
    software_version: str
    started_at: float
    ended_at: float | None
    state: str
    reason: str | None
    values_json: str
    summary_json: str
    raw_path: str | None
    raw_bytes: int
    samples: int
    elapsed_s: float
    storage_error: str | None
    result_json: str | None
    conformance_json: str | None
    t_motion_s: float | None
    slow_path: str | None
    slow_bytes: int
    cycles_path: str | None
    cycles_bytes: int
    raw_retained: str | None


cycles = Table(
    "cycles",
    metadata,
    Column("run_id", RUN_ID, primary_key=True),
    Column("idx", Integer, primary_key=True, autoincrement=False),
    *(Column(name, Float) for name in CYCLE_FIELDS),
)

#: Per-second means of a run's cycles (v7): one row per second of test time with cycles
#: (``second`` = floor of their ``t_s``), for browsing; the cycles themselves are in the run's
#: cycles file (server.storage.cyclefile). Runs recorded before v7 have rows in ``cycles``.
cycle_seconds = Table(
    "cycle_seconds",
    metadata,
    Column("run_id", RUN_ID, primary_key=True),
    Column("second", Integer, primary_key=True, autoincrement=False),
    Column("n", Integer, nullable=False),
    Column("first_idx", BigInteger, nullable=False),
    *(Column(name, Float) for name in CYCLE_FIELDS),
)

events = Table(
    "events",
    metadata,
    Column("id", Integer, primary_key=True, autoincrement=True),
    Column("run_id", RUN_ID),
    Column("at", Float, nullable=False),  # unix s
    Column("type", String(20), nullable=False),
    Column("by", String(200)),
    Column("data_json", Text, nullable=False),
)
Index("ix_events_run_id", events.c.run_id)

queue_items = Table(
    "queue_items",
    metadata,
    Column("id", String(40), primary_key=True),
    Column("rig_id", RIG_ID, nullable=False),
    Column("position", Float, nullable=False),
    Column("status", String(30), nullable=False),
    Column("spec_json", Text, nullable=False),
    Column("run_id", RUN_ID),
    Column("outcome", String(30)),
    Column("created_at", Float, nullable=False),  # unix s
    Column("created_by", String(200)),
    Column("confirmed_by", String(200)),
    Column("note", Text),
    Column("started_at", Float),  # unix s, v3
    Column("finished_at", Float),  # unix s, v3
)

kv = Table(
    "kv",
    metadata,
    Column("key", String(100), primary_key=True),
    Column("value", Text, nullable=False),
)

#: Named users (server.storage.users): the secret only as its SHA-256 (hex).
users = Table(
    "users",
    metadata,
    Column("name", String(100), primary_key=True),
    Column("role", String(20), nullable=False),
    Column("secret_sha256", String(64), nullable=False, unique=True),
    Column("created_at", Float, nullable=False),  # unix s
    Column("revoked_at", Float),  # unix s
    Column("source", String(20), nullable=False),
)

#: Server-side sessions: the cookie value only as its SHA-256 (hex).
sessions = Table(
    "sessions",
    metadata,
    Column("id_sha256", String(64), primary_key=True),
    Column("user_name", String(100), nullable=False),
    Column("created_at", Float, nullable=False),  # unix s
    Column("expires_at", Float, nullable=False),  # unix s
    Column("ended_at", Float),  # unix s
    Column("ended_reason", String(40)),
)
Index("ix_sessions_user_name", sessions.c.user_name)

schema_version = Table(
    "schema_version",
    metadata,
    Column("version", Integer, primary_key=True, autoincrement=False),
    Column("name", String(200), nullable=False),
    Column("applied_at", Float, nullable=False),  # unix s
)

# -- the lab (issue 16): each rig's live status, verification results, calibrations, v5 ------
lab_status = Table(
    "lab_status",
    metadata,
    Column("rig_id", RIG_ID, primary_key=True),
    Column("last_seen", Float, nullable=False),  # unix s
    Column("state", String(20), nullable=False),
    Column("status_json", Text, nullable=False),  # server.lab.status.RigStatus
)

lab_verifications = Table(
    "lab_verifications",
    metadata,
    Column("run_id", RUN_ID, primary_key=True),
    Column("rig_id", RIG_ID, nullable=False),
    Column("fluid", String(40), nullable=False),
    Column("at", Float, nullable=False),  # unix s (the run's end)
    Column("value_um", Float, nullable=False),
    Column("source", String(20), nullable=False),  # "simulated" | "measured"
    Column("accepted_um", Float, nullable=False),
    Column("band_um", Float, nullable=False),
    Column("passed", Integer, nullable=False),  # 1 / 0
    Column("by", String(200)),
)
Index("ix_lab_verifications_rig", lab_verifications.c.rig_id, lab_verifications.c.at)

lab_calibrations = Table(
    "lab_calibrations",
    metadata,
    Column("id", String(40), primary_key=True),
    Column("rig_id", RIG_ID, nullable=False),
    Column("kind", String(20), nullable=False),
    Column("at", Float, nullable=False),  # unix s
    Column("by", String(200), nullable=False),
    Column("record_json", Text, nullable=False),  # server.lab.calibration.CalibrationRecord
    Column("passed", Integer, nullable=False),  # 1 / 0
    Column("due_at", Float, nullable=False),  # unix s
)
Index("ix_lab_calibrations_rig", lab_calibrations.c.rig_id, lab_calibrations.c.at)
