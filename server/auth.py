"""Access control: viewer and operator tokens, signed session cookies, Origin checks.

* A random operator token and viewer token are made at first start and kept in
  ``data_dir/tokens.json`` (mode 0600); settings can supply their own.
* Scripts send ``Authorization: Bearer <token>`` (websocket too); browsers log in once and get
  an HttpOnly, SameSite=Strict cookie holding the role signed with a per-install secret, so a
  restart does not log anyone out.
* The websocket and every state-changing request must carry an ``Origin`` equal to the
  server's own origin (or one of ``allowed_origins``) when they carry one at all: no
  cross-site websocket hijacking or CSRF. Non-browser clients send no Origin.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import os
import secrets
import time
from dataclasses import dataclass
from enum import IntEnum
from pathlib import Path

COOKIE_NAME = "hfrr_session"
COOKIE_MAX_AGE_S = 14 * 24 * 3600


class Role(IntEnum):
    NONE = 0
    VIEWER = 1
    OPERATOR = 2


@dataclass(frozen=True)
class Principal:
    """Who is asking: role and a label for the audit log (never the token itself)."""

    role: Role
    label: str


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
            stored[key] = secrets.token_urlsafe(24)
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
    """Resolves bearer tokens and session cookies to a :class:`Principal`."""

    def __init__(self, tokens: Tokens | None, *, enabled: bool = True) -> None:
        self.tokens = tokens
        self.enabled = enabled

    def from_token(self, token: str | None) -> Principal:
        if not self.enabled:
            return Principal(Role.OPERATOR, "no-auth")
        if not token or self.tokens is None:
            return Principal(Role.NONE, "anonymous")
        if hmac.compare_digest(token, self.tokens.operator):
            return Principal(Role.OPERATOR, "operator-token")
        if hmac.compare_digest(token, self.tokens.viewer):
            return Principal(Role.VIEWER, "viewer-token")
        return Principal(Role.NONE, "bad-token")

    def make_cookie(self, role: Role) -> str:
        assert self.tokens is not None
        expiry = int(time.time()) + COOKIE_MAX_AGE_S
        body = f"{role.name.lower()}.{expiry}"
        sig = hmac.new(self.tokens.secret, body.encode(), hashlib.sha256).hexdigest()
        return f"{body}.{sig}"

    def from_cookie(self, value: str | None) -> Principal:
        if not self.enabled:
            return Principal(Role.OPERATOR, "no-auth")
        if not value or self.tokens is None:
            return Principal(Role.NONE, "anonymous")
        try:
            role_name, expiry_s, sig = value.split(".")
            expiry = int(expiry_s)
        except ValueError:
            return Principal(Role.NONE, "bad-cookie")
        body = f"{role_name}.{expiry}"
        good = hmac.new(self.tokens.secret, body.encode(), hashlib.sha256).hexdigest()
        if not hmac.compare_digest(sig, good) or expiry < time.time():
            return Principal(Role.NONE, "bad-cookie")
        role = {"operator": Role.OPERATOR, "viewer": Role.VIEWER}.get(role_name, Role.NONE)
        return Principal(role, f"{role_name}-session")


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
