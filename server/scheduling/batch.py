"""``hfrr batch PLAN.json``: run a list of tests on the simulated rig without a server.

The plan is a JSON list of queue requests (the body of ``POST /api/queue``: a ``spec`` or a
``recipe`` with ``condition`` and labels), or ``{"tests": [...]}``. Each test runs on the
simulated rig through the same control worker and run log as the server (runs land in the
data directory's database), then its ``samples.csv`` and ``cycles.csv`` are written to
``--out`` (``--csv cycles`` writes only the cycles, ``--csv none`` neither). Progress (per
test and overall, with time left) goes to stderr.

With ``--jobs N`` > 1 the tests run in N worker processes, each test on its own simulated
rig. The run database keeps one writer: a worker records its test into a private data
directory (``data_dir/.batch/<id>``: its own SQLite file and raw file) and writes the CSVs
from there; the parent then moves the run's files (samples, slow channels, cycles) into
``data_dir/runs`` and copies the run's rows (run, per-second cycle means, events, and any
old-style cycle rows) into the run database in one transaction, and removes the
private directory. A test's run is therefore in the database completely or not at all.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import time
import uuid
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path
from typing import Any, Literal, TextIO

from pydantic import TypeAdapter

from server.config import Settings
from server.devices.sim.simulated_rig import SimulatedRig
from server.model.states import ACTIVE
from server.runs.commands import wait_answer
from server.runs.manager import RigService
from server.scheduling.plan import QueueRequest, expand
from server.spec import TestSpec

#: Which CSV files a test writes: samples and cycles, cycles only, or none.
CsvChoice = Literal["all", "cycles", "none"]
CSV_CHOICES: tuple[CsvChoice, ...] = ("all", "cycles", "none")


@dataclass
class BatchResult:
    run_id: str
    outcome: str
    reason: str | None
    wall_s: float
    simulated_s: float
    conformance: str | None
    files: list[str]
    summary: dict[str, Any] | None = None


def load_plan(path: Path) -> list[TestSpec]:
    """The TestSpecs of a plan file; raises ValueError (with the position) when invalid."""
    data: Any = json.loads(path.read_text())
    if isinstance(data, dict) and "tests" in data:
        data = data["tests"]
    if isinstance(data, dict):
        data = [data]
    reqs = TypeAdapter(list[QueueRequest]).validate_python(data)
    specs: list[TestSpec] = []
    for req in reqs:
        specs.extend(expand(req))
    return specs


def _bar(frac: float, width: int = 24) -> str:
    n = round(max(0.0, min(1.0, frac)) * width)
    return "#" * n + "-" * (width - n)


def _fmt_s(s: float) -> str:
    s = max(0.0, s)
    return f"{int(s // 3600)}:{int(s % 3600 // 60):02d}:{int(s % 60):02d}"


class Progress:
    """A one-line progress display on a terminal (or plain lines when not a terminal).

    Tests may run at the same time (``--jobs``): the overall fraction sums the simulated
    seconds of the finished tests and of every running one.
    """

    def __init__(self, total_sim_s: float, n_tests: int, out: TextIO = sys.stderr) -> None:
        self.total = total_sim_s
        self.n = n_tests
        self.out = out
        self.t0 = time.monotonic()
        self.done_s = 0.0
        self.running: dict[int, float] = {}
        self._last_line = 0.0
        self.tty = out.isatty()

    def update(self, i: int, spec: TestSpec, elapsed_s: float, force: bool = False) -> None:
        self.running[i] = elapsed_s
        now = time.monotonic()
        if not force and now - self._last_line < (0.2 if self.tty else 5.0):
            return
        self._last_line = now
        overall = (self.done_s + sum(self.running.values())) / self.total if self.total else 1.0
        wall = now - self.t0
        left = wall / overall * (1.0 - overall) if overall > 0 else float("nan")
        line = (
            f"test {i + 1}/{self.n} [{_bar(elapsed_s / spec.duration_s)}] "
            f"{elapsed_s:7.1f}/{spec.duration_s:g} s | all [{_bar(overall)}] "
            f"{100 * overall:5.1f} % | elapsed {_fmt_s(wall)} left {_fmt_s(left)}"
        )
        self.out.write(("\r" + line) if self.tty else (line + "\n"))
        self.out.flush()

    def finish_test(self, spec: TestSpec, i: int | None = None) -> None:
        if i is not None:
            self.running.pop(i, None)
        else:
            self.running.clear()
        self.done_s += spec.duration_s
        if self.tty:
            self.out.write("\n")


def run_batch(
    specs: list[TestSpec],
    *,
    settings: Settings,
    out_dir: Path,
    speed: float | None,
    progress_out: TextIO = sys.stderr,
    csv: CsvChoice = "all",
    jobs: int = 1,
) -> list[BatchResult]:
    """Run ``specs`` (one after another, or in ``jobs`` processes); one result per test,
    in plan order."""
    out_dir.mkdir(parents=True, exist_ok=True)
    progress = Progress(sum(s.duration_s for s in specs), len(specs), progress_out)
    if jobs > 1 and len(specs) > 1:
        return _run_parallel(specs, settings, out_dir, speed, progress, csv, jobs)
    from server.scheduling.conformance import run_conformance
    from server.storage.recorder import make_recorder

    recorder = make_recorder(settings, conformance=run_conformance)
    service = _service(settings, speed, recorder)
    results: list[BatchResult] = []
    try:
        for i, spec in enumerate(specs):
            results.append(
                _run_one(
                    service,
                    recorder,
                    spec,
                    lambda el, force=False, i=i, spec=spec: progress.update(i, spec, el, force),
                    settings.data_dir,
                    out_dir,
                    csv,
                )
            )
            progress.finish_test(spec, i)
    finally:
        service.shutdown()
        recorder.close()
    return results


def _service(settings: Settings, speed: float | None, recorder: Any) -> RigService:
    service = RigService(
        SimulatedRig(rig_id=settings.rig_id, speed=speed),
        lambda _msg: None,
        rig_id=settings.rig_id,
        recorder=recorder,
        bus_voltage_v=settings.bus_voltage_v,
    )
    service.start_worker()
    return service


def _run_one(
    service: RigService,
    recorder: Any,
    spec: TestSpec,
    report: Any,
    data_dir: Path,
    out_dir: Path,
    csv: CsvChoice,
) -> BatchResult:
    """One test on ``service``: run it, wait until it is stored, write its CSVs."""
    from server.storage.export import describe_run, iter_cycles_csv, iter_samples_csv

    t0 = time.monotonic()
    wait_answer(service.command("start", spec=spec, by="hfrr batch"), 30.0)
    assert service.run is not None
    run = service.run
    while service.machine.state in ACTIVE:
        report(run.elapsed_s)
        time.sleep(0.05)
    report(run.elapsed_s, True)
    wall = time.monotonic() - t0
    if service.machine.state.value == "tripped":
        wait_answer(service.command("acknowledge", by="hfrr batch"), 30.0)
    recorder.flush()
    row = _wait_row(recorder, run.run_id)
    files = []
    exports = []
    if csv == "all":
        exports.append(("samples.csv", iter_samples_csv(row, data_dir)))
    if csv in ("all", "cycles"):
        exports.append(("cycles.csv", iter_cycles_csv(recorder.db, row)))
    for name, chunks in exports:
        path = out_dir / f"{run.run_id}-{name}"
        with path.open("wb") as fh:
            for chunk in chunks:
                fh.write(chunk)
        files.append(str(path))
    info = describe_run(row)
    conf = info.conformance
    return BatchResult(
        run_id=run.run_id,
        outcome=info.outcome,
        reason=info.reason,
        wall_s=wall,
        simulated_s=run.elapsed_s,
        conformance=conf.status if conf else None,
        files=files,
        summary=info.summary.model_dump() if info.summary else None,
    )


def _wait_row(recorder: Any, run_id: str, timeout_s: float = 60.0) -> Any:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        row = recorder.db.get_run(run_id)
        if row is not None and not recorder.is_recording(run_id):
            return row  # its end (and conformance) is committed
        time.sleep(0.05)
    row = recorder.db.get_run(run_id)
    if row is None:
        raise RuntimeError(f"run {run_id} was not recorded")
    return row


# -- several worker processes ------------------------------------------------------------
_progress_queue: Any = None


def _init_worker(q: Any) -> None:
    global _progress_queue
    _progress_queue = q


def _worker_test(
    i: int,
    spec: TestSpec,
    settings: Settings,
    work_dir: Path,
    out_dir: Path,
    speed: float | None,
    csv: CsvChoice,
) -> BatchResult:
    """Run test ``i`` in this worker process, recorded into the private ``work_dir``."""
    from server.scheduling.conformance import run_conformance
    from server.storage.recorder import StorageRecorder

    recorder = StorageRecorder(
        work_dir,
        None,
        rig_id=settings.rig_id,
        min_free_mb=settings.min_free_mb,
        conformance=run_conformance,
    )
    service = _service(settings, speed, recorder)
    last = [0.0]

    def report(elapsed_s: float, force: bool = False) -> None:
        now = time.monotonic()
        if force or now - last[0] >= 0.2:
            last[0] = now
            _progress_queue.put((i, elapsed_s, force))

    try:
        return _run_one(service, recorder, spec, report, work_dir, out_dir, csv)
    finally:
        service.shutdown()
        recorder.close()


def _run_parallel(
    specs: list[TestSpec],
    settings: Settings,
    out_dir: Path,
    speed: float | None,
    progress: Progress,
    csv: CsvChoice,
    jobs: int,
) -> list[BatchResult]:
    from server.storage.db import RunDatabase, default_url

    settings.data_dir.mkdir(parents=True, exist_ok=True)
    db = RunDatabase(settings.database_url or default_url(settings.data_dir), settings.data_dir)
    batch_dir = settings.data_dir / ".batch"
    ctx = get_context("spawn")  # no fork of a process with threads (numba, the run log)
    q = ctx.Queue()
    results: dict[int, BatchResult] = {}
    work_dirs = {i: batch_dir / uuid.uuid4().hex[:12] for i in range(len(specs))}
    try:
        with ProcessPoolExecutor(
            max_workers=min(jobs, len(specs)),
            mp_context=ctx,
            initializer=_init_worker,
            initargs=(q,),
        ) as pool:
            futures: dict[Future[BatchResult], int] = {
                pool.submit(_worker_test, i, spec, settings, work_dirs[i], out_dir, speed, csv): i
                for i, spec in enumerate(specs)
            }
            pending = set(futures)
            while pending:
                _drain(q, specs, progress)
                for fut in [f for f in pending if f.done()]:
                    pending.discard(fut)
                    i = futures[fut]
                    res = fut.result()
                    _merge(db, work_dirs[i], settings.data_dir, res.run_id)
                    results[i] = res
                    progress.finish_test(specs[i], i)
                time.sleep(0.05)
            _drain(q, specs, progress)
    finally:
        db.dispose()
        shutil.rmtree(batch_dir, ignore_errors=True)
    return [results[i] for i in range(len(specs))]


def _drain(q: Any, specs: list[TestSpec], progress: Progress) -> None:
    import queue as queue_mod

    while True:
        try:
            i, elapsed_s, force = q.get_nowait()
        except queue_mod.Empty:
            return
        progress.update(i, specs[i], elapsed_s, force)


def _merge(db: Any, work_dir: Path, data_dir: Path, run_id: str) -> None:
    """Move a worker's run into the data directory: the raw file first, then every row of
    the run (tables with its id) in one transaction; then drop the private directory."""
    from sqlalchemy import insert, select

    from server.storage import schema
    from server.storage.db import RunDatabase, default_url

    src = RunDatabase(default_url(work_dir))
    try:
        row = src.get_run(run_id)
        if row is None:
            raise RuntimeError(f"run {run_id} is not in its worker's database")
        # the sample file, the slow-channel file, the cycles file
        for rel in (row.raw_path, row.slow_path, getattr(row, "cycles_path", None)):
            if rel and (work_dir / rel).exists():
                dest = data_dir / rel
                dest.parent.mkdir(parents=True, exist_ok=True)
                os.replace(work_dir / rel, dest)
        with src.engine.connect() as rconn, db.engine.begin() as wconn:
            for table in schema.metadata.sorted_tables:
                key = table.c.get("run_id")
                if table.name == schema.runs.name:
                    key = table.c.id
                if key is None:
                    continue
                cols = [c for c in table.columns if not (c.primary_key and c.autoincrement is True)]
                rows = rconn.execute(select(*cols).where(key == run_id)).mappings().all()
                for start in range(0, len(rows), 5000):
                    wconn.execute(insert(table), [dict(r) for r in rows[start : start + 5000]])
    finally:
        src.dispose()
    shutil.rmtree(work_dir, ignore_errors=True)
