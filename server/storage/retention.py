"""Retention of full-rate raw samples: after N days, decimate a run's raw file or drop it.

Only the raw sample file (``runs/<run_id>.hfrr``) is touched; a run's cycles file, slow
channels, summary, result, conformance, events and report are kept whatever the setting.
The policy (``HFRR_RAW_RETENTION_DAYS``, ``..._ACTION`` ``decimate`` or ``drop``,
``..._FACTOR``, ``..._INTERVAL_S``) is applied by a thread of the recorder every interval, off
the event loop: for each finished run that ended more than N days ago and was not retained
yet, ``decimate`` writes every factor-th sample (by sample index since the run's first) to
a new raw file beside it (format v2, header ``decimated_by`` and the lower
``sample_rate_hz``), synced, and then the recorder's writer thread, which owns the run log,
swaps it in with an atomic ``rename`` and records it in the same step (``runs.raw_retained``,
the sizes, a ``retention`` event); ``drop`` removes the file there. A run being recorded is
never touched, nor one deleted meanwhile (the writer checks again before the swap). It is
logged. With a shared run database each rig retains only its own runs (``rig_id``): the
files are on that rig; its lab shared copy (:mod:`server.storage.replica`) follows the swap,
replaced by the decimated file, or removed when the samples are dropped.
"""

from __future__ import annotations

import contextlib
import logging
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from sqlalchemy import select

from server.config import Settings
from server.model.states import ACTIVE
from server.periodic import Periodic
from server.storage import schema
from server.storage.db import RunDatabase
from server.storage.rawfile import RawReader, RawWriter

log = logging.getLogger("hfrr.storage")

#: Suffix of a decimated raw file while it is being written (removed or renamed over).
TMP_SUFFIX = ".retain.tmp"


@dataclass(frozen=True)
class RetentionPolicy:
    """Full-rate samples are kept ``days`` after a run ends; then ``decimate`` to 1 in
    ``factor`` or ``drop``. Checked every ``interval_s``."""

    days: float
    action: Literal["decimate", "drop"] = "decimate"
    factor: int = 10
    interval_s: float = 3600.0

    @classmethod
    def from_settings(cls, settings: Settings) -> RetentionPolicy | None:
        """The raw retention the settings ask for (None: keep every sample)."""
        if settings.raw_retention_days is None:
            return None
        return cls(
            days=settings.raw_retention_days,
            action=settings.raw_retention_action,
            factor=settings.raw_retention_factor,
            interval_s=settings.raw_retention_interval_s,
        )


def due_runs(db: RunDatabase, policy: RetentionPolicy, now: float, rig_id: str = "") -> list[Any]:
    """Finished runs that ended before ``now - days`` with a raw file not yet retained (of
    ``rig_id`` only, when given)."""
    r = schema.runs
    q = (
        select(r.c.id, r.c.raw_path, r.c.raw_bytes, r.c.ended_at)
        .where(
            r.c.ended_at < now - policy.days * 86400.0,
            r.c.state.not_in(sorted(s.value for s in ACTIVE)),
            r.c.raw_path.is_not(None),
            r.c.raw_retained.is_(None),
        )
        .order_by(r.c.ended_at)
    )
    if rig_id:
        q = q.where(r.c.rig_id == rig_id)
    with db.engine.connect() as conn:
        return list(conn.execute(q).all())


def decimate_file(src: Path, dst: Path, factor: int) -> int:
    """Write every ``factor``-th sample of ``src`` (sample index since its first sample) to
    the new file ``dst`` (same columns, chunk for chunk); returns the samples written."""
    with RawReader(src) as reader:
        meta = {k: v for k, v in reader.meta.items() if k not in ("format", "version", "columns")}
        rate = float(meta.get("sample_rate_hz", 10_000.0))
        meta.update(sample_rate_hz=rate / factor, decimated_by=factor * meta.get("decimated_by", 1))
        writer = RawWriter(dst, reader.columns, meta)
        try:
            base: int | None = None
            for info, cols in reader.iter_chunks():
                if base is None:
                    base = info.first_index
                first = info.first_index - base
                keep = np.flatnonzero((np.arange(first, first + info.n_rows) % factor) == 0)
                if keep.size:
                    out = {name: a[keep] for name, a in cols.items()}
                    writer.append((first + int(keep[0])) // factor, out)
            return writer.rows
        finally:
            writer.close()


def _already_decimated(path: Path, factor: int) -> bool:
    """True when the file is already a decimated one (swapped in, then the server died
    before the database said so): it is then only recorded, not decimated again."""
    with RawReader(path) as reader:
        return int(reader.meta.get("decimated_by", 1)) >= factor


class RetentionTask:
    """A daemon thread applying ``policy`` every ``interval_s``. ``is_recording`` says
    whether a run is being recorded; ``swap(run_id, tmp_or_None, rel_path, action,
    factor)`` carries out the change on the recorder's writer thread (returns when done)."""

    def __init__(
        self,
        db: RunDatabase,
        data_dir: Path,
        policy: RetentionPolicy,
        is_recording: Callable[[str], bool],
        swap: Callable[[str, Path | None, str, int | None], None],
        rig_id: str = "",
        clock: Callable[[], float] = time.time,
    ) -> None:
        self.db, self.data_dir, self.policy, self.rig_id = db, data_dir, policy, rig_id
        self.is_recording, self.swap, self.clock = is_recording, swap, clock
        self._periodic = Periodic("hfrr-retention", self._step, policy.interval_s)

    def start(self) -> None:
        self._periodic.start()

    def stop(self, timeout_s: float = 30.0) -> None:
        self._periodic.stop(timeout_s)

    def _step(self) -> None:
        try:
            self.run_once()
        except Exception:
            log.exception("raw retention failed")

    def run_once(self) -> list[str]:
        """Apply the policy to every due run now; returns the run ids retained."""
        done = []
        for row in due_runs(self.db, self.policy, self.clock(), self.rig_id):
            if self._periodic.stopping.is_set():
                break
            if self.is_recording(row.id):
                continue
            try:
                self._retain(row)
                done.append(row.id)
            except Exception:
                log.exception("raw retention of run %s failed", row.id)
        return done

    def _retain(self, row: Any) -> None:
        path = self.data_dir / row.raw_path
        factor = self.policy.factor if self.policy.action == "decimate" else None
        tmp: Path | None = None
        if factor is not None and path.exists() and not _already_decimated(path, factor):
            tmp = path.with_name(path.name + TMP_SUFFIX)
            tmp.unlink(missing_ok=True)  # a leftover of a crash mid-way
            try:
                decimate_file(path, tmp, factor)
            except BaseException:
                with contextlib.suppress(OSError):
                    tmp.unlink()
                raise
        try:
            self.swap(row.id, tmp, row.raw_path, factor)
        finally:
            if tmp is not None and tmp.exists():  # not swapped in (run deleted meanwhile)
                with contextlib.suppress(OSError):
                    os.unlink(tmp)
