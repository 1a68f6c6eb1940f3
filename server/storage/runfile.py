"""A run being recorded, on the writer thread: its snapshot, raw file and pending blocks."""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from server import __version__
from server.devices.rig import SAMPLE_COLUMNS, SLOW_COLUMNS, SampleBlock
from server.model.cycles import CycleBatch
from server.model.record import RunRecord
from server.model.states import RunState
from server.model.summary import RunSummary
from server.model.values import Values
from server.spec import TestSpec
from server.storage.budget import SAMPLE_RATE_HZ
from server.storage.cyclefile import cycle_columns, file_columns
from server.storage.db import dumps
from server.storage.rawfile import RawColumn, RawWriter, sample_column, unit_of
from server.storage.schema import RunColumns

#: Nominal rate of the slow channels, Hz (docs/storage.md).
SLOW_RATE_HZ = 10.0


#: Fast columns added after the first format; stored (and exported) after every older
#: column, so the existing columns keep their order in the raw file and the samples CSV.
LATE_COLUMNS = ("contact_potential_v",)


def stored_columns(block: SampleBlock) -> list[RawColumn]:
    """Columns of a run's raw file, from its first block: every SAMPLE_COLUMNS column and
    each 1-D extra column (the simulated rig's ``true_position_m``), each stored as
    :func:`server.storage.rawfile.sample_column` says; the LATE_COLUMNS
    (``contact_potential_v``) last."""
    cols = [sample_column(c) for c in SAMPLE_COLUMNS if c not in LATE_COLUMNS]
    for name in sorted(block.extra):
        if np.shape(block.extra[name]) == (block.n,):
            cols.append(sample_column(name))
    cols += [sample_column(c) for c in SAMPLE_COLUMNS if c in LATE_COLUMNS]
    return cols


def slow_columns() -> list[RawColumn]:
    """Columns of a run's slow-channel file: SLOW_COLUMNS, ``t_s`` float64 (the fast
    samples' clock), the rest float32 (sensor resolution is far coarser than 6e-8)."""
    return [RawColumn(c, "<f8" if c == "t_s" else "<f4", unit_of(c)) for c in SLOW_COLUMNS]


def motion_time(run: RunRecord) -> float | None:
    """The rig time of the run's motion start (s), or None while it has not started: the
    record's ``t_motion_s`` when it has one, else ``t_start_s`` (the worker's run origin,
    set when the coil drive starts)."""
    t = getattr(run, "t_motion_s", run.t_start_s)
    return float(t) if t is not None and math.isfinite(t) else None


@dataclass
class RunSnap:
    """What the writer needs of a RunRecord, copied on the worker's thread."""

    run_id: str
    spec: TestSpec
    started_at: float
    by: str | None
    state: RunState
    ended_at: float | None
    reason: str | None
    values: Values
    summary: RunSummary
    samples: int
    elapsed_s: float
    t_motion_s: float | None = None

    @classmethod
    def of(cls, run: RunRecord) -> RunSnap:
        return cls(
            run.run_id,
            run.spec,
            run.started_at,
            run.by,
            run.state,
            run.ended_at,
            run.reason,
            dict(run.values),
            run.summary.model_copy() if run.summary else RunSummary(),
            run.samples,
            run.elapsed_s,
            motion_time(run),
        )


