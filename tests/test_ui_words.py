"""What an operator sees, in a real headless Chromium against a real ``hfrr serve``: queue
changes reach every screen over the websocket (no poll), the scope's legend, an amplitude
bound that agrees with the travel limit (said on the field typed), the operator's name from
the login, each recipe once, the Diagnostics panel, the last known state greyed with its age
while the server is gone, and words instead of codes in the run view.

Fixtures and helpers are tests/test_ui.py's and tests/test_ui_queue.py's.
"""

from __future__ import annotations

import re
import signal
import time
from collections.abc import Callable
from typing import Any
from urllib.parse import urlsplit

from server.storage.users import UserRole
from tests import test_ui
from tests.conftest import Server, module_server, wait_for
from tests.test_operator_api import users
from tests.test_ui import DAC, UNSTABLE_PR, Dash, idle, rig_state
from tests.test_ui_queue import open_run_view, reset_queue, wait_waiting_ids, waiting

browser = test_ui.browser
open_dash = test_ui.open_dash

SHORT = {**DAC, "duration_s": 0.5}
#: a key as the server sends it ("fluid_temperature_c", "above_for_s"): not for people
CODE = re.compile(r"\b[a-z][a-z0-9]*(?:_[a-z0-9]+)+\b")


srv = module_server("uiw", "--speed", "5")


def queue_gets(d: Dash) -> int:
    return sum(1 for m, u in d.requests if m == "GET" and urlsplit(u).path == "/api/queue")


def test_queue_changes_reach_another_screen_at_once_without_polling(
    srv: Server, open_dash: Callable[..., Dash]
) -> None:
    reset_queue(srv, paused=True)
    op = open_dash(srv, "operator")
    other = open_dash(srv, "viewer")
    for d in (op, other):
        d.wait("() => document.getElementById('queue-panel').dataset.queue === 'available'")
    since = time.monotonic()
    gets = queue_gets(other)

    # resume on one screen: the other shows it
    op.page.click("#queue-pause")
    other.page.wait_for_selector("#queue-paused", state="hidden")
    op.page.click("#queue-pause")
    other.page.wait_for_selector("#queue-paused", state="visible")
    # two items added by REST (another client), then one removed on the operator's screen
    with srv.op() as c:
        added = c.post("/api/queue", json=[{"spec": SHORT}, {"spec": SHORT}]).json()["added"]
    a, b = (i["id"] for i in added)
    wait_waiting_ids(other, [a, b])
    wait_waiting_ids(op, [a, b])
    op.page.click(f"#queue-list li[data-id='{a}'] .q-remove")
    wait_waiting_ids(other, [b])
    # resumed, the runner starts and finishes the item: both changes reach the viewer
    op.page.click("#queue-pause")
    other.wait(
        "id => document.querySelector(`#queue-done li[data-id='${id}'][data-outcome=completed]`)",
        b,
        timeout_s=30,
    )
    assert waiting(srv) == []
    # longer than the old 3 s poll: not one GET /api/queue more on the other screen
    time.sleep(max(0.0, 3.5 - (time.monotonic() - since)))
    assert queue_gets(other) == gets
    assert op.posts("/api/queue/resume") == 2 and op.posts("/api/queue/pause") == 1
    assert other.outside() == []


def test_the_scope_has_a_legend(srv: Server, open_dash: Callable[..., Dash]) -> None:
    d = open_dash(srv, "viewer")
    d.wait("() => document.querySelectorAll('#plot-scope .legend .traces').length === 3")
    names = d.js(
        "() => [...document.querySelectorAll('#plot-scope .legend .legendtext')]"
        ".map((n) => n.textContent)"
    )
    assert names == [
        "position (µm, left axis)",
        "drive voltage (V, right axis)",
        "friction loop: friction vs position",
    ]


