"""Request dependencies: the app state and the caller's role."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Any

from fastapi import Depends, HTTPException, Request, status

from server.auth import COOKIE_NAME, Authenticator, Principal, Role
from server.config import Settings
from server.hub import Hub
from server.runs.manager import RigService


@dataclass
class AppState:
    """What the routes share; built by the app's lifespan."""

    settings: Settings
    auth: Authenticator
    hub: Hub
    service: RigService
    extras: dict[str, Any]


def get_state(request: Request) -> AppState:
    state: AppState = request.app.state.hfrr
    return state


def bearer(header: str | None) -> str | None:
    if header and header.lower().startswith("bearer "):
        return header[7:].strip()
    return None


def principal_of(auth: Authenticator, authorization: str | None, cookie: str | None) -> Principal:
    token = bearer(authorization)
    if token is not None:
        return auth.from_token(token)
    return auth.from_cookie(cookie)


def get_principal(request: Request, st: Annotated[AppState, Depends(get_state)]) -> Principal:
    return principal_of(
        st.auth, request.headers.get("authorization"), request.cookies.get(COOKIE_NAME)
    )


def require_viewer(p: Annotated[Principal, Depends(get_principal)]) -> Principal:
    if p.role < Role.VIEWER:
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED,
            "a viewer or operator token is needed",
            headers={"WWW-Authenticate": "Bearer"},
        )
    return p


def require_operator(p: Annotated[Principal, Depends(get_principal)]) -> Principal:
    if p.role < Role.VIEWER:
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED,
            "an operator token is needed",
            headers={"WWW-Authenticate": "Bearer"},
        )
    if p.role < Role.OPERATOR:
        raise HTTPException(status.HTTP_403_FORBIDDEN, "this needs the operator token")
    return p


StateDep = Annotated[AppState, Depends(get_state)]
Viewer = Annotated[Principal, Depends(require_viewer)]
Operator = Annotated[Principal, Depends(require_operator)]
