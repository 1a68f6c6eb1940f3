"""Named users and server-side sessions, kept in the run database.

A user has a name, a role (operator or viewer) and a secret: a random 192-bit token, shown
once (inside a login URL) and stored only as its SHA-256. A slow password hash buys nothing
for a random token of that length, and a plain hash lets the token itself be the lookup key.
A browser that logs in gets a session: a second random token in an HttpOnly cookie, also
stored hashed, with an expiry. Every request looks its session or token up in the database,
so logout, revoke and expiry take effect on the next request, on every server of a lab that
shares the database. Rotating a user's secret ends that user's sessions.

Tables ``users`` and ``sessions``: migration ``_v4_users_sessions`` in
:mod:`server.storage.migrations`.
"""

from __future__ import annotations

import hashlib
import secrets
import time
from dataclasses import dataclass
from enum import StrEnum

from sqlalchemy import Engine, and_, insert, select, update

from server.storage import schema

#: Length of a session in seconds (14 days, as the signed cookies had).
SESSION_MAX_AGE_S = 14 * 24 * 3600
#: Sources of a user row: made with ``hfrr user add``, or carried over from tokens.json /
#: the HFRR_*_TOKEN settings (replaced when an operator adds a user of the same name).
SOURCE_CLI = "cli"
SOURCE_LEGACY = "legacy-token"
#: Between the role and the rig id in a legacy token user's stored name.
LEGACY_SEP = "#"


class UserRole(StrEnum):
    OPERATOR = "operator"
    VIEWER = "viewer"


class UserError(ValueError):
    """A user command that cannot be done (unknown user, bad name)."""


@dataclass(frozen=True)
class User:
    name: str
    role: UserRole
    created_at: float
    revoked_at: float | None
    source: str

    @property
    def active(self) -> bool:
        return self.revoked_at is None


@dataclass(frozen=True)
class Session:
    """A live session: who, and when it ends."""

    user: User
    expires_at: float


def digest(secret: str | bytes) -> str:
    """Hex SHA-256 of a token (non-ASCII input is hashed as UTF-8, never compared as text)."""
    raw = secret.encode("utf-8", "surrogatepass") if isinstance(secret, str) else secret
    return hashlib.sha256(raw).hexdigest()


def new_secret() -> str:
    """A random token: 24 bytes as URL-safe base64 (32 characters), never beginning with
    "-", so that a command line takes it as an option's value (``hfrr queue add --token
    -x…`` is an argparse error; one token in 64 began so)."""
    while True:
        token = secrets.token_urlsafe(24)
        if not token.startswith("-"):
            return token


def _user(row: object) -> User:
    r = row._mapping  # type: ignore[attr-defined]
    return User(r["name"], UserRole(r["role"]), r["created_at"], r["revoked_at"], r["source"])