def test_amplitude_bound_agrees_with_the_travel_limit_on_the_field_typed(
    srv: Server, open_dash: Callable[..., Dash]
) -> None:
    idle(srv)
    d = open_dash(srv, "operator")
    travel = float(d.page.input_value("#f-limits-travel_limit_um"))
    d.fill("frequency_hz", "60")
    d.fill("amplitude_um", "1000")
    # the message is on the amplitude (typed), in words; the hidden limit says nothing
    d.page.wait_for_selector("#f-amplitude_um-error:has-text('travel limit')")
    message = d.text("#f-amplitude_um-error")
    hint_max = float(d.js("() => document.getElementById('f-amplitude_um-hint').dataset.max"))
    assert f"at most {hint_max:g} µm" in message and "Lower the amplitude" in message
    assert d.page.is_visible("#f-amplitude_um-error")
    assert d.text("#f-limits-travel_limit_um-error") == ""
    assert f"≤ {hint_max:g} µm with the {travel:g} µm travel limit" in d.text(
        "#f-amplitude_um-hint"
    )
    d.page.click("#start-button")
    assert "nothing was sent" in d.text("#form-error")
    assert d.posts("/api/rig/start") == 0
    # the hint's bound is the server's: it takes hint_max, refuses 0.1 µm more
    with srv.op() as c:
        c.post("/api/queue/pause")
        at_max = {**DAC, "frequency_hz": 60, "amplitude_um": hint_max}
        ok = c.post("/api/queue", json={"spec": at_max})
        assert ok.status_code == 200, ok.text
        c.delete(f"/api/queue/{ok.json()['added'][0]['id']}")
        over = c.post("/api/queue", json={"spec": {**at_max, "amplitude_um": hint_max + 0.1}})
        assert over.status_code == 422
    # the travel limit typed last: the message moves to it, and the hint follows it
    d.fill("amplitude_um", "500")
    assert d.text("#f-amplitude_um-error") == ""
    d.fill("limits.travel_limit_um", "520")
    d.page.wait_for_selector("#f-limits-travel_limit_um-error:has-text('too small')")
    assert d.text("#f-amplitude_um-error") == ""
    assert "≤ 495.2 µm with the 520 µm travel limit" in d.text("#f-amplitude_um-hint")


def test_the_operator_is_the_logged_in_user(srv: Server, browser: Any) -> None:
    idle(srv)
    token = users(srv).add("Kim Park", UserRole.OPERATOR)
    ctx = browser.new_context(viewport={"width": 1500, "height": 1100})
    try:
        page = ctx.new_page()
        page.goto(f"{srv.base}/login?token={token}")
        page.wait_for_function("() => document.getElementById('f-operator') !== null")
        page.wait_for_function(
            "() => document.getElementById('f-operator').value === 'Kim Park'", timeout=10000
        )
        assert page.eval_on_selector("#f-operator", "n => n.readOnly") is True
        assert page.text_content("#f-operator-hint") == "from your login"
        Dash(page, srv).fill("duration_s", "0.5")  # in the closed Advanced section
        page.wait_for_function(
            "() => document.getElementById('health').dataset.health === 'connected'"
        )
        page.click("#start-button")
        wait_for(lambda: (rig_state(srv).get("run") or {}).get("spec", {}).get("operator"))
        assert rig_state(srv)["run"]["spec"]["operator"] == "Kim Park"
    finally:
        ctx.close()


def test_each_recipe_is_offered_once(srv: Server, open_dash: Callable[..., Dash]) -> None:
    d = open_dash(srv, "operator")
    d.wait("() => document.querySelectorAll('#recipe-picker option').length > 10")
    options = d.js(
        "() => [...document.querySelectorAll('#recipe-picker option')].filter((o) => o.value)"
        ".map((o) => ({value: o.value, text: o.textContent, group: o.parentElement.label}))"
    )
    with srv.client(srv.viewer) as c:
        recipes = c.get("/api/recipes").json()
    set_points = {}
    for r in recipes:
        for i, cond in enumerate(r["conditions"]):
            key = (cond["frequency_hz"], cond["amplitude_um"], cond["normal_force_n"])
            set_points[f"recipe:{r['name']}:{i}"] = key
    # every option is a recipe condition: no second list of the paper's grid beside it
    assert all(o["value"] in set_points for o in options)
    table_iii = [set_points[o["value"]] for o in options if "Table III" in (o["group"] or "")]
    assert len(table_iii) == len(set(table_iii)) == 16
    others = [o for o in options if "Table III" not in (o["group"] or "")]
    assert not any("Table III" in o["text"] for o in others)
    tuning = next(o for o in options if o["value"] == "recipe:paper-table-iii:0")
    assert tuning["text"].endswith("· Table IV tuning point")
    # the method's note in words (its bands with units), no JSON keys or paths
    d.page.select_option("#recipe-picker", "recipe:iso-12156-1:0")
    info = d.page.inner_text("#recipe-info")
    assert "amplitude ± 10 µm" in info and "fluid temperature" in info
    assert CODE.findall(info) == [] and "[*]" not in info


