"""Named users: ``hfrr user add|list|revoke``, server-side sessions, revocation, audit names."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path
from typing import Any
from urllib.parse import parse_qs, urlparse

import httpx
import pytest
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from server.storage.db import RunDatabase, default_url
from server.storage.users import UserError, UserRole, UserStore, digest
from tests.conftest import Server, wait_for, ws_recv

SHORT = {"controller": "dac", "frequency_hz": 50, "amplitude_um": 200, "duration_s": 1.0}


def hfrr_user(data_dir: Path, *args: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parent.parent)}
    return subprocess.run(
        [sys.executable, "-m", "server.cli", "user", *args, "--data-dir", str(data_dir)],
        capture_output=True,
        text=True,
        env=env,
        timeout=60,
        check=False,
    )


def add_user(data_dir: Path, name: str, role: str) -> str:
    r = hfrr_user(data_dir, "add", name, "--role", role)
    assert r.returncode == 0, r.stderr
    url = r.stdout.strip().split(": ", 1)[1]
    assert urlparse(url).path == "/login"
    return parse_qs(urlparse(url).query)["token"][0]


def test_store_hashes_secrets_and_ends_sessions(tmp_path: Path) -> None:
    users = UserStore(RunDatabase(default_url(tmp_path)).engine)
    secret = users.add("ann", UserRole.OPERATOR)
    with users.engine.connect() as conn:
        stored = conn.exec_driver_sql("SELECT secret_sha256 FROM users").scalar()
    assert stored == digest(secret) and secret not in str(stored)
    user = users.by_secret(secret)
    assert user is not None and user.role is UserRole.OPERATOR
    token = users.open_session(user)
    assert users.session(token) is not None
    new = users.add("ann", UserRole.VIEWER)  # a new token ends the old one's sessions
    assert users.session(token) is None and users.by_secret(secret) is None
    assert users.by_secret(new) is not None
    users.revoke("ann")
    assert users.by_secret(new) is None
    with pytest.raises(UserError):
        users.revoke("ann")
    with pytest.raises(UserError):
        users.add("", UserRole.VIEWER)


def test_cli_add_list_revoke(tmp_path: Path) -> None:
    add_user(tmp_path, "ann", "operator")
    add_user(tmp_path, "bob", "viewer")
    listing = hfrr_user(tmp_path, "list").stdout
    assert "ann" in listing and "operator" in listing and "bob" in listing
    assert hfrr_user(tmp_path, "revoke", "bob").returncode == 0
    assert "revoked" in hfrr_user(tmp_path, "list").stdout.splitlines()[1]
    bad = hfrr_user(tmp_path, "revoke", "nobody")
    assert bad.returncode == 2 and "no active user" in bad.stderr


def test_named_user_runs_are_recorded_with_their_name(server: Server) -> None:
    token = add_user(server.data_dir, "ann", "operator")
    with server.client(token) as c:
        r = c.post("/api/rig/start", json=SHORT)
        assert r.status_code == 200, r.text
        run_id = r.json()["run"]["run_id"]
        wait_for(lambda: c.get("/api/rig").json()["state"]["state"] == "completed", 60)
        assert c.post("/api/queue/pause").status_code == 200
        q = c.post("/api/queue", json={"spec": SHORT}).json()
        run = c.get(f"/api/runs/{run_id}").json()
        events = c.get("/api/events").json()
    assert q["added"][0]["created_by"] == "ann@127.0.0.1"
    assert run["started_by"] == "ann@127.0.0.1"
    assert any(e.get("by") == "ann@127.0.0.1" and e["type"] == "action" for e in events)


def test_logout_ends_the_session_on_the_server(server: Server) -> None:
    with httpx.Client(base_url=server.base, timeout=10) as c:
        assert c.post("/api/login", json={"token": server.operator}).status_code == 200
        cookie = c.cookies.get("hfrr_session")
        assert cookie and c.get("/api/whoami").json()["role"] == "operator"
        assert c.post("/api/logout").status_code == 200
    # the old cookie value, replayed, no longer works
    with httpx.Client(base_url=server.base, timeout=10, cookies={"hfrr_session": cookie}) as c:
        assert c.get("/api/whoami").json()["role"] == "none"
        assert c.post("/api/rig/abort").status_code == 401


def test_revoked_user_is_refused_at_once_and_their_websocket_closed(server: Server) -> None:
    token = add_user(server.data_dir, "eve", "operator")
    with httpx.Client(base_url=server.base, timeout=10) as c:
        r = c.get("/login", params={"token": token}, follow_redirects=False)
        assert r.status_code == 303
        cookie = c.cookies.get("hfrr_session")
        assert c.get("/api/rig").status_code == 200
    headers: dict[str, Any] = {"Cookie": f"hfrr_session={cookie}"}
    with (
        connect(server.ws_url, additional_headers=headers, open_timeout=10) as by_cookie,
        connect(server.ws_url, additional_headers={"Authorization": f"Bearer {token}"}) as by_token,
        connect(
            server.ws_url, additional_headers={"Authorization": f"Bearer {server.viewer}"}
        ) as other,
    ):
        for w in (by_cookie, by_token, other):
            assert ws_recv(w)["role"] in ("operator", "viewer")
        assert hfrr_user(server.data_dir, "revoke", "eve").returncode == 0
        with httpx.Client(base_url=server.base, timeout=10, cookies={"hfrr_session": cookie}) as c:
            assert c.post("/api/rig/abort").status_code == 401
        with server.client(token) as c:
            assert c.get("/api/rig").status_code == 401
        for w in (by_cookie, by_token):
            with pytest.raises(ConnectionClosed) as closed:
                while True:
                    w.recv(timeout=10)
            assert closed.value.rcvd is not None and closed.value.rcvd.code == 1008
            assert "session ended" in closed.value.rcvd.reason
        assert ws_recv(other)["type"] in ("heartbeat", "page", "state")  # others stay


def test_legacy_tokens_keep_working_and_env_tokens_too(server_factory: Any) -> None:
    op = "operator-token-from-env-123"
    srv = server_factory(env={"HFRR_OPERATOR_TOKEN": op})
    with srv.client(op) as c:
        assert c.post("/api/rig/abort").status_code == 200
        assert c.get("/api/events").json()[-1]["by"] == "operator@127.0.0.1"
    with srv.client(srv.viewer) as c:
        assert c.get("/api/rig").status_code == 200
        assert c.post("/api/rig/abort").status_code == 403
    with srv.client(srv.tokens()["operator"]) as c:  # the file's token is replaced by env's
        assert c.get("/api/rig").status_code == 401


def test_adding_users_while_another_process_writes_never_hits_a_locked_database(
    tmp_path: Path,
) -> None:
    """``hfrr user add`` beside a running server: each add must wait for the database's
    write lock, not fail with "database is locked" (a read, then a write, in one SQLite WAL
    transaction fails at once when another connection wrote in between)."""
    import threading

    from sqlalchemy import text

    url = default_url(tmp_path)
    server_db, cli_db = RunDatabase(url), RunDatabase(url)
    stop = threading.Event()
    errors: list[BaseException] = []

    def server_writes() -> None:  # another writer committing all the time
        with server_db.engine.connect() as conn:
            conn.exec_driver_sql("CREATE TABLE IF NOT EXISTS beat (n INTEGER)")
            conn.commit()
            while not stop.is_set():
                conn.execute(text("INSERT INTO beat VALUES (1)"))
                conn.commit()

    writer = threading.Thread(target=server_writes)
    writer.start()
    try:
        users = UserStore(cli_db.engine)
        for i in range(150):
            try:
                users.add(f"user {i % 5}", UserRole.OPERATOR)
            except Exception as exc:  # the failure this test is about
                errors.append(exc)
                break
    finally:
        stop.set()
        writer.join()
        server_db.dispose()
        cli_db.dispose()
    assert errors == []