@dataclass
class OpenRun:
    """A run being recorded (writer thread only): its raw sample file, once the rig sends
    slow rows its slow-channel file (``slow_path``), and once cycles come its cycles file
    (``cycles_path``), written and synced together."""

    snap: RunSnap
    path: Path
    state: RunState
    rig_id: str
    slow_path: Path | None = None
    raw: RawWriter | None = None
    slow: RawWriter | None = None
    cycles_path: Path | None = None
    cyc: RawWriter | None = None
    pending_cycles: list[CycleBatch] = field(default_factory=list)
    pending: list[SampleBlock] = field(default_factory=list)
    pending_rows: int = 0
    pending_since: float = 0.0
    dirty: bool = False
    failed: str | None = None
    dropped: int = 0
    t_first: float | None = None
    t_last: float | None = None
    t_motion: float | None = None

    @property
    def rows(self) -> int:
        return self.raw.rows if self.raw else 0

    @property
    def size(self) -> int:
        return self.raw.size if self.raw else 0

    @property
    def slow_size(self) -> int:
        return self.slow.size if self.slow else 0

    @property
    def elapsed_s(self) -> float:
        """Rig time from motion start (else the first sample) to the last sample, s; 0
        while the run is still heating."""
        if self.t_last is None or self.t_first is None:
            return 0.0
        t0 = self.t_motion if self.t_motion is not None else self.t_first
        return max(0.0, self.t_last - t0)

    def add(self, block: SampleBlock) -> None:
        if not self.pending:
            self.pending_since = time.monotonic()
        self.pending.append(block)
        self.pending_rows += block.n

    def write_chunk(self) -> str | None:
        """Append the pending blocks to the raw file as one chunk (their slow rows to the
        slow file); returns an error message (the files then count as failed and later
        samples are dropped) or None."""
        blocks, self.pending, self.pending_rows = self.pending, [], 0
        if not blocks or self.failed is not None:
            self.dropped += sum(b.n for b in blocks)
            return None
        try:
            if any(b.n for b in blocks):
                if self.raw is None:
                    self.raw = RawWriter(self.path, stored_columns(blocks[0]), self._header())
                arrays = {c.name: _column(blocks, c.name) for c in self.raw.columns}
                self.raw.append(blocks[0].first_index, arrays)
                self.dirty = True
                t = arrays["t_s"]
                if self.t_first is None:
                    self.t_first = float(t[0])
                self.t_last = float(t[-1])
            self._write_slow(blocks)
        except OSError as exc:
            self.dropped += sum(b.n for b in blocks)
            return self.fail(f"raw sample file {self.path.name}: {exc}")
        return None

    def _write_slow(self, blocks: list[SampleBlock]) -> None:
        slow = [b.slow for b in blocks if b.slow and len(b.slow.get("t_s", ())) > 0]
        if not slow or self.slow_path is None:
            return
        if self.slow is None:
            header = {**self._header(), "sample_rate_hz": SLOW_RATE_HZ, "stream": "slow"}
            self.slow = RawWriter(self.slow_path, slow_columns(), header)
        arrays = {c.name: _slow_column(slow, c.name) for c in self.slow.columns}
        self.slow.append(self.slow.rows, arrays)
        self.dirty = True

    @property
    def writers(self) -> list[RawWriter]:
        """The run's open files (samples, slow channels, cycles)."""
        return [w for w in (self.raw, self.slow, self.cyc) if w is not None]

    def write_cycles(self) -> str | None:
        """Append the pending cycles to the cycles file as one chunk; an error message or
        None (the run's files then count as failed, as for the samples)."""
        batches, self.pending_cycles = self.pending_cycles, []
        if not batches or self.failed is not None or self.cycles_path is None:
            return None
        cols = file_columns(CycleBatch.concat(batches))
        try:
            if self.cyc is None:
                header = {**self._header(), "stream": "cycles"}
                self.cyc = RawWriter(self.cycles_path, cycle_columns(), header)
            self.cyc.append(int(cols["idx"][0]), cols)
            self.dirty = True
        except OSError as exc:
            return self.fail(f"cycles file {self.cycles_path.name}: {exc}")
        return None

    def sync(self) -> str | None:
        """Write out what is pending and fsync the files if they have unsynced data;
        returns an error message or None."""
        if self.pending:
            error = self.write_chunk()
            if error:
                return error
        error = self.write_cycles()
        if error:
            return error
        if not (self.dirty and self.failed is None):
            return None
        self.dirty = False
        return self._each_writer(RawWriter.sync, "fsync")

    def close(self) -> str | None:
        """Write what is pending and close the files; returns an error message or None."""
        error = self.write_chunk() if self.pending else None
        error = self.write_cycles() or error
        if self.failed is None:
            return self._each_writer(RawWriter.close, "close") or error
        return error

    def _each_writer(self, op: Callable[[RawWriter], None], what: str) -> str | None:
        """``op`` on every open file; the error message of the first that fails (the run's
        files then count as failed), or None."""
        try:
            for w in self.writers:
                op(w)
        except OSError as exc:
            return self.fail(f"raw sample file {self.path.name}: {what}: {exc}")
        return None

    def fail(self, message: str) -> str:
        self.failed = message
        for w in self.writers:
            with contextlib.suppress(OSError):
                w.close()
        return message

    def _header(self) -> dict[str, str | float]:
        return {
            "run_id": self.snap.run_id,
            "rig_id": self.rig_id,
            "sample_rate_hz": SAMPLE_RATE_HZ,
            "software_version": __version__,
            "created_at": time.time(),
        }


def spec_columns(spec: TestSpec) -> RunColumns:
    """The run row's columns that come from its spec (and this software's version)."""
    return {
        "spec_json": spec.model_dump_json(),
        "recipe": spec.recipe,
        "controller": spec.controller.value,
        "gains_json": dumps(spec.gains),
        "operator": spec.operator,
        "sample_label": spec.sample_label,
        "specimen_label": spec.specimen_label,
        "software_version": __version__,
    }


def _slow_column(rows: list[dict[str, np.ndarray]], name: str) -> np.ndarray:
    parts = []
    for r in rows:
        a = r.get(name)
        parts.append(a if a is not None else np.full(len(r["t_s"]), np.nan))
    return parts[0] if len(parts) == 1 else np.concatenate(parts)


def _column(blocks: list[SampleBlock], name: str) -> np.ndarray:
    parts = []
    for b in blocks:
        a = b.columns.get(name)
        if a is None:
            a = b.extra.get(name)
        parts.append(a if a is not None else np.full(b.n, np.nan))
    return parts[0] if len(parts) == 1 else np.concatenate(parts)