def test_diagnostics_panel_says_what_an_overrun_is(
    srv: Server, open_dash: Callable[..., Dash]
) -> None:
    idle(srv)
    d = open_dash(srv, "viewer")
    d.wait("() => document.querySelector('#diag-list [data-key=overruns]') !== null")
    before = int(
        d.js("() => document.querySelector('#diag-list [data-key=overruns]').dataset.value")
    )
    with srv.op() as c:
        assert c.post("/api/rig/start", json={**DAC, "duration_s": 30}).status_code == 200
    d.wait_state("running")
    srv.proc.send_signal(signal.SIGSTOP)  # the server stalls: the simulated rig falls behind
    time.sleep(0.3)
    srv.proc.send_signal(signal.SIGCONT)
    d.wait(
        "n => Number(document.querySelector('#diag-list [data-key=overruns]').dataset.value) > n",
        before,
    )
    d.page.click("#diag-link")  # the header points to the panel and opens it
    assert d.page.is_visible("#diag-list [data-key=overruns]")
    row = d.text("#diag-list [data-key=overruns]")
    assert (
        "Real-time pace" in row and "data are still exact" in row and "no sample is skipped" in row
    )
    assert "overrun" not in d.text("#link-detail")
    assert "see Diagnostics" in d.text("#link-detail")
    pages = d.text("#diag-list [data-key=dropped_pages]")
    assert "recorded data" in pages and "complete" in pages
    idle(srv)


def test_last_known_state_is_greyed_with_its_age_when_the_server_is_gone(
    server_factory: Callable[..., Server], open_dash: Callable[..., Dash]
) -> None:
    s = server_factory("--speed", "5")
    d = open_dash(s, "viewer")
    with s.op() as c:
        assert c.post("/api/rig/start", json={**DAC, "duration_s": 120}).status_code == 200
    d.wait_state("running")
    assert d.text("#rig-state-age") == ""
    s.stop(signal.SIGKILL)  # the server is gone mid-run
    d.wait_health("disconnected")
    d.wait("() => document.getElementById('rig-state').dataset.lastKnown === 'true'")
    assert d.text("#rig-state-text") == "running"  # the last state it knew, not a guess
    age = "() => document.getElementById('rig-state-age').textContent"
    d.wait(f"() => /^ · last seen [1-9] s ago$/.test(({age})())")
    for sel in ("#rig-state", "#hdr-phase", "#hdr-elapsed", "#hdr-remaining"):
        assert d.page.eval_on_selector(sel, "n => getComputedStyle(n).opacity") == "0.55"
    assert d.text("#link-detail").startswith("last known: rig connected")


def test_the_run_view_says_words_not_codes(srv: Server, open_dash: Callable[..., Dash]) -> None:
    idle(srv)
    d = open_dash(srv, "operator")
    with srv.op() as c:
        spec = {**UNSTABLE_PR, "duration_s": 30, "recipe": "paper-table-iii"}
        spec = {**spec, "recipe_condition": 10, "frequency_hz": 50, "amplitude_um": 200}
        r = c.post("/api/rig/start", json=spec)
        assert r.status_code == 200, r.text
        run_id = r.json()["run"]["run_id"]
        wait_for(lambda: c.get(f"/api/runs/{run_id}").json().get("live") is False, 60)
        assert c.get(f"/api/runs/{run_id}").json()["outcome"] == "tripped"
    d.page.wait_for_selector("#trip-banner", state="visible")
    assert d.text("#trip-reason").startswith("Travel limit: ")
    open_run_view(d, run_id)
    d.page.wait_for_selector("#conformance-display, #conformance-none")
    d.page.eval_on_selector("#run-view details", "n => n.open = true")
    for sel in ("#trip-banner", "#run-view-summary", "#run-view-results", "#run-view-events"):
        text = d.page.inner_text(sel)
        assert CODE.findall(text) == [], (sel, text)
    summary = d.page.inner_text("#run-view-summary")
    assert "frequency" in summary and "50 Hz" in summary and "amplitude" in summary
    idle(srv)
