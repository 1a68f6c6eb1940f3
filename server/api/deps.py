"""Request dependencies: the app's parts, typed, and the caller's role and name."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated

import anyio.to_thread
from fastapi import Depends, HTTPException, Request, status

from server.auth import COOKIE_NAME, Authenticator, Principal, Role
from server.config import Settings
from server.hub import Hub
from server.runs.manager import RigService
from server.scheduling.queue import Queue
from server.spec import TestSpec
from server.storage.recorder import StorageRecorder


@dataclass
class AppState:
    """What the routes share; built by the app's lifespan. ``runlog`` is None when the
    server was composed without the run database (tests of the worker alone)."""

    settings: Settings
    auth: Authenticator
    hub: Hub
    service: RigService
    queue: Queue
    runlog: StorageRecorder | None


# Every dependency here is ``async``: FastAPI runs a plain ``def`` dependency in the thread
# pool, one round trip through a busy event loop each; on the abort path with hundreds of
# viewers those hops cost more than the work. The one blocking lookup (the user database) is
# a single explicit hop in :func:`get_principal`.


async def get_state(request: Request) -> AppState:
    state: AppState = request.app.state.hfrr
    return state


StateDep = Annotated[AppState, Depends(get_state)]


async def get_service(st: StateDep) -> RigService:
    return st.service


async def get_queue(st: StateDep) -> Queue:
    return st.queue


async def get_runlog(st: StateDep) -> StorageRecorder:
    if st.runlog is None:
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, "no run log on this server")
    return st.runlog


def bearer(header: str | None) -> str | None:
    if header and header.lower().startswith("bearer "):
        return header[7:].strip()
    return None


def principal_of(auth: Authenticator, authorization: str | None, cookie: str | None) -> Principal:
    token = bearer(authorization)
    if token is not None:
        return auth.from_token(token)
    return auth.from_cookie(cookie)


async def get_principal(request: Request, st: StateDep) -> Principal:
    if not st.auth.enabled:
        return st.auth.from_token(None)
    return await anyio.to_thread.run_sync(
        principal_of,
        st.auth,
        request.headers.get("authorization"),
        request.cookies.get(COOKIE_NAME),
    )


def _require(p: Principal, role: Role) -> Principal:
    if p.role < Role.VIEWER:
        who = "a viewer or operator" if role is Role.VIEWER else "an operator"
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED,
            f"{who} token is needed",
            headers={"WWW-Authenticate": "Bearer"},
        )
    if p.role < role:
        raise HTTPException(status.HTTP_403_FORBIDDEN, "this needs the operator token")
    return p


async def require_viewer(p: Annotated[Principal, Depends(get_principal)]) -> Principal:
    return _require(p, Role.VIEWER)


async def require_operator(p: Annotated[Principal, Depends(get_principal)]) -> Principal:
    return _require(p, Role.OPERATOR)


async def operator_name(
    request: Request, p: Annotated[Principal, Depends(require_operator)]
) -> str:
    """Who is asking, for the audit log: the user's name and the peer's address (a
    forwarded address only when it came from a configured trusted proxy)."""
    host = request.client.host if request.client else "?"
    return f"{p.label}@{host}"


def signed(spec: TestSpec, p: Principal) -> TestSpec:
    """``spec`` with the logged-in user's name as its operator when it names none (with
    access control off there is no name to give)."""
    if spec.operator or p.user is None:
        return spec
    return spec.model_copy(update={"operator": p.label})


ServiceDep = Annotated[RigService, Depends(get_service)]
QueueDep = Annotated[Queue, Depends(get_queue)]
RunLogDep = Annotated[StorageRecorder, Depends(get_runlog)]
Viewer = Annotated[Principal, Depends(require_viewer)]
Operator = Annotated[Principal, Depends(require_operator)]
#: The operator's name (``user@address``); depending on it requires the operator token.
Who = Annotated[str, Depends(operator_name)]
