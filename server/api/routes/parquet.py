"""Parquet downloads of a run: ``samples.parquet`` and ``cycles.parquet`` (viewer token).

The same options as the CSVs (``decimate``, ``start_s``, ``end_s`` for the samples), streamed
one row group at a time (:mod:`server.storage.parquet`). Handlers are plain ``def``: the file
and database work runs in the threadpool.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

from fastapi import APIRouter
from fastapi.responses import StreamingResponse
from fastapi.types import DecoratedCallable

from server.api.deps import RunLogDep, Viewer
from server.api.routes.runs import SampleWindowDep, _row

router = APIRouter(prefix="/api/runs", tags=["runs"])
MEDIA_TYPE = "application/vnd.apache.parquet"
#: A Parquet download, declared with its media type in OpenAPI.
PARQUET_RESPONSE: dict[int | str, dict[str, Any]] = {
    200: {
        "content": {MEDIA_TYPE: {"schema": {"type": "string", "format": "binary"}}},
        "description": "Parquet file",
    }
}


def parquet_download(path: str, summary: str) -> Callable[[DecoratedCallable], DecoratedCallable]:
    """A GET route that streams a Parquet file, declared with its media type in OpenAPI."""
    return router.get(
        path, summary=summary, response_class=StreamingResponse, responses=PARQUET_RESPONSE
    )


def _response(body: Iterator[bytes], filename: str) -> StreamingResponse:
    return StreamingResponse(
        body,
        media_type=MEDIA_TYPE,
        headers={"Content-Disposition": f'attachment; filename="{filename}"'},
    )


@parquet_download("/{run_id}/samples.parquet", "Raw 10 kHz samples as Parquet (streamed)")
def samples_parquet(
    run_id: str, rec: RunLogDep, _: Viewer, win: SampleWindowDep
) -> StreamingResponse:
    row = _row(rec, run_id)
    from server.storage.parquet import iter_samples_parquet  # pyarrow: on first use only

    body = iter_samples_parquet(row, rec.files.base(row), win, live=rec.is_recording(run_id))
    return _response(body, f"{run_id}-samples{win.suffix}.parquet")


@parquet_download("/{run_id}/cycles.parquet", "Per-cycle metrics as Parquet")
def cycles_parquet(run_id: str, rec: RunLogDep, _: Viewer) -> StreamingResponse:
    row = _row(rec, run_id)
    from server.storage.parquet import iter_cycles_parquet

    body = iter_cycles_parquet(rec.db, row, live=rec.is_recording(run_id))
    return _response(body, f"{run_id}-cycles.parquet")
