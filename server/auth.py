"""Access control: named users' tokens, server-side sessions, Origin checks.

* Users (``hfrr user add NAME --role operator|viewer``) each have a token, stored hashed in
  the run database (:mod:`server.storage.users`). The random operator and viewer tokens made
  at first start in ``data_dir/tokens.json`` (mode 0600), or the settings' own, keep working
  as users ``operator`` and ``viewer`` until an operator replaces or revokes them.
* Scripts send ``Authorization: Bearer <token>`` (websocket too); browsers log in once and get
  an HttpOnly, SameSite=Strict cookie naming a session kept on the server: logout, revoke and
  expiry end it at once, and a restart does not.
* The websocket and every state-changing request must carry an ``Origin`` equal to the
  server's own origin (or one of ``allowed_origins``) when they carry one at all: no
  cross-site websocket hijacking or CSRF. Non-browser clients send no Origin.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from dataclasses import dataclass
from enum import IntEnum
from pathlib import Path

from server.storage.users import (
    LEGACY_SEP,
    SESSION_MAX_AGE_S,
    SOURCE_LEGACY,
    UserRole,
    UserStore,
    digest,
    new_secret,
)

COOKIE_NAME = "hfrr_session"
COOKIE_MAX_AGE_S = SESSION_MAX_AGE_S


class Role(IntEnum):
    NONE = 0
    VIEWER = 1
    OPERATOR = 2


@dataclass(frozen=True)
class Principal:
    """Who is asking: role and a label for the audit log (the user's name, never a token).

    ``credential`` is the SHA-256 of the token or session it came from (re-checked on open
    websockets); ``cookie`` says which of the two it was."""

    role: Role
    label: str
    user: str | None = None
    credential: str | None = None
    cookie: bool = False


@dataclass(frozen=True)
class Tokens:
    operator: str
    viewer: str
    secret: bytes


def load_tokens(data_dir: Path, operator: str | None, viewer: str | None) -> Tokens:
    """Tokens from settings, else from ``tokens.json``, else new random ones saved there."""
    data_dir.mkdir(parents=True, exist_ok=True)
    path = data_dir / "tokens.json"
    stored: dict[str, str] = {}
    if path.exists():
        stored = json.loads(path.read_text())
    changed = False
    for key in ("operator", "viewer", "secret"):
        if key not in stored:
            stored[key] = new_secret()
            changed = True
    if changed:
        tmp = path.with_suffix(".tmp")
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w") as fh:
            json.dump(stored, fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    return Tokens(
        operator=operator or stored["operator"],
        viewer=viewer or stored["viewer"],
        secret=stored["secret"].encode(),
    )


class Authenticator:
    """Resolves bearer tokens and session cookies to a :class:`Principal` via the user store.

    Every lookup goes to the run database (:class:`~server.storage.users.UserStore`), so a
    logout, a revoke or an expiry takes effect on the next request. Tokens are compared as
    SHA-256 digests of their bytes, never as ``str`` (non-ASCII input is just a wrong token).
    """

    def __init__(self, users: UserStore | None, *, enabled: bool = True) -> None:
        self.users = users
        self.enabled = enabled

    def _resolve(
        self,
        credential: str | None,
        lookup: Callable[[UserStore, str], Principal | None],
        unknown: str,
    ) -> Principal:
        """Everyone is operator with auth off; no credential (or no store) is anonymous;
        else ``lookup`` in the store decides (None: Role.NONE named ``unknown``)."""
        if not self.enabled:
            return Principal(Role.OPERATOR, "no-auth")
        if not credential or self.users is None:
            return Principal(Role.NONE, "anonymous")
        return lookup(self.users, credential) or Principal(Role.NONE, unknown)

    def from_token(self, token: str | None) -> Principal:
        return self._resolve(token, _token_principal, "bad-token")

    def open_session(self, p: Principal) -> str:
        """A new server-side session for a logged-in user; returns the cookie value."""
        assert self.users is not None and p.user is not None
        user = self.users.get(p.user)
        if user is None or not user.active:
            raise ValueError(f"user {p.user!r} is gone")
        return self.users.open_session(user)

    def end_session(self, value: str | None) -> None:
        if self.users is not None and value:
            self.users.end_session(value, "logout")

    def from_cookie(self, value: str | None) -> Principal:
        return self._resolve(value, _cookie_principal, "bad-cookie")

    def still_valid(self, p: Principal) -> bool:
        """Whether the credential ``p`` was resolved from still works (websocket re-checks)."""
        if not self.enabled or p.credential is None or self.users is None:
            return True
        if p.cookie:
            return self.users.session_by_digest(p.credential) is not None
        return self.users.by_digest(p.credential) is not None


_ROLES = {UserRole.OPERATOR: Role.OPERATOR, UserRole.VIEWER: Role.VIEWER}


def _token_principal(users: UserStore, token: str) -> Principal | None:
    user = users.by_secret(token)
    if user is None:
        return None
    return Principal(
        _ROLES[user.role],
        display_name(user.name),
        user=user.name,
        credential=digest(token),
    )


def _cookie_principal(users: UserStore, value: str) -> Principal | None:
    session = users.session(value)
    if session is None:
        return None
    name = session.user.name
    return Principal(
        _ROLES[session.user.role],
        display_name(name),
        user=name,
        cookie=True,
        credential=digest(value),
    )


def ensure_legacy_users(users: UserStore, tokens: Tokens, rig_id: str = "") -> None:
    """``tokens.json`` (or the HFRR_*_TOKEN settings) as users ``operator`` and ``viewer``.

    The tokens belong to one rig's data directory, and rigs of a lab share one database, so
    each rig's pair is stored under its own rows (``operator#rig-a``); people see and the audit
    records the plain role name (:func:`display_name`). A named user ``operator`` or
    ``viewer`` made with ``hfrr user add`` replaces that rig's legacy token."""
    for role, secret in ((UserRole.OPERATOR, tokens.operator), (UserRole.VIEWER, tokens.viewer)):
        named = users.get(role.value)
        legacy = legacy_name(role.value, rig_id)
        if named is not None and named.source != SOURCE_LEGACY:
            users.retire_legacy(legacy)
            continue
        users.ensure_legacy(legacy, role, secret)


def legacy_name(role: str, rig_id: str) -> str:
    """The stored name of a rig's legacy token user."""
    return f"{role}{LEGACY_SEP}{rig_id}" if rig_id else role


def display_name(name: str) -> str:
    """The name people see for a stored user name (a rig's legacy ``operator#rig-a`` is
    ``operator``)."""
    return name.split(LEGACY_SEP, 1)[0]


def origin_allowed(
    origin: str | None, host_header: str | None, scheme: str, allowed: list[str]
) -> bool:
    """True when there is no Origin (not a browser) or it is the server's own origin."""
    if origin is None:
        return True
    if origin in allowed:
        return True
    if not host_header:
        return False
    own = {f"{scheme}://{host_header}"}
    if scheme == "ws":
        own.add(f"http://{host_header}")
    elif scheme == "wss":
        own.add(f"https://{host_header}")
    return origin in own
