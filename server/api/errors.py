"""Error responses that are always small and always serialisable.

FastAPI's default 422 echoes each error's whole ``input``: a 60 MB body comes back as a 60 MB
answer, and an input holding NaN, Infinity or a lone surrogate cannot be written as JSON at
all, so the 422 itself fails with a 500. Here every error keeps its ``type``, ``loc`` and
``msg`` and at most a short, printable excerpt of the input.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, NotRequired, TypedDict

from fastapi import FastAPI, Request
from fastapi.exception_handlers import http_exception_handler
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from starlette.exceptions import HTTPException as StarletteHTTPException

from server.api.login_page import login_page, wants_page

#: Characters of an offending input echoed back in a 422, at most.
EXCERPT_CHARS = 80


def excerpt(value: object, limit: int = EXCERPT_CHARS) -> str | float | int | bool | None:
    """A JSON-safe, short stand-in for ``value``: finite numbers and short text as they are,
    everything else as a clipped ``repr`` with unpaired surrogates escaped."""
    if value is None or (isinstance(value, bool | int) and abs(int(value)) < 2**53):
        return value
    if isinstance(value, float) and math.isfinite(value):
        return value
    text = value if isinstance(value, str) else repr(value)
    text = text.encode("utf-8", "backslashreplace").decode("utf-8")
    return text if len(text) <= limit else text[: limit - 1] + "…"


def _loc(parts: Sequence[Any]) -> list[str | int]:
    return [p if isinstance(p, int) else str(excerpt(p, 40)) for p in parts]


class ErrorItem(TypedDict):
    """One validation error as the API reports it."""

    type: str
    loc: list[str | int]
    msg: str
    input: NotRequired[str | float | int | bool | None]


def safe_errors(errors: Sequence[Any]) -> list[ErrorItem]:
    """Pydantic error dicts reduced to ``type``, ``loc``, ``msg`` and an input excerpt."""
    out: list[ErrorItem] = []
    for err in errors:
        item: ErrorItem = {
            "type": str(err.get("type", "value_error")),
            "loc": _loc(err.get("loc", ())),
            "msg": str(excerpt(err.get("msg", ""), 200)),
        }
        if "input" in err and not isinstance(err["input"], dict | list):
            item["input"] = excerpt(err["input"])
        out.append(item)
    return out


async def validation_error(request: Request, exc: Exception) -> JSONResponse:
    """The 422 for a request that failed validation, small and serialisable."""
    errors = exc.errors() if isinstance(exc, RequestValidationError) else []
    return JSONResponse({"detail": safe_errors(errors)}, status_code=422)


def _as_items(detail: Any) -> list[ErrorItem]:
    """A route's own 422 detail (text, or a list of partial errors) as validation errors."""
    raw = detail if isinstance(detail, list) else [{"msg": str(detail)}]
    return safe_errors([d if isinstance(d, dict) else {"msg": str(d)} for d in raw])


async def http_error(request: Request, exc: Exception) -> Response:
    """HTTP errors as FastAPI answers them, except that a route's 422 has the same shape as
    a validation 422 (``detail`` a list of ``type``/``loc``/``msg``), as the schema says,
    and a browser's 401 is the login page (:mod:`server.api.login_page`)."""
    if isinstance(exc, StarletteHTTPException) and exc.status_code == 422:
        return JSONResponse({"detail": _as_items(exc.detail)}, status_code=422, headers=exc.headers)
    assert isinstance(exc, StarletteHTTPException)
    if exc.status_code == 401 and wants_page(request):  # a person, not a client: a page
        return login_page(request, exc.headers)
    return await http_exception_handler(request, exc)


def install(app: FastAPI) -> None:
    """Register the handlers on ``app``."""
    app.add_exception_handler(RequestValidationError, validation_error)
    app.add_exception_handler(StarletteHTTPException, http_error)
