"""Unit tests of server/auth.py: tokens on disk, token and cookie roles, the Origin check."""

from __future__ import annotations

import json
import stat
from pathlib import Path

from server.auth import (
    Authenticator,
    Role,
    Tokens,
    ensure_legacy_users,
    load_tokens,
    origin_allowed,
)
from server.storage.db import RunDatabase, default_url
from server.storage.users import UserStore, new_secret


def test_tokens_are_made_once_kept_private_and_reused(tmp_path: Path) -> None:
    first = load_tokens(tmp_path, None, None)
    path = tmp_path / "tokens.json"
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert set(json.loads(path.read_text())) == {"operator", "viewer", "secret"}
    again = load_tokens(tmp_path, None, None)
    assert again == first and first.operator != first.viewer


def test_tokens_from_settings_win_over_the_file(tmp_path: Path) -> None:
    tokens = load_tokens(tmp_path, "op-from-settings", None)
    assert tokens.operator == "op-from-settings"
    assert tokens.viewer == json.loads((tmp_path / "tokens.json").read_text())["viewer"]


def _auth(tmp_path: Path, tokens: Tokens) -> Authenticator:
    users = UserStore(RunDatabase(default_url(tmp_path)).engine)
    ensure_legacy_users(users, tokens)
    return Authenticator(users)


def test_token_roles(tmp_path: Path) -> None:
    tokens = load_tokens(tmp_path, None, None)
    auth = _auth(tmp_path, tokens)
    assert auth.from_token(tokens.operator).role is Role.OPERATOR
    assert auth.from_token(tokens.operator).label == "operator"
    assert auth.from_token(tokens.viewer).role is Role.VIEWER
    assert auth.from_token("wrong").role is Role.NONE
    assert auth.from_token("é").role is Role.NONE  # non-ASCII: a wrong token, not an error
    assert auth.from_token("\ud800").role is Role.NONE
    assert auth.from_token(None).role is Role.NONE
    assert Authenticator(None, enabled=False).from_token(None).role is Role.OPERATOR


def test_session_round_trip_and_tampering(tmp_path: Path) -> None:
    tokens = load_tokens(tmp_path, None, None)
    auth = _auth(tmp_path, tokens)
    cookie = auth.open_session(auth.from_token(tokens.viewer))
    p = auth.from_cookie(cookie)
    assert p.role is Role.VIEWER and p.label == "viewer" and auth.still_valid(p)
    assert auth.from_cookie(cookie[:-1] + ("A" if cookie[-1] != "A" else "B")).role is Role.NONE
    assert auth.from_cookie("garbage").role is Role.NONE
    assert auth.from_cookie("é").role is Role.NONE
    other = _auth(tmp_path / "other", load_tokens(tmp_path / "other", None, None))
    assert other.from_cookie(cookie).role is Role.NONE  # another server's database
    auth.end_session(cookie)
    assert auth.from_cookie(cookie).role is Role.NONE and not auth.still_valid(p)


def test_rotated_legacy_token_ends_its_sessions(tmp_path: Path) -> None:
    tokens = load_tokens(tmp_path, None, None)
    auth = _auth(tmp_path, tokens)
    cookie = auth.open_session(auth.from_token(tokens.operator))
    rotated = load_tokens(tmp_path, "a-new-operator-token-1234", None)
    assert auth.users is not None
    ensure_legacy_users(auth.users, rotated)
    assert auth.from_cookie(cookie).role is Role.NONE
    assert auth.from_token(tokens.operator).role is Role.NONE
    assert auth.from_token("a-new-operator-token-1234").role is Role.OPERATOR


def test_origin_check() -> None:
    assert origin_allowed(None, "rig:8000", "http", [])
    assert origin_allowed("http://rig:8000", "rig:8000", "http", [])
    assert origin_allowed("http://rig:8000", "rig:8000", "ws", [])
    assert origin_allowed("https://rig:8000", "rig:8000", "wss", [])
    assert not origin_allowed("http://evil:8000", "rig:8000", "http", [])
    assert origin_allowed("http://evil:8000", "rig:8000", "http", ["http://evil:8000"])
    assert not origin_allowed("http://rig:8000", None, "http", [])


def test_no_token_begins_with_a_dash_so_a_command_line_takes_it() -> None:
    """``hfrr queue add --token -x…`` is an argparse error ("expected one argument"), and one
    URL-safe token in 64 began with "-" (a CI run's operator token did). 2000 new secrets and
    200 data directories' tokens: none begins so; each is 32 characters and unique."""
    secrets_ = [new_secret() for _ in range(2000)]
    assert not [s for s in secrets_ if s.startswith("-")]
    assert {len(s) for s in secrets_} == {32} and len(set(secrets_)) == len(secrets_)


def test_tokens_files_have_no_token_beginning_with_a_dash(tmp_path: Path) -> None:
    made = []
    for n in range(200):
        t = load_tokens(tmp_path / f"d{n}", None, None)
        made += [t.operator, t.viewer]
    assert not [s for s in made if s.startswith("-")] and len(set(made)) == len(made)