class UserStore:
    """Users and sessions over the run database's engine."""

    def __init__(self, engine: Engine) -> None:
        self.engine = engine

    # -- users ------------------------------------------------------------------------
    def add(self, name: str, role: UserRole, *, source: str = SOURCE_CLI) -> str:
        """Create (or replace) user ``name``; returns the new secret. Old sessions end."""
        if not name or len(name) > 100 or not name.isprintable() or LEGACY_SEP in name:
            raise UserError(f"a user name is 1-100 printable characters without {LEGACY_SEP!r}")
        secret = new_secret()
        self._put(name, role, digest(secret), source)
        return secret

    def retire_legacy(self, name: str) -> None:
        """Revoke the legacy token user ``name`` if it exists (a named user replaced it)."""
        user = self.get(name)
        if user is not None and user.source == SOURCE_LEGACY and user.active:
            self.revoke(name)

    def ensure_legacy(self, name: str, role: UserRole, secret: str) -> None:
        """Keep a tokens.json / settings token working as user ``name`` until replaced.

        Does nothing when an operator has made or revoked that user by hand; a changed
        token (rotation) replaces the stored hash and ends the user's sessions."""
        with self.engine.connect() as conn:
            row = conn.execute(select(schema.users).where(schema.users.c.name == name)).first()
        if row is not None and (
            row._mapping["source"] != SOURCE_LEGACY or row._mapping["revoked_at"] is not None
        ):
            return
        if row is not None and row._mapping["secret_sha256"] == digest(secret):
            return
        self._put(name, role, digest(secret), SOURCE_LEGACY)

    def _put(self, name: str, role: UserRole, secret_hash: str, source: str) -> None:
        now = time.time()
        t = schema.users
        values = {
            "role": role.value,
            "secret_sha256": secret_hash,
            "created_at": now,
            "revoked_at": None,
            "source": source,
        }
        # write first: on SQLite (WAL, deferred BEGIN) a read followed by a write fails at
        # once with "database is locked" when another process (the server) wrote between
        # them; a transaction whose first statement writes waits for the lock instead
        with self.engine.begin() as conn:
            if conn.execute(update(t).where(t.c.name == name).values(**values)).rowcount == 0:
                conn.execute(insert(t).values(name=name, **values))
            self._end_sessions(conn, name, now, "secret replaced")

    def revoke(self, name: str) -> None:
        """Revoke ``name``: its token stops working and its sessions end at once."""
        now = time.time()
        t = schema.users
        with self.engine.begin() as conn:
            done = conn.execute(
                update(t).where(t.c.name == name, t.c.revoked_at.is_(None)).values(revoked_at=now)
            )
            if done.rowcount == 0:
                raise UserError(f"no active user {name!r}")
            self._end_sessions(conn, name, now, "user revoked")

    def list(self) -> list[User]:
        with self.engine.connect() as conn:
            rows = conn.execute(select(schema.users).order_by(schema.users.c.name)).all()
        return [_user(r) for r in rows]

    def get(self, name: str) -> User | None:
        with self.engine.connect() as conn:
            row = conn.execute(select(schema.users).where(schema.users.c.name == name)).first()
        return _user(row) if row is not None else None

    def by_secret(self, secret: str | bytes | None) -> User | None:
        """The active user whose secret this is."""
        return self.by_digest(digest(secret)) if secret else None

    def by_digest(self, secret_sha256: str) -> User | None:
        """The active user whose secret has this SHA-256 (hex)."""
        t = schema.users
        with self.engine.connect() as conn:
            row = conn.execute(
                select(t).where(t.c.secret_sha256 == secret_sha256, t.c.revoked_at.is_(None))
            ).first()
        return _user(row) if row is not None else None

    # -- sessions ---------------------------------------------------------------------
    def open_session(self, user: User, max_age_s: float = SESSION_MAX_AGE_S) -> str:
        """A new session for ``user``; returns its token (for the cookie)."""
        token = new_secret()
        now = time.time()
        with self.engine.begin() as conn:
            conn.execute(
                insert(schema.sessions).values(
                    id_sha256=digest(token),
                    user_name=user.name,
                    created_at=now,
                    expires_at=now + max_age_s,
                    ended_at=None,
                    ended_reason=None,
                )
            )
        return token

    def session(self, token: str | bytes | None) -> Session | None:
        """The live session of this cookie value, with its active user; None otherwise."""
        return self.session_by_digest(digest(token)) if token else None

    def session_by_digest(self, id_sha256: str) -> Session | None:
        """The live session whose cookie value has this SHA-256 (hex)."""
        s, u = schema.sessions, schema.users
        with self.engine.connect() as conn:
            row = conn.execute(
                select(u, s.c.expires_at)
                .join(s, s.c.user_name == u.c.name)
                .where(
                    and_(
                        s.c.id_sha256 == id_sha256,
                        s.c.ended_at.is_(None),
                        s.c.expires_at > time.time(),
                        u.c.revoked_at.is_(None),
                    )
                )
            ).first()
        return Session(_user(row), row._mapping["expires_at"]) if row is not None else None

    def end_session(self, token: str | bytes | None, reason: str = "logout") -> None:
        if not token:
            return
        s = schema.sessions
        with self.engine.begin() as conn:
            conn.execute(
                update(s)
                .where(s.c.id_sha256 == digest(token), s.c.ended_at.is_(None))
                .values(ended_at=time.time(), ended_reason=reason)
            )

    @staticmethod
    def _end_sessions(conn: object, name: str, now: float, reason: str) -> None:
        s = schema.sessions
        conn.execute(  # type: ignore[attr-defined]
            update(s)
            .where(s.c.user_name == name, s.c.ended_at.is_(None))
            .values(ended_at=now, ended_reason=reason)
        )
