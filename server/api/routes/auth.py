"""Log in with a token (cookie for browsers), log out, who am I."""

from __future__ import annotations

from typing import Annotated, cast

from fastapi import APIRouter, Depends, HTTPException, Query, Request, Response, status
from fastapi.responses import RedirectResponse
from pydantic import BaseModel, Field

from server.api.deps import StateDep, get_principal
from server.auth import COOKIE_MAX_AGE_S, COOKIE_NAME, Principal, Role
from server.model.rig import RoleAnswer, RoleName, WhoAmI

router = APIRouter(tags=["auth"])


class Login(BaseModel):
    token: str = Field(min_length=1, max_length=200)


def _set_cookie(resp: Response, st: StateDep, p: Principal) -> None:
    if not st.auth.enabled:
        return
    resp.set_cookie(
        COOKIE_NAME,
        st.auth.open_session(p),
        max_age=COOKIE_MAX_AGE_S,
        httponly=True,
        samesite="strict",
        secure=False,
        path="/",
    )


@router.post(
    "/api/login",
    summary="Exchange a token for an HttpOnly session cookie",
    responses={401: {"description": "unknown or revoked token"}},
)
def login(body: Login, st: StateDep, response: Response) -> RoleAnswer:
    p = st.auth.from_token(body.token)
    if p.role is Role.NONE:
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, "unknown token")
    _set_cookie(response, st, p)
    return RoleAnswer(role=_role_name(p.role))


def _role_name(role: Role) -> RoleName:
    return cast(RoleName, role.name.lower())


@router.get(
    "/login",
    summary="Open the printed URL: sets the cookie and goes to the dashboard",
    response_class=RedirectResponse,
    status_code=status.HTTP_303_SEE_OTHER,
    responses={
        303: {"description": "to the dashboard, with the session cookie set"},
        401: {"description": "unknown or revoked token"},
    },
)
def login_link(st: StateDep, token: Annotated[str, Query(max_length=200)]) -> Response:
    p = st.auth.from_token(token)
    if p.role is Role.NONE:
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, "unknown token")
    resp = RedirectResponse("/", status_code=status.HTTP_303_SEE_OTHER)
    _set_cookie(resp, st, p)
    return resp


@router.post("/api/logout", summary="End the session (on the server) and forget its cookie")
def logout(request: Request, st: StateDep, response: Response) -> RoleAnswer:
    st.auth.end_session(request.cookies.get(COOKIE_NAME))
    response.delete_cookie(COOKIE_NAME, path="/")
    return RoleAnswer(role="none")


@router.get("/api/whoami", summary="The caller's role and name (no token needed)")
def whoami(st: StateDep, p: Annotated[Principal, Depends(get_principal)]) -> WhoAmI:
    name = p.label if p.user is not None else None
    return WhoAmI(role=_role_name(p.role), auth=st.auth.enabled, name=name)
