"""The run log: list, detail, CSV / JSON exports and deletion of recorded runs.

Reads need the viewer token, deletion the operator token. Handlers are plain ``def``: the
database and file work runs in the threadpool, never on the event loop. CSV exports stream
(constant memory, any run length) and may be taken while the run is still going.
"""

from __future__ import annotations

import concurrent.futures
import math
from collections.abc import Callable
from datetime import UTC, date, datetime, timedelta
from typing import Annotated, Any

from fastapi import APIRouter, Depends, HTTPException, Query, status
from fastapi.responses import StreamingResponse
from fastapi.types import DecoratedCallable
from sqlalchemy.engine import Row

from server.api.deps import RunLogDep, ServiceDep, Viewer, Who
from server.model.errors import Unanswered
from server.model.runlog import CycleColumns, Deleted, RunDescription, RunDetail, RunList
from server.model.states import ACTIVE, RunState
from server.storage.db import RunFilter
from server.storage.export import (
    SampleWindow,
    cycles_columns,
    describe_run,
    describe_run_detail,
    iter_cycles_csv,
    iter_samples_csv,
    iter_slow_csv,
    slow_columns_json,
)
from server.storage.recorder import RunInProgress, StorageRecorder, UnknownRun

#: (starlette renamed the constant; the number is what clients see)
HTTP_422 = 422
#: A CSV download, declared with its media type in OpenAPI.
CSV_RESPONSE: dict[int | str, dict[str, Any]] = {
    200: {"content": {"text/csv": {"schema": {"type": "string"}}}, "description": "CSV file"}
}

router = APIRouter(prefix="/api/runs", tags=["runs"])


def sample_window(
    decimate: Annotated[int, Query(ge=1, le=10_000_000, description="keep every N-th sample")] = 1,
    start_s: Annotated[
        float | None,
        Query(ge=-1e7, le=1e7, description="from t_s (inclusive; heating is < 0), s"),
    ] = None,
    end_s: Annotated[
        float | None, Query(ge=-1e7, le=1e7, description="to t_s (exclusive), s")
    ] = None,
) -> SampleWindow:
    """The samples window of the CSV and Parquet downloads (422 when it is empty)."""
    if start_s is not None and end_s is not None and end_s <= start_s:
        raise HTTPException(HTTP_422, "end_s must be greater than start_s")
    return SampleWindow(decimate, start_s, end_s)


SampleWindowDep = Annotated[SampleWindow, Depends(sample_window)]
#: The plots' columnar JSON: at most this many points (every k-th kept, ``stride`` = k).
MaxPoints = Annotated[
    int | None, Query(ge=2, le=1_000_000, description="at most this many points (every k-th)")
]


def csv_download(path: str, summary: str) -> Callable[[DecoratedCallable], DecoratedCallable]:
    """A GET route that streams a CSV file, declared with its media type in OpenAPI."""
    return router.get(
        path, summary=summary, response_class=StreamingResponse, responses=CSV_RESPONSE
    )


def _parse_when(text: str | None, name: str, *, end: bool) -> float | None:
    """ISO date (whole day, UTC), ISO datetime (naive = UTC) or unix seconds -> unix s.
    For ``until`` a date means "through the end of that day"."""
    if text is None:
        return None
    try:
        seconds = float(text)
    except ValueError:
        seconds = math.nan
    if math.isfinite(seconds):
        return seconds
    try:
        if len(text) == 10:
            d = date.fromisoformat(text)
            dt = datetime(d.year, d.month, d.day, tzinfo=UTC)
            if end:
                dt += timedelta(days=1)
        else:
            dt = datetime.fromisoformat(text.replace("Z", "+00:00"))
            if dt.tzinfo is None:
                dt = dt.replace(tzinfo=UTC)
    except ValueError:
        raise HTTPException(
            HTTP_422,
            f"{name}: expected an ISO date (2024-05-31), datetime or unix seconds, got {text!r}",
        ) from None
    return dt.timestamp()


def _row(rec: StorageRecorder, run_id: str) -> Row[Any]:
    row = rec.db.get_run(run_id)
    if row is None and rec.is_recording(run_id):
        # started a moment ago: its row is queued to the writer; wait for it
        try:
            rec.flush(10.0)
        except concurrent.futures.TimeoutError as exc:
            raise HTTPException(
                status.HTTP_503_SERVICE_UNAVAILABLE, "the run log writer did not answer"
            ) from exc
        row = rec.db.get_run(run_id)
    if row is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no run {run_id!r}")
    return row


def _live_size(rec: StorageRecorder, info: RunDescription) -> None:
    info.live = rec.is_recording(info.run_id)
    if info.live:
        paths = (
            rec.raw_path(info.run_id),
            rec.slow_path(info.run_id),
            rec.cycles_path(info.run_id),
        )
        info.size_bytes = sum(p.stat().st_size for p in paths if p.exists())


