"""The lab page and the run comparison in a real headless Chromium (Playwright driving
/usr/bin/chromium, as tests/test_ui.py): three runs overlaid, the control chart with both
reference fluids, an overdue calibration warning at the next standard start."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import pytest

from tests.conftest import CHROMIUM, CHROMIUM_FLAGS, Server, module_server, wait_for
from tests.test_ui import _need_browser
from tests.test_verification import SCAR, finish, iso_spec

LOCAL = {"127.0.0.1", "localhost"}


srv = module_server("ui-lab", "--speed", "max", "--rig-id", "rig-ui")


@pytest.fixture(scope="module")
def page(srv: Server) -> Iterator[tuple[Any, list[str]]]:
    _need_browser()
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_FLAGS)
        ctx = b.new_context(viewport={"width": 1400, "height": 1000})
        p = ctx.new_page()
        p.set_default_timeout(30000)
        urls: list[str] = []
        p.on("request", lambda r: urls.append(r.url))
        p.goto(f"{srv.base}/login?token={srv.operator}")
        yield p, urls
        ctx.close()
        b.close()


def shots() -> Path:
    out = Path(os.environ.get("HFRR_SCREENSHOT_DIR") or "/tmp/hfrr-ui-lab")
    out.mkdir(parents=True, exist_ok=True)
    return out


def run(c: Any, spec: dict[str, Any]) -> str:
    r = c.post("/api/rig/start", json=spec)
    assert r.status_code == 200, r.text
    run_id: str = r.json()["run"]["run_id"]
    assert finish(c, run_id)["outcome"] == "completed"
    return run_id


def test_three_runs_compared_in_chromium(srv: Server, page: tuple[Any, list[str]]) -> None:
    p, urls = page
    base = {"controller": "dac", "frequency_hz": 50, "ramp_s": 0.2, "duration_s": 20}
    with srv.op() as c:
        ids = [
            run(c, {**base, "amplitude_um": 150, "fluid": "ulsd", "sample_label": "ULSD"}),
            run(
                c,
                {
                    **base,
                    "amplitude_um": 200,
                    "fluid": "ulsd-additive",
                    "sample_label": "ULSD + additive",
                },
            ),
            run(c, {**base, "amplitude_um": 250, "fluid": "b7", "sample_label": "B7"}),
        ]
    p.goto(f"{srv.base}/")
    p.click("[data-tab=history]")
    p.wait_for_selector(".compare-pick")
    for run_id in ids:
        p.check(f".compare-pick[value='{run_id}']")
    href = p.get_attribute("#history-compare", "href")
    assert href == f"/compare?runs={','.join(ids)}"
    p.goto(f"{srv.base}{href}")
    p.wait_for_function("() => document.body.dataset.compared === '3'")
    for div in ("cmp-mu", "cmp-film", "cmp-temp", "cmp-amp"):
        n = p.evaluate(f"() => document.getElementById('{div}').data.length")
        names = p.evaluate(f"() => document.getElementById('{div}').data.map(t => t.name)")
        assert n == 3 and names == ids
    heads = p.eval_on_selector_all("#cmp-table thead th", "ths => ths.map(t => t.textContent)")
    assert heads == ["", *ids]
    samples = p.eval_on_selector_all(
        "#cmp-table tbody tr:nth-child(5) td", "t => t.map(x => x.textContent)"
    )
    assert samples == ["ULSD", "ULSD + additive", "B7"]
    p.wait_for_timeout(500)
    p.screenshot(path=str(shots() / "compare.png"), full_page=True)
    assert all(urlsplit(u).hostname in LOCAL for u in urls if not u.startswith("data:"))


def test_lab_page_chart_and_overdue_calibration(srv: Server, page: tuple[Any, list[str]]) -> None:
    p, urls = page
    with srv.op() as c:
        for fluid, scar in (("reference-high", 262), ("reference-low", 655)):
            run_id = run(c, iso_spec(fluid, verification=True, duration_s=3))
            r = c.post(
                f"/api/runs/{run_id}/result", json={**SCAR, "scar_x_um": scar, "scar_y_um": scar}
            )
            assert r.status_code == 200
            assert c.post("/api/lab/verifications", json={"run_id": run_id}).json()["passed"]
        for kind, pts in (
            ("stroke", [{"reference": 500, "measured": 502}]),
            ("friction", [{"reference": 1.0, "measured": 1.005}]),
            (
                "temperature",
                [{"reference": 25, "measured": 25.2}, {"reference": 60, "measured": 60.4}],
            ),
        ):
            assert c.post("/api/lab/calibrations", json={"kind": kind, "points": pts}).json()[
                "passed"
            ]
        load = {"kind": "load", "points": [{"reference": 1.96133, "measured": 1.96}]}
        c.post(
            "/api/lab/calibrations", json={**load, "date": "2024-02-01", "due_date": "2025-02-01"}
        )
    p.goto(f"{srv.base}/lab")
    p.wait_for_selector(".rig-card[data-rig='rig-ui'][data-stale='false']")
    p.wait_for_function("() => document.getElementById('lab-chart').dataset.points === '2'")
    fluids = p.get_attribute("#lab-chart", "data-fluids")
    assert fluids == "reference-high,reference-low"
    problems = p.text_content(".rig-card[data-rig='rig-ui'] .rig-problems") or ""
    assert "load calibration overdue since 2025-02-01" in problems
    assert p.locator("#lab-calibrations tbody tr").count() == 4
    # the next standard start, from the page's own session: it warns, the overview shows it
    answer = p.evaluate(
        """async (spec) => {
            const r = await fetch('/api/rig/start', {method: 'POST', credentials: 'same-origin',
                headers: {'Content-Type': 'application/json'}, body: JSON.stringify(spec)});
            return {status: r.status, body: await r.json()};
        }""",
        iso_spec("reference-high", duration_s=30),
    )
    assert answer["status"] == 200
    assert any("load calibration overdue" in w for w in answer["body"]["warnings"])
    p.wait_for_selector(".rig-card[data-rig='rig-ui'] .rig-warnings")
    warned = p.text_content(".rig-card[data-rig='rig-ui'] .rig-warnings") or ""
    assert "load calibration overdue" in warned
    p.wait_for_function(
        "() => ['heating', 'stabilising', 'starting', 'running'].includes("
        "document.querySelector(\".rig-card[data-rig='rig-ui']\").dataset.state)"
    )
    p.screenshot(path=str(shots() / "lab.png"), full_page=True)
    with srv.op() as c:  # at --speed max the 30 s run may be over before the abort
        c.post("/api/rig/abort")
        wait_for(lambda: c.get("/api/rig").json()["state"]["state"] in ("aborted", "completed"))
    assert all(urlsplit(u).hostname in LOCAL for u in urls if not u.startswith("data:"))


def test_overdue_calibration_warns_on_the_dashboard(
    srv: Server, page: tuple[Any, list[str]]
) -> None:
    p, urls = page
    with srv.op() as c:
        load = {"kind": "load", "points": [{"reference": 1.96133, "measured": 1.96}]}
        r = c.post(
            "/api/lab/calibrations", json={**load, "date": "2024-02-01", "due_date": "2025-02-01"}
        )
        assert r.status_code == 200, r.text
    p.goto(f"{srv.base}/")
    # (the banner may already show the previous test's warned run: this rig's last run)
    p.wait_for_selector("#calibration-banner", state="attached")
    # the next standard start (here from the page's own session): the websocket's
    # calibration_warning message puts up the banner in words
    answer = p.evaluate(
        """async (spec) => {
            const r = await fetch('/api/rig/start', {method: 'POST', credentials: 'same-origin',
                headers: {'Content-Type': 'application/json'}, body: JSON.stringify(spec)});
            return {status: r.status, body: await r.json()};
        }""",
        iso_spec("reference-high", duration_s=30, fluid_temperature_c=None),
    )
    assert answer["status"] == 200, answer
    run_id = answer["body"]["run"]["run_id"]
    p.wait_for_selector(f"#calibration-banner[data-run='{run_id}']:not([hidden])")
    text = p.text_content("#calibration-banner") or ""
    assert f"Calibration warning: Run {run_id} started although this rig is not fully" in text
    assert "Load calibration overdue since 2025-02-01" in text
    assert p.get_attribute("#calibration-banner", "data-run") == run_id
    p.screenshot(path=str(shots() / "calibration-warning.png"))
    # a page opened after the start gets the warnings of its run from the lab status
    p.reload()
    p.wait_for_selector("#calibration-banner:not([hidden])")
    assert "Load calibration overdue since 2025-02-01" in (
        p.text_content("#calibration-banner") or ""
    )
    assert p.get_attribute("#calibration-banner", "data-run") == run_id
    with srv.op() as c:  # at --speed max the run may have completed already
        c.post("/api/rig/abort")
        ended = ("aborted", "completed", "tripped")
        wait_for(lambda: c.get("/api/rig").json()["state"]["state"] in ended)
        # after the previous test's abort during heating the sim trips link_lost at the
        # next start (a bug outside the gate); the banner came all the same
        if c.get("/api/rig").json()["state"]["state"] == "tripped":
            c.post("/api/rig/acknowledge")
    p.click("#calibration-banner .calibration-dismiss")
    assert p.is_hidden("#calibration-banner")
    assert all(urlsplit(u).hostname in LOCAL for u in urls if not u.startswith("data:"))
