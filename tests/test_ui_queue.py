"""The queue panel and run results in the browser: a real headless Chromium against a real
``hfrr serve --speed 5`` (same set-up as tests/test_ui.py, whose fixtures and helpers it uses).

* The operator pauses the queue, queues tests from the form, reorders, removes, resumes and
  sees them run to done in the new order; "queue whole recipe" queues every condition; an
  item awaiting the operator starts after "specimens mounted".
* A viewer sees the queue, its controls disabled; nothing is sent even when forced.
* The per-run view takes the scar measurement (MWSD, WS1.4 when the recipe asks, verdicts with
  the "within reproducibility of the limit" warning, conformance table); wrong input shows its
  message and sends nothing.

Screenshots (queue.png, result.png) go where tests/test_ui.py puts its own.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

from tests import test_ui
from tests.conftest import Server, module_server, wait_for
from tests.test_ui import DAC, ENABLE_ALL_CONTROLS, Dash, idle, rig_state

# tests/test_ui.py's fixtures: the browser (Debian chromium, its launch flags), a logged-in
# dashboard page that records its requests, and the screenshot directory
browser = test_ui.browser
open_dash = test_ui.open_dash
shots = test_ui.shots

WAITING = ("queued", "awaiting_operator", "confirmed")
ENABLE_QUEUE_CONTROLS = (
    "() => document.querySelectorAll('.op-control, .queue-control')"
    ".forEach((b) => b.disabled = false)"
)
# the page's view of the queue: [{id, status, runId, outcome, text}] of a list
UI_ITEMS = """sel => [...document.querySelectorAll(sel + ' li.queue-item')].map((li) => ({
    id: li.dataset.id, status: li.dataset.status, runId: li.dataset.runId || null,
    outcome: li.dataset.outcome || null, text: li.textContent,
    link: (li.querySelector('a.q-run') || {}).textContent || null,
}))"""


srv = module_server("uiq", "--speed", "5")


def queue_state(s: Server) -> dict[str, Any]:
    with s.op() as c:
        snap: dict[str, Any] = c.get("/api/queue").json()
    return snap


def waiting(s: Server) -> list[dict[str, Any]]:
    items = [i for i in queue_state(s)["items"] if i["status"] in WAITING]
    return sorted(items, key=lambda i: i["position"])


def reset_queue(s: Server, *, paused: bool) -> None:
    """No waiting item, nothing running, the queue paused or running as asked."""
    with s.op() as c:
        c.post("/api/queue/pause")
        for item in waiting(s):
            c.delete(f"/api/queue/{item['id']}")
        idle(s)
        wait_for(lambda: queue_state(s)["current"] is None)
        if not paused:
            c.post("/api/queue/resume")


def method_count(d: Dash, method: str, prefix: str) -> int:
    return sum(1 for m, u in d.requests if m == method and urlsplit(u).path.startswith(prefix))


def ui_items(d: Dash, sel: str = "#queue-list") -> list[dict[str, Any]]:
    items: list[dict[str, Any]] = d.js(UI_ITEMS, sel)
    return items


def wait_waiting_ids(d: Dash, ids: list[str], timeout_s: float = 15.0) -> None:
    """The page lists exactly these waiting items, in this order."""
    d.wait(
        """ids => JSON.stringify([...document.querySelectorAll('#queue-list li.queue-item')]
            .filter((li) => li.dataset.status !== 'running').map((li) => li.dataset.id))
            === JSON.stringify(ids)""",
        ids,
        timeout_s,
    )


def wait_ui_count(d: Dash, n: int, timeout_s: float = 15.0) -> None:
    d.wait(
        """n => document.querySelectorAll('#queue-list li.queue-item').length === n""",
        n,
        timeout_s,
    )


def run_test(s: Server, **spec: Any) -> str:
    """Start a test by REST and wait for its end; its run id."""
    idle(s)
    with s.op() as c:
        r = c.post("/api/rig/start", json={**DAC, **spec})
        assert r.status_code == 200, r.text
        run_id: str = r.json()["run"]["run_id"]
        wait_for(lambda: c.get("/api/rig").json()["state"]["state"] not in ("starting", "running"))
        wait_for(lambda: c.get(f"/api/runs/{run_id}").json().get("live") is False)
    return run_id


def open_run_view(d: Dash, run_id: str) -> None:
    d.page.click("[data-tab=history]")
    row = f"#history-table tr[data-run-id='{run_id}']"
    d.page.wait_for_selector(row)
    d.page.click(f"{row} .view-run")
    d.wait("id => document.getElementById('run-view').dataset.runId === id", run_id)
    d.page.wait_for_selector("#run-result")


def history_round_trip(d: Dash) -> None:
    """A request the page makes after anything a click queued (Search in the history)."""
    n = sum(1 for _, u in d.requests if urlsplit(u).path == "/api/runs")
    d.page.click("#history-filters button[type=submit]")
    wait_for(lambda: sum(1 for _, u in d.requests if urlsplit(u).path == "/api/runs") > n)


# -- the queue --------------------------------------------------------------------------------


def test_operator_queues_from_the_form_reorders_removes_and_they_run_in_order(
    srv: Server, open_dash: Callable[..., Dash], shots: Path
) -> None:
    reset_queue(srv, paused=False)
    d = open_dash(srv, "operator")
    d.wait("() => document.getElementById('queue-panel').dataset.queue === 'available'")
    assert d.page.is_enabled("#queue-add-button") and d.page.is_enabled("#queue-pause")

    # pause from the panel
    d.page.click("#queue-pause")
    d.page.wait_for_selector("#queue-paused", state="visible")
    assert d.text("#queue-pause") == "Resume queue"
    assert queue_state(srv)["paused"] is True

    # the same inline validation as Start: a bad field queues nothing
    d.fill("frequency_hz", "500")
    d.page.click("#queue-add-button")
    assert "≤ 200 Hz" in d.text("#f-frequency_hz-error")
    assert "nothing was sent" in d.text("#form-error")
    d.fill("frequency_hz", "50")
    d.fill("amplitude_um", "200")

    # two short tests from the form
    d.fill("duration_s", "1")
    d.fill("sample_label", "q-A")
    d.page.click("#queue-add-button")
    wait_ui_count(d, 1)
    d.fill("sample_label", "q-B")
    d.page.click("#queue-add-button")
    wait_ui_count(d, 2)
    assert d.posts("/api/queue") == 2  # the invalid one was never sent
    items = waiting(srv)
    assert [i["spec"]["sample_label"] for i in items] == ["q-A", "q-B"]
    assert all(i["spec"]["duration_s"] == 1 for i in items)
    a, b = (i["id"] for i in items)
    wait_waiting_ids(d, [a, b])
    assert "queued" in d.text("#action-message") and "queue paused" in d.text("#action-message")
    # the first cannot move up, the last not down
    assert not d.page.is_enabled(f"#queue-list li[data-id='{a}'] .q-up")
    assert not d.page.is_enabled(f"#queue-list li[data-id='{b}'] .q-down")

    # B before A
    d.page.click(f"#queue-list li[data-id='{b}'] .q-up")
    wait_waiting_ids(d, [b, a])
    assert [i["id"] for i in waiting(srv)] == [b, a]
    assert d.posts("/api/queue/reorder") == 1

    # a third one, then removed
    d.fill("sample_label", "q-C")
    d.page.click("#queue-add-button")
    wait_ui_count(d, 3)
    c_id = waiting(srv)[-1]["id"]
    assert waiting(srv)[-1]["spec"]["sample_label"] == "q-C"
    d.page.click(f"#queue-list li[data-id='{c_id}'] .q-remove")
    wait_waiting_ids(d, [b, a])
    assert [i["id"] for i in waiting(srv)] == [b, a]
    assert method_count(d, "DELETE", "/api/queue/") == 1
    assert d.posts("/api/queue") == 3
    for item in ui_items(d):
        assert item["status"] == "queued"

    # resume: both run to done, B first
    d.page.click("#queue-pause")
    d.page.wait_for_selector("#queue-paused", state="hidden")
    d.wait(
        """ids => ids.every((id) => {
            const li = document.querySelector(`#queue-done li[data-id='${id}']`);
            return li && li.dataset.status === 'done' && li.dataset.outcome === 'completed';
        })""",
        [a, b],
        timeout_s=60,
    )
    snap = {i["id"]: i for i in queue_state(srv)["items"]}
    done = {i["id"]: i for i in ui_items(d, "#queue-done")}
    for item_id in (a, b):
        assert snap[item_id]["status"] == "done" and snap[item_id]["outcome"] == "completed"
        run_id = snap[item_id]["run_id"]
        assert run_id and done[item_id]["runId"] == run_id and done[item_id]["link"] == run_id
        assert "completed" in done[item_id]["text"]
    with srv.op() as c:
        started = {i: c.get(f"/api/runs/{snap[i]['run_id']}").json()["started_at"] for i in (a, b)}
    assert started[b] < started[a], "the reordered item ran first"
    order = [i["id"] for i in ui_items(d, "#queue-done") if i["id"] in (a, b)]
    assert order == [a, b], "finished items are listed newest first"
    wait_ui_count(d, 0)
    assert "nothing queued" in d.text("#queue-list")

    # a queued test while another runs: the running one is highlighted
    d.page.click("#queue-pause")
    d.page.wait_for_selector("#queue-paused", state="visible")
    d.fill("duration_s", "600")
    d.fill("sample_label", "q-long")
    d.page.click("#queue-add-button")
    wait_ui_count(d, 1)
    d.fill("duration_s", "2")
    d.fill("sample_label", "q-next")
    d.page.click("#queue-add-button")
    wait_ui_count(d, 2)
    long_id, next_id = (i["id"] for i in waiting(srv))
    try:
        d.page.click("#queue-pause")
        d.wait_state("running")
        d.page.wait_for_selector(f"#queue-list li.current[data-id='{long_id}']", timeout=15000)
        assert (
            d.js(
                "id => document.querySelector(`#queue-list li[data-id='${id}']`).dataset.status",
                long_id,
            )
            == "running"
        )
        d.page.click("#queue-pause")  # paused again: q-next waits for the running one
        d.page.wait_for_selector("#queue-paused", state="visible")
        d.page.wait_for_timeout(800)  # some trend for the picture
        d.page.screenshot(path=str(shots / "queue.png"), full_page=True)
    finally:
        reset_queue(srv, paused=False)
    d.wait(
        "id => !document.querySelector(`#queue-list li[data-id='${id}']`)", next_id, timeout_s=15
    )

    # a done item's run link opens that run in the history
    run_b = snap[b]["run_id"]
    d.page.click(f"#queue-done li[data-id='{b}'] a.q-run")
    d.wait("id => document.getElementById('run-view').dataset.runId === id", run_b)
    assert d.page.is_visible("#tab-history") and d.page.is_visible("#run-view")
    assert d.outside() == []


def test_viewer_sees_the_queue_but_cannot_change_it(
    srv: Server, open_dash: Callable[..., Dash]
) -> None:
    reset_queue(srv, paused=True)
    run_id = run_test(srv, duration_s=1, sample_label="viewer-run")
    with srv.op() as c:
        r = c.post("/api/queue", json={"spec": {**DAC, "duration_s": 1, "sample_label": "q-v"}})
        assert r.status_code == 200
    item_id = waiting(srv)[0]["id"]
    try:
        d = open_dash(srv, "viewer", via="url")
        d.page.wait_for_selector(f"#queue-list li[data-id='{item_id}']")
        assert "q-v" in d.text(f"#queue-list li[data-id='{item_id}']")
        assert d.page.is_visible("#queue-paused")
        controls = [
            "#queue-pause",
            "#queue-add-button",
            f"#queue-list li[data-id='{item_id}'] .q-up",
            f"#queue-list li[data-id='{item_id}'] .q-down",
            f"#queue-list li[data-id='{item_id}'] .q-remove",
        ]
        for sel in controls:
            assert not d.page.is_enabled(sel), sel
        for sel in controls:
            d.page.click(sel, force=True)
        # re-enabled by hand, the page itself still refuses to send for a viewer
        d.js(ENABLE_ALL_CONTROLS)
        d.js(ENABLE_QUEUE_CONTROLS)
        for sel in ("#queue-pause", f"#queue-list li[data-id='{item_id}'] .q-remove"):
            d.page.click(sel, force=True)
        d.page.click("#queue-add-button", force=True)
        assert "only the operator" in d.text("#queue-message")
        assert "only the operator" in d.text("#action-message")
        d.flush()
        assert method_count(d, "POST", "/api/queue") == 0
        assert method_count(d, "DELETE", "/api/queue") == 0
        assert [i["id"] for i in waiting(srv)] == [item_id]
        assert queue_state(srv)["paused"] is True

        # the viewer sees a run's result area but no entry form
        open_run_view(d, run_id)
        assert d.page.query_selector("#result-form") is None
        assert "entered by the operator" in d.text("#run-result")
        assert d.outside() == []
    finally:
        reset_queue(srv, paused=False)


def test_queue_whole_recipe_queues_every_condition(
    srv: Server, open_dash: Callable[..., Dash]
) -> None:
    reset_queue(srv, paused=True)
    d = open_dash(srv, "operator")
    bodies: list[Any] = []
    d.page.on(
        "request",
        lambda r: (
            bodies.append(r.post_data_json)
            if r.method == "POST" and urlsplit(r.url).path == "/api/queue"
            else None
        ),
    )
    # what only the server knows (the DAC has no gain "foo") comes back as a 422 on the field
    d.fill("gains", "foo=1")
    d.page.click("#queue-add-button")
    d.wait("() => document.getElementById('f-gains-error').textContent !== ''")
    assert "foo" in d.text("#f-gains-error")
    assert "refused" in d.text("#action-message")
    assert "valid list" not in d.text("#action-message") + d.text("#form-error")
    assert waiting(srv) == []
    d.fill("gains", "")

    assert d.page.is_hidden("#queue-recipe-row")
    d.page.select_option("#recipe-picker", "recipe:iso-12156-1:0")  # one condition: no button
    assert d.page.is_hidden("#queue-recipe-row")
    d.page.select_option("#recipe-picker", "recipe:paper-table-iii:0")
    d.page.wait_for_selector("#queue-recipe-row", state="visible")
    assert "16" in d.text("#queue-recipe-button")
    d.fill("sample_label", "grid fuel")
    try:
        d.page.click("#queue-recipe-button")
        wait_ui_count(d, 16)
        items = waiting(srv)
        assert len(items) == 16
        assert [i["spec"]["recipe_condition"] for i in items] == list(range(16))
        assert {i["spec"]["recipe"] for i in items} == {"paper-table-iii"}
        assert {i["spec"]["sample_label"] for i in items} == {"grid fuel"}
        assert len(bodies) == 2 and bodies[1]["condition"] == "all"
        assert bodies[1]["recipe"] == "paper-table-iii" and "spec" not in bodies[1]
        assert "16 tests" in d.text("#action-message")
        assert "16 waiting" in d.text("#queue-count")
    finally:
        reset_queue(srv, paused=False)
    wait_ui_count(d, 0)
    assert d.outside() == []


def test_item_awaiting_the_operator_starts_after_specimens_mounted(
    server_factory: Callable[..., Server], open_dash: Callable[..., Dash]
) -> None:
    s = server_factory("--speed", "5", env={"HFRR_SIM_AUTO_CONFIRM": "false"})
    d = open_dash(s, "operator")
    d.wait("() => /specimens mounted/.test(document.getElementById('queue-mode').textContent)")
    d.fill("duration_s", "1")
    d.fill("sample_label", "mount-1")
    d.page.click("#queue-add-button")
    d.page.wait_for_selector("#queue-list li[data-status='awaiting_operator']")
    li = "#queue-list li[data-status='awaiting_operator']"
    assert "awaiting operator" in d.text(li)
    item_id = d.page.get_attribute(li, "data-id")
    d.page.click(f"{li} .q-confirm")
    d.page.wait_for_selector(f"#queue-done li[data-id='{item_id}'][data-outcome='completed']")
    item = next(i for i in queue_state(s)["items"] if i["id"] == item_id)
    assert item["status"] == "done" and item["confirmed_by"] and item["run_id"]
    assert d.posts(f"/api/queue/{item_id}/confirm") == 1
    assert d.outside() == []


# -- results ----------------------------------------------------------------------------------


def test_result_of_a_run_without_recipe_mwsd_and_verdicts_bad_input_sends_nothing(
    srv: Server, open_dash: Callable[..., Dash]
) -> None:
    reset_queue(srv, paused=False)
    run_id = run_test(srv, duration_s=1, sample_label="scar-1")
    d = open_dash(srv, "operator")
    open_run_view(d, run_id)
    assert "No scar measurement" in d.text("#run-result")
    assert "No recipe" in d.text("#run-conformance")
    post_path = f"/api/runs/{run_id}/result"

    # inline checks, before anything is sent
    d.page.fill("#rf-scar_x_um", "2000")
    assert "< 2000 µm" in d.text("#rf-scar_x_um-error")
    d.page.fill("#rf-scar_x_um", "430")
    assert d.text("#rf-scar_x_um-error") == ""
    d.page.fill("#rf-scar_y_um", "410")
    d.page.fill("#rf-air_temperature_c", "23")
    d.page.fill("#rf-relative_humidity_start_pct", "101")
    assert "≤ 100 %" in d.text("#rf-relative_humidity_start_pct-error")
    d.page.fill("#rf-relative_humidity_end_pct", "52")
    d.page.click("#result-submit")
    assert "nothing was sent" in d.text("#result-form-error")
    history_round_trip(d)
    assert d.posts(post_path) == 0

    d.page.fill("#rf-relative_humidity_start_pct", "50")
    d.page.click("#result-submit")
    d.page.wait_for_selector("#result-display")
    assert d.posts(post_path) == 1
    assert d.text("#result-mwsd") == "420.0 µm"
    assert d.page.query_selector("#result-ws14") is None  # no recipe: no WS1.4
    assert d.text("#result-judged") == "MWSD 420.0 µm"
    # a run without a method is not a standard result: the reason, no pass/fail
    assert d.page.query_selector("#result-verdicts") is None
    assert "Not a standard result" in d.text("#result-not-standard")
    assert "no method" in d.text("#result-not-standard")
    assert "PASS" not in d.text("#run-result") and "FAIL" not in d.text("#run-result")
    with srv.op() as c:
        stored = c.get(post_path).json()
    assert stored["mwsd_um"] == 420 and stored["ws14_um"] is None
    assert stored["standard_result"] is False and stored["verdicts"] == []
    # the history table shows it
    row = f"#history-table tr[data-run-id='{run_id}']"
    d.wait(
        "sel => /MWSD 420 µm/.test(document.querySelector(sel + ' .result-col').textContent)", row
    )
    assert "—" in d.text(f"{row} .conformance-cell")

    # a 422 from the server goes on the field it names (or on the air temperature)
    def refuse(route: Any) -> None:
        if route.request.method != "POST":
            route.continue_()
            return
        detail = [
            {"type": "less_than", "loc": ["body", "scar_y_um"], "msg": "Input should be < 2000"},
            {"type": "value_error", "loc": ["body"], "msg": "Value error, air temperature missing"},
        ]
        route.fulfill(
            status=422, content_type="application/json", body=json.dumps({"detail": detail})
        )

    d.page.route(f"**{post_path}", refuse)
    d.page.click("#run-result details.rf-details > summary")
    assert d.page.input_value("#rf-scar_x_um") == "430"  # prefilled with the stored input
    d.page.click("#result-submit")
    d.wait("() => document.getElementById('rf-scar_y_um-error').textContent !== ''")
    assert "Input should be < 2000" in d.text("#rf-scar_y_um-error")
    assert "air temperature missing" in d.text("#rf-air_temperature_c-error")
    assert "refused by the server" in d.text("#result-form-error")
    assert d.outside() == []


def test_result_of_a_recipe_run_ws14_near_limit_warning_and_conformance(
    srv: Server, open_dash: Callable[..., Dash], shots: Path
) -> None:
    reset_queue(srv, paused=False)
    run_id = run_test(
        srv,
        amplitude_um=500,
        normal_force_n=1.96133,
        duration_s=12,
        recipe="iso-12156-1",
        recipe_condition=0,
        sample_label="fuel A",
        specimen_label="ball 17 / disc 17",
    )
    with srv.op() as c:
        wait_for(lambda: c.get(f"/api/runs/{run_id}").json().get("conformance"))
    d = open_dash(srv, "operator")
    open_run_view(d, run_id)

    # conformance: status badge, a row per parameter, "not measured" said so
    assert d.text("#conformance-status") == "incomplete"
    rows = d.js(
        """() => Object.fromEntries([...document.querySelectorAll('#conformance-table tbody tr')]
            .map((tr) => [tr.dataset.parameter, tr.textContent]))"""
    )
    assert {"frequency_hz", "amplitude_um", "fluid_temperature_c"} <= set(rows)
    assert "not measured" in rows["fluid_temperature_c"]
    assert "in band" in rows["amplitude_um"] and "490" in rows["amplitude_um"]
    row = f"#history-table tr[data-run-id='{run_id}']"
    assert d.text(f"{row} .conformance-cell") == "incomplete"

    # start and end air temperature readings this time
    d.page.select_option("#rf-air-mode", "ends")
    assert d.page.is_hidden("#rf-air_temperature_c")
    d.page.fill("#rf-scar_x_um", "370")
    d.page.fill("#rf-scar_y_um", "354")
    d.page.fill("#rf-air_temperature_start_c", "22")
    d.page.fill("#rf-air_temperature_end_c", "24")
    d.page.fill("#rf-relative_humidity_start_pct", "50")
    d.page.fill("#rf-relative_humidity_end_pct", "52")
    d.page.click("#result-submit")
    d.page.wait_for_selector("#result-display")
    with srv.op() as c:
        stored = c.get(f"/api/runs/{run_id}/result").json()
    assert stored["inputs"]["air_temperature_start_c"] == 22
    assert stored["inputs"]["air_temperature_c"] is None
    assert d.text("#result-mwsd") == "362.0 µm"
    assert d.text("#result-ws14") == f"{stored['ws14_um']:.1f} µm"
    assert d.text("#result-judged").startswith("WS1.4")
    assert d.text("#result-avp") == f"{stored['avp_kpa']:.3f} kPa"
    # a short ISO run is incomplete: not a standard result, no pass/fail (the near-limit
    # verdict lines are drawn only for a standard run; none is run in the browser yet)
    assert d.page.query_selector("#result-verdicts") is None
    assert "incomplete" in d.text("#result-not-standard")
    assert stored["standard_result"] is False and stored["verdicts"] == []
    d.wait(
        "sel => /WS1.4 360 µm/.test(document.querySelector(sel + ' .result-col').textContent)", row
    )
    d.page.wait_for_timeout(300)
    d.page.screenshot(path=str(shots / "result.png"), full_page=True)
    assert rig_state(srv)["state"]["state"] not in ("starting", "running")
    assert d.outside() == []