@router.get("", summary="Recorded runs, newest first (paging and filters)")
def list_runs(
    rec: RunLogDep,
    _: Viewer,
    limit: Annotated[int, Query(ge=1, le=1000, description="page size")] = 50,
    offset: Annotated[int, Query(ge=0, le=2**62, description="runs to skip")] = 0,
    outcome: Annotated[RunState | None, Query(description="how the run ended")] = None,
    since: Annotated[
        str | None, Query(description="started at or after (ISO date/datetime, UTC, or unix s)")
    ] = None,
    until: Annotated[
        str | None, Query(description="started before (same forms; a date includes that day)")
    ] = None,
    operator: Annotated[str | None, Query(max_length=100)] = None,
    sample: Annotated[str | None, Query(max_length=200, description="sample label")] = None,
    rig: Annotated[str | None, Query(max_length=40, description="rig id")] = None,
) -> RunList:
    flt = RunFilter(
        outcome=outcome.value if outcome else None,
        since=_parse_when(since, "since", end=False),
        until=_parse_when(until, "until", end=True),
        operator=operator,
        sample=sample,
        rig=rig,
    )
    total, rows = rec.db.list_runs(flt, limit, offset)
    runs = [describe_run(row) for row in rows]
    for info in runs:
        _live_size(rec, info)
    return RunList(total=total, limit=limit, offset=offset, runs=runs)


@router.get("/{run_id}", summary="One run: spec, summary, events, size on disk")
def get_run(run_id: str, rec: RunLogDep, _: Viewer) -> RunDetail:
    info = describe_run_detail(_row(rec, run_id))
    _live_size(rec, info)
    info.events = rec.db.events(run_id)
    info.cycles = rec.db.cycle_count(run_id)
    return info


def _csv_response(body: Any, filename: str) -> StreamingResponse:
    return StreamingResponse(
        body,
        media_type="text/csv; charset=utf-8; header=present",
        headers={"Content-Disposition": f'attachment; filename="{filename}"'},
    )


@csv_download("/{run_id}/cycles.csv", "Per-cycle metrics as CSV")
def cycles_csv(run_id: str, rec: RunLogDep, _: Viewer) -> StreamingResponse:
    row = _row(rec, run_id)
    body = iter_cycles_csv(rec.db, row, live=rec.is_recording(run_id))
    return _csv_response(body, f"{run_id}-cycles.csv")


@router.get("/{run_id}/cycles", summary="Per-cycle metrics, columnar JSON (for plots)")
def cycles_json(
    run_id: str, rec: RunLogDep, _: Viewer, max_points: MaxPoints = None
) -> CycleColumns:
    _row(rec, run_id)
    return cycles_columns(rec.db, run_id, max_points)


@csv_download("/{run_id}/samples.csv", "Raw 10 kHz samples as CSV (streamed)")
def samples_csv(run_id: str, rec: RunLogDep, _: Viewer, win: SampleWindowDep) -> StreamingResponse:
    row = _row(rec, run_id)
    body = iter_samples_csv(row, rec.files.base(row), win, live=rec.is_recording(run_id))
    return _csv_response(body, f"{run_id}-samples{win.suffix}.csv")


@csv_download(
    "/{run_id}/slow.csv", "Slow channels (bath and air temperature, RH, heater duty; 10 Hz) as CSV"
)
def slow_csv(run_id: str, rec: RunLogDep, _: Viewer) -> StreamingResponse:
    row = _row(rec, run_id)
    body = iter_slow_csv(row, rec.files.base(row), live=rec.is_recording(run_id))
    return _csv_response(body, f"{run_id}-slow.csv")


@router.get("/{run_id}/slow", summary="Slow channels, columnar JSON (for plots)")
def slow_json(run_id: str, rec: RunLogDep, _: Viewer, max_points: MaxPoints = None) -> CycleColumns:
    row = _row(rec, run_id)
    return slow_columns_json(row, rec.files.base(row), max_points)


@router.delete("/{run_id}", summary="Delete a run and its data (operator; 409 while running)")
def delete_run(run_id: str, rec: RunLogDep, svc: ServiceDep, who: Who) -> Deleted:
    current = svc.run
    if current is not None and current.run_id == run_id and svc.machine.state in ACTIVE:
        raise HTTPException(status.HTTP_409_CONFLICT, f"run {run_id} is in progress")
    try:
        result, event = rec.delete(run_id, who)
    except RunInProgress as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, str(exc)) from exc
    except UnknownRun:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no run {run_id!r}") from None
    except Unanswered as exc:
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, str(exc)) from exc
    svc.note(event)
    return result
