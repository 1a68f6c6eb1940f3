"""Recovery at startup: runs the log still shows as active (the server died during them)
are marked ``interrupted``, with what reached the disk."""

from __future__ import annotations

import logging
import math
from pathlib import Path

from server.model.events import StateChange
from server.model.record import RunRecord
from server.model.states import ACTIVE, RunState, recovered
from server.model.summary import RunSummary
from server.spec import TestSpec
from server.storage.cyclefile import batch_of, second_means
from server.storage.db import RunDatabase
from server.storage.rawfile import RawFormatError, RawReader
from server.storage.slow import fill_summary

log = logging.getLogger("hfrr.storage")


def _raw_extent(path: Path | None) -> tuple[int, int, float, float | None, str | None]:
    """(samples, size, elapsed_s, mtime, torn reason) of a raw file as it is on disk."""
    samples, size, elapsed, mtime = 0, 0, 0.0, None
    torn: str | None = None
    if path is not None and path.exists():
        st = path.stat()
        size, mtime = st.st_size, st.st_mtime
        try:
            with RawReader(path) as reader:
                chunks = [info for info, _ in reader.iter_chunks()]
                samples = sum(c.n_rows for c in chunks)
                if chunks:
                    elapsed = chunks[-1].t_last_s - chunks[0].t_first_s
                torn = reader.torn_reason
        except RawFormatError as exc:
            torn = str(exc)
    return samples, size, elapsed, mtime, torn


def _last_time(path: Path | None) -> float:
    """Rig time of the last sample in the good chunks of a raw file, s."""
    assert path is not None
    with RawReader(path) as reader:
        last = [info for info, _ in reader.iter_chunks()]
    return last[-1].t_last_s if last else math.nan


def recover_interrupted(db: RunDatabase, data_dir: Path, rig_id: str = "") -> list[str]:
    """Mark runs left ``starting`` / ``running`` (the server died) as ``interrupted``, with
    their samples, size and summary from what reached the disk. Returns their ids. With
    ``rig_id`` only that rig's runs: in a shared database another rig's active runs are
    its own (their files are on its disk, and it may be recording them now)."""
    out = []
    for row in db.runs_in_states(sorted(ACTIVE)):
        if rig_id and row.rig_id != rig_id:
            continue
        old = RunState(row.state)
        path = data_dir / row.raw_path if row.raw_path else None
        samples, size, elapsed, mtime, torn = _raw_extent(path)
        t_motion = row.t_motion_s
        if t_motion is not None and samples:
            elapsed = max(0.0, _last_time(path) - t_motion)
        slow = data_dir / row.slow_path if row.slow_path else None
        slow_size = slow.stat().st_size if slow is not None and slow.exists() else 0
        cyc = db.cycles_file(row.id)
        cols = db.cycle_arrays(row.id)
        cycles = batch_of(cols)
        try:
            rec = RunRecord(
                run_id=row.id,
                spec=TestSpec.model_validate_json(row.spec_json),
                started_at=row.started_at,
                samples=samples,
                elapsed_s=elapsed,
            )
            rec.add_cycles(cycles)
            summary = rec.summarise()
        except Exception:
            log.exception("summary of interrupted run %s", row.id)
            summary = RunSummary(samples=samples, cycles=len(cycles), elapsed_s=elapsed)
        summary.recovered = True
        fill_summary(summary, slow, t_motion)
        # a run whose storage failed keeps that cause, not "the server died"
        new = RunState.FAILED if row.storage_error else recovered(old)
        ev = StateChange(
            previous=old,
            state=new,
            reason="storage_error" if row.storage_error else "server_died",
            values={"samples": samples, "torn_tail": torn},
            by="run log recovery",
            run_id=row.id,
        )
        with db.engine.begin() as conn:
            db.update_run(
                conn,
                row.id,
                {
                    "state": new.value,
                    "reason": ev.reason,
                    "ended_at": max(mtime or row.started_at, row.started_at),
                    "samples": samples,
                    "raw_bytes": size,
                    "slow_bytes": slow_size,
                    "cycles_bytes": cyc.stat().st_size if cyc is not None else 0,
                    "elapsed_s": elapsed if math.isfinite(elapsed) else 0.0,
                    "summary_json": summary.model_dump_json(),
                },
            )
            db.insert_events(conn, [(row.id, ev)])
            if cyc is not None:
                db.insert_cycle_seconds(conn, second_means(cols, row.id))
        del cycles, cols
        log.warning(
            "run %s was %s when the server stopped: marked interrupted (%d samples kept)",
            row.id,
            row.state,
            samples,
        )
        out.append(row.id)
    return out
