"""What an operator reads from the server agrees with itself: one cycle count everywhere, the
run's operator from the login, and a login page (not JSON) for a browser without a valid
token. Real ``hfrr serve --speed max`` and HTTP clients."""

from __future__ import annotations

import csv
import io
from typing import Any

import httpx

from server.storage.db import RunDatabase, default_url
from server.storage.export import iter_cycles_csv
from server.storage.users import UserRole, UserStore
from tests.conftest import Server, module_server, wait_for

SHORT = {"controller": "dac", "frequency_hz": 50, "amplitude_um": 200, "duration_s": 2.0}
HTML = {"Accept": "text/html,application/xhtml+xml,application/xml;q=0.9,*/*;q=0.8"}


srv = module_server("opapi", "--speed", "max")


def users(s: Server) -> UserStore:
    """The server's users, in its own run database file (the CLI's ``hfrr user`` does the
    same; a new user or a revocation takes effect at the server's next look-up)."""
    return UserStore(RunDatabase(default_url(s.data_dir)).engine)


def finished_run(c: httpx.Client, spec: dict[str, Any]) -> dict[str, Any]:
    r = c.post("/api/rig/start", json=spec)
    assert r.status_code == 200, r.text
    run_id = r.json()["run"]["run_id"]
    wait_for(lambda: c.get(f"/api/runs/{run_id}").json().get("live") is False, 60)
    detail: dict[str, Any] = c.get(f"/api/runs/{run_id}").json()
    return detail


def test_summary_csv_and_cycles_api_count_the_same_cycles(srv: Server) -> None:
    s = srv
    with s.op() as c:
        d = finished_run(c, SHORT)
        run_id = d["run_id"]
        assert d["outcome"] == "completed"
        text = c.get(f"/api/runs/{run_id}/cycles.csv").text
        rows = list(csv.DictReader(line for line in io.StringIO(text) if line[0] != "#"))
        api = c.get(f"/api/runs/{run_id}/cycles").json()
    # a complete run of D s at f Hz has D*f whole cycles: the last one ends with the run
    expected = round(SHORT["duration_s"] * SHORT["frequency_hz"])
    assert d["summary"]["cycles"] == len(rows) == api["points"] == d["cycles"] == expected
    assert api["stride"] == 1
    assert float(rows[-1]["t_s"]) == api["columns"]["t_s"][-1] == SHORT["duration_s"]
    assert [int(r["index"]) for r in rows] == list(range(expected))
    # the CSV is written a page of cycles at a time (50,000 a page): small pages, same rows
    db = RunDatabase(default_url(s.data_dir))
    try:
        paged = b"".join(iter_cycles_csv(db, db.get_run(run_id), page=7)).decode()
    finally:
        db.engine.dispose()
    assert paged.splitlines()[-expected - 1 :] == text.splitlines()[-expected - 1 :]
    assert sum(1 for line in paged.splitlines() if line[:1].isdigit()) == expected


def test_the_run_and_queue_items_take_the_operator_from_the_login(srv: Server) -> None:
    s = srv
    token = users(s).add("Ann Lee", UserRole.OPERATOR)
    with s.client(token) as c:
        me = c.get("/api/whoami").json()
        assert me == {"role": "operator", "auth": True, "name": "Ann Lee"}
        d = finished_run(c, SHORT)  # the spec names no operator
        assert d["operator"] == "Ann Lee" and d["spec"]["operator"] == "Ann Lee"
        named = finished_run(c, {**SHORT, "operator": "Bo"})  # an API client's own name stays
        assert named["operator"] == "Bo"
        assert c.post("/api/queue/pause").status_code == 200
        item = c.post("/api/queue", json={"spec": SHORT}).json()["added"][0]
        assert item["spec"]["operator"] == "Ann Lee"
        c.delete(f"/api/queue/{item['id']}")
    with s.client(s.viewer) as v:
        assert v.get("/api/whoami").json()["name"] == "viewer"
    with httpx.Client(base_url=s.base) as anon:
        assert anon.get("/api/whoami").json() == {"role": "none", "auth": True, "name": None}


def test_a_browser_gets_a_login_page_for_a_bad_or_revoked_token(srv: Server) -> None:
    s = srv
    with httpx.Client(base_url=s.base, timeout=10, follow_redirects=True) as browser:
        page = browser.get("/login", params={"token": "not-a-token"}, headers=HTML)
        assert page.status_code == 401 and page.headers["content-type"].startswith("text/html")
        assert "not known here, or it has been revoked" in page.text
        assert 'action="/login"' in page.text and 'name="token"' in page.text
        assert "Content-Security-Policy" in page.headers
        # the page's form is the login: the right token sets the cookie and opens the dashboard
        ok = browser.get("/login", params={"token": s.operator}, headers=HTML)
        assert ok.status_code == 200 and ok.url.path == "/"
        assert browser.get("/api/whoami").json()["role"] == "operator"
    store = users(s)
    token = store.add("eve", UserRole.VIEWER)
    with httpx.Client(base_url=s.base, timeout=10, follow_redirects=True) as browser:
        assert browser.get("/login", params={"token": token}).status_code == 200
        assert browser.get("/api/rig", headers=HTML).status_code == 200
        store.revoke("eve")
        gone = browser.get("/api/rig", headers=HTML)  # a revoked session, opened in a browser
        assert gone.status_code == 401 and "your session has ended" in gone.text
        assert 'name="token"' in gone.text
    # API clients (and the dashboard's own fetch calls) keep the JSON answer
    with httpx.Client(base_url=s.base, timeout=10) as api:
        bad = api.get("/login", params={"token": "not-a-token"})
        assert bad.status_code == 401 and bad.json() == {"detail": "unknown token"}
        js = api.get("/api/rig", headers={"Accept": "application/json"})
        assert js.status_code == 401 and "detail" in js.json()
        post = api.post("/api/rig/abort", headers=HTML)  # not a page to show: JSON
        assert post.status_code == 401 and "detail" in post.json()
