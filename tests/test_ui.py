"""The browser dashboard end to end: a real headless Chromium against a real ``hfrr serve``.

Chromium is Debian's (/usr/bin/chromium) driven through Playwright's Python API (the package
only; Playwright's own browser download is never used). Playwright gives every launch a fresh
profile directory. Without chromium or playwright the module is skipped, except under CI
(``CI`` set), where that is a failure.

Screenshots go to ``$HFRR_SCREENSHOT_DIR`` when set (``docs/screenshots`` for the docs), else
to the test's temporary directory.
"""

from __future__ import annotations

import csv
import io
import os
import re
import signal
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import httpx
import pytest

from tests.conftest import CHROMIUM, CHROMIUM_FLAGS, Server, module_server, wait_for

LOCAL_HOSTS = {"127.0.0.1", "localhost", "[::1]", "::1"}
DAC = {"controller": "dac", "frequency_hz": 50, "amplitude_um": 200}
UNSTABLE_PR = {
    "controller": "pr",
    "gains": {"kp": 2e5, "ki": 1e6},
    "ramp_s": 0,
    "limits": {"travel_limit_um": 800},
}
ENABLE_ALL_CONTROLS = (
    "() => document.querySelectorAll('.op-control').forEach((b) => b.disabled = false)"
)
# records Content-Security-Policy refusals: a blocked request never reaches page.on("request")
CSP_RECORDER = """
window.__cspViolations = [];
document.addEventListener("securitypolicyviolation", (e) => {
  window.__cspViolations.push(e.blockedURI + " (" + e.violatedDirective + ")");
});
"""


def _need_browser() -> None:
    why = None
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        why = "the playwright Python package is not installed (pip install playwright)"
    if why is None and not Path(CHROMIUM).exists():
        why = f"{CHROMIUM} is missing (apt-get install -y chromium)"
    if why is not None:
        if os.environ.get("CI"):
            pytest.fail(f"browser tests need a browser: {why}")
        pytest.skip(f"browser tests skipped: {why}")


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    _need_browser()
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_FLAGS)
        yield b
        b.close()


srv = module_server("ui", "--speed", "5")


@pytest.fixture
def shots(tmp_path: Path) -> Path:
    out = Path(os.environ.get("HFRR_SCREENSHOT_DIR") or tmp_path)
    out.mkdir(parents=True, exist_ok=True)
    return out


def idle(s: Server) -> None:
    """No test running and no trip latched."""
    with s.op() as c:
        c.post("/api/rig/abort")
        c.post("/api/rig/acknowledge")
        wait_for(lambda: c.get("/api/rig").json()["state"]["state"] not in ("starting", "running"))


def rig_state(s: Server) -> dict[str, Any]:
    with s.op() as c:
        state: dict[str, Any] = c.get("/api/rig").json()
    return state


@dataclass
class Dash:
    """A dashboard page and everything it asked for."""

    page: Any
    server: Server
    requests: list[tuple[str, str]] = field(default_factory=list)  # (method, url)
    sockets: list[str] = field(default_factory=list)

    def posts(self, path: str) -> int:
        return sum(1 for m, u in self.requests if m == "POST" and urlsplit(u).path == path)

    def js(self, fn: str, arg: Any = None) -> Any:
        return self.page.evaluate(fn, arg)

    def wait(self, fn: str, arg: Any = None, timeout_s: float = 30.0) -> Any:
        """Wait until the page function ``fn`` returns something truthy."""
        return self.page.wait_for_function(fn, arg=arg, timeout=timeout_s * 1000)

    def text(self, selector: str) -> str:
        return str(self.page.text_content(selector) or "")

    def wait_state(self, state: str, timeout_s: float = 30.0) -> None:
        self.wait(
            "s => document.getElementById('rig-state-text').textContent === s", state, timeout_s
        )

    def wait_health(self, health: str, timeout_s: float = 30.0) -> None:
        self.wait("h => document.getElementById('health').dataset.health === h", health, timeout_s)

    def reveal(self, selector: str) -> None:
        """Open the closed sections (Advanced, groups) around a form field."""
        self.page.eval_on_selector(
            selector,
            "n => { for (let p = n.parentElement; p; p = p.parentElement)"
            " if (p.tagName === 'DETAILS') p.open = true; }",
        )

    def fill(self, path: str, value: str) -> None:
        selector = f"#f-{path.replace('.', '-')}"
        self.reveal(selector)
        self.page.fill(selector, value)

    def flush(self) -> None:
        """A round trip the page makes after anything a click queued: switch to History
        (which fetches /api/runs) and back. Requests a click caused are issued before it."""
        n = sum(1 for _, u in self.requests if urlsplit(u).path == "/api/runs")
        self.page.click("[data-tab=history]")
        wait_for(lambda: sum(1 for _, u in self.requests if urlsplit(u).path == "/api/runs") > n)
        self.page.click("[data-tab=live]")

    def outside(self) -> list[str]:
        hosts = [u for _, u in self.requests] + self.sockets
        bad = [u for u in hosts if urlsplit(u).scheme not in ("data", "blob")]
        bad = [u for u in bad if urlsplit(u).hostname not in LOCAL_HOSTS]
        return bad + list(self.js("() => window.__cspViolations || []"))


@pytest.fixture
def open_dash(browser: Any) -> Iterator[Callable[..., Dash]]:
    contexts: list[Any] = []

    def make(s: Server, role: str = "operator", via: str = "box") -> Dash:
        ctx = browser.new_context(viewport={"width": 1500, "height": 1100}, accept_downloads=True)
        contexts.append(ctx)
        page = ctx.new_page()
        page.set_default_timeout(30000)
        page.add_init_script(CSP_RECORDER)
        d = Dash(page, s)
        page.on("request", lambda r: d.requests.append((r.method, r.url)))
        page.on("websocket", lambda w: d.sockets.append(w.url))
        token = s.operator if role == "operator" else s.viewer
        if via == "url":
            page.goto(f"{s.base}/login?token={token}")
        else:
            page.goto(f"{s.base}/")
            page.fill("#login-token", token)
            page.click("#login-button")
        d.wait("r => document.getElementById('role-badge').dataset.role === r", role)
        d.wait("() => document.getElementById('f-frequency_hz') !== null")
        d.wait_health("connected")
        return d

    yield make
    for ctx in contexts:
        ctx.close()


def amplitude_within(d: Dash, target: float, rel: float, timeout_s: float = 60.0) -> float:
    d.wait(
        """([t, rel]) => {
            const v = parseFloat(document.getElementById('latest-amplitude').dataset.value);
            return Number.isFinite(v) && Math.abs(v / t - 1) <= rel;
        }""",
        [target, rel],
        timeout_s,
    )
    return float(d.js("() => document.getElementById('latest-amplitude').dataset.value"))


# -- without a browser ------------------------------------------------------------------------


def test_page_and_plotly_are_served_by_the_app_itself(srv: Server) -> None:
    r = httpx.get(f"{srv.base}/", timeout=10)
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    csp = r.headers["content-security-policy"]
    assert "default-src 'self'" in csp and "connect-src 'self'" in csp
    assert not re.search(r"(src|href)=\"(https?:)?//", r.text), "the page must not name a host"
    js = httpx.get(f"{srv.base}/static/plotly.min.js", timeout=10)
    assert js.status_code == 200 and "javascript" in js.headers["content-type"]
    assert len(js.content) > 1_000_000 and b"plotly.js" in js.content[:300]
    for module in ("main", "api", "ws", "plots", "form", "history", "ring", "status"):
        m = httpx.get(f"{srv.base}/static/js/{module}.js", timeout=10)
        assert m.status_code == 200 and "javascript" in m.headers["content-type"], module


def test_recipes_endpoint_lists_the_builtin_recipes(srv: Server) -> None:
    assert httpx.get(f"{srv.base}/api/recipes", timeout=10).status_code == 401
    with srv.client(srv.viewer) as c:
        recipes = c.get("/api/recipes").json()
    by_name = {r["name"]: r for r in recipes}
    assert {"iso-12156-1", "astm-d6079", "paper-table-iii"} <= set(by_name)
    astm = by_name["astm-d6079"]
    cond = astm["conditions"][0]
    assert (cond["frequency_hz"], cond["amplitude_um"], cond["duration_s"]) == (50, 500, 4500)
    assert abs(cond["normal_force_n"] - 1.96133) < 1e-9
    assert astm["unconfirmed"] and astm["notes"] and astm["standard"] == "ASTM D6079"
    assert len(by_name["paper-table-iii"]["conditions"]) >= 16


# -- in the browser ---------------------------------------------------------------------------


def test_operator_runs_a_dac_test_sees_the_target_and_stops_with_escape(
    srv: Server, open_dash: Callable[..., Dash], shots: Path
) -> None:
    idle(srv)
    d = open_dash(srv, "operator", via="box")
    assert d.page.is_enabled("#start-button")
    d.reveal("#f-controller")
    d.page.select_option("#f-controller", "dac")
    d.fill("frequency_hz", "50")
    d.fill("amplitude_um", "200")
    d.fill("duration_s", "600")
    d.fill("sample_label", "ui-e2e")
    d.page.click("#start-button")
    d.wait_state("running")
    amp = amplitude_within(d, 200.0, 0.01)
    assert abs(amp / 200.0 - 1) <= 0.01
    # the plots are drawn: three traces in the scope, eight in the trends (film % on the μ
    # row, empty here: the paper's plain sim has no contact channel), frames counted
    d.wait("() => document.querySelectorAll('#plot-scope .scatterlayer .trace').length === 3")
    d.wait("() => document.querySelectorAll('#plot-trends .scatterlayer .trace').length === 8")
    d.wait("() => window.__redraws > 10")
    assert d.js("() => window.__dashboard.plots.fast") is False  # speed 5: 20 frames/s
    d.wait("() => document.getElementById('elapsed').textContent !== '—'")
    run = rig_state(srv)["run"]
    assert run["spec"]["sample_label"] == "ui-e2e" and run["spec"]["duration_s"] == 600
    assert d.text("#run-id") == run["run_id"]
    d.page.wait_for_timeout(500)  # let the trend window fill a little for the picture
    # (dashboard-running.png is the heated fluid test's, tests/test_ui_lubricity.py)
    d.page.screenshot(path=str(shots / "dashboard-plain-sim.png"), full_page=True)

    d.page.keyboard.press("Escape")
    d.wait_state("stopped")
    end = rig_state(srv)
    assert end["state"]["state"] == "stopped" and end["state"]["reason"] == "operator_stop"
    assert d.posts("/api/rig/start") == 1
    assert d.posts("/api/rig/stop") == 1
    assert "stopped" in d.text("#run-outcome").lower()
    assert d.page.is_enabled("#start-button") and not d.page.is_enabled("#stop-button")
    assert d.outside() == []


def test_history_lists_the_run_with_both_csvs_and_its_plots(
    srv: Server, open_dash: Callable[..., Dash], shots: Path
) -> None:
    idle(srv)
    d = open_dash(srv, "operator")
    d.fill("duration_s", "3")
    d.fill("sample_label", "ui-history")
    d.page.click("#start-button")
    d.wait_state("completed", timeout_s=60)
    run_id = rig_state(srv)["run"]["run_id"]

    d.page.click("[data-tab=history]")
    row = f"#history-table tr[data-run-id='{run_id}']"
    d.page.wait_for_selector(row)
    assert d.page.get_attribute(row, "data-outcome") == "completed"
    d.page.select_option("#history-filters select[name=outcome]", "completed")
    d.page.click("#history-filters button[type=submit]")
    d.page.wait_for_selector(row)
    d.page.click(f"{row} .view-run")
    d.wait("() => Number(document.getElementById('run-view-plots').dataset.points) > 10")
    d.wait("() => document.querySelectorAll('#run-view-plots .scatterlayer .trace').length === 8")
    d.page.screenshot(path=str(shots / "history.png"), full_page=True)

    with d.page.expect_download() as info:
        d.page.click(f"{row} a.csv-cycles")
    text = Path(info.value.path()).read_text()
    lines = [ln for ln in text.splitlines() if ln and not ln.startswith("#")]
    header = next(csv.reader(io.StringIO(lines[0])))
    assert "amplitude_um" in header and len(lines) > 50  # 3 s at 50 Hz: ~150 cycles

    href = d.page.get_attribute(f"{row} a.csv-samples", "href")
    assert href and "decimate=" in href
    cookies = {c["name"]: c["value"] for c in d.page.context.cookies()}
    r = httpx.get(f"{srv.base}{href}", cookies=cookies, timeout=30)
    assert r.status_code == 200
    sample_lines = [ln for ln in r.text.splitlines() if ln and not ln.startswith("#")]
    assert len(sample_lines) > 100
    assert d.outside() == []


def test_viewer_sees_the_run_but_cannot_start_stop_or_abort(
    srv: Server, open_dash: Callable[..., Dash], shots: Path
) -> None:
    idle(srv)
    with srv.op() as c:
        assert c.post("/api/rig/start", json={**DAC, "duration_s": 600}).status_code == 200
    try:
        d = open_dash(srv, "viewer", via="url")
        amplitude_within(d, 200.0, 0.01)  # the viewer sees the live data
        for sel in ("#start-button", "#stop-button", "#abort-button", "#recipe-picker"):
            assert not d.page.is_enabled(sel), sel
        assert d.js("() => document.getElementById('spec-fields').disabled") is True
        assert d.page.is_visible("#viewer-note")
        d.page.wait_for_timeout(300)
        d.page.screenshot(path=str(shots / "viewer.png"), full_page=True)

        # disabled controls do nothing when clicked by force; Escape sends no stop; and with
        # the buttons re-enabled by hand, the page itself still refuses to send for a viewer
        for sel in ("#start-button", "#stop-button", "#abort-button"):
            d.page.click(sel, force=True)
        d.page.keyboard.press("Escape")
        for sel in ("#start-button", "#stop-button", "#abort-button"):
            d.js(ENABLE_ALL_CONTROLS)
            d.page.click(sel, force=True)
        d.flush()
        assert d.posts("/api/rig/start") == 0
        assert d.posts("/api/rig/stop") == 0
        assert d.posts("/api/rig/abort") == 0
        assert rig_state(srv)["state"]["state"] == "running"
        assert "only the operator" in d.text("#action-message")
        assert d.outside() == []
    finally:
        idle(srv)


def test_out_of_bounds_value_shows_its_message_and_sends_nothing(
    srv: Server, open_dash: Callable[..., Dash]
) -> None:
    idle(srv)
    d = open_dash(srv, "operator")
    # the form follows the schema: bounds and units come from /api/spec/schema
    assert d.page.get_attribute("#f-frequency_hz", "max") == "200"
    assert d.page.get_attribute("#f-frequency_hz", "min") == "1"
    assert "(Hz)" in d.text("label[for=f-frequency_hz]")
    assert "(µm)" in d.text("label[for=f-limits-travel_limit_um]")

    d.fill("frequency_hz", "500")
    assert "≤ 200 Hz" in d.text("#f-frequency_hz-error")  # inline, before anything is sent
    d.page.click("#start-button")
    d.fill("amplitude_um", "0")
    assert "> 0 µm" in d.text("#f-amplitude_um-error")
    d.fill("amplitude_um", "200")
    d.page.click("#start-button")
    d.flush()
    assert d.posts("/api/rig/start") == 0
    assert "nothing was sent" in d.text("#form-error")
    assert rig_state(srv)["state"]["state"] not in ("starting", "running")

    # a rule across fields (travel limit > 1.05 x amplitude) is checked too
    d.fill("frequency_hz", "50")
    assert d.text("#f-frequency_hz-error") == ""
    d.page.click("details.group:has(#f-limits-travel_limit_um) > summary")
    d.fill("limits.travel_limit_um", "150")
    d.page.click("#start-button")
    d.flush()
    assert "1.05" in d.text("#f-limits-travel_limit_um-error")
    assert d.posts("/api/rig/start") == 0

    # once valid, exactly one start goes out (so the counting above can see one)
    d.fill("limits.travel_limit_um", "1000")
    d.fill("duration_s", "600")
    d.page.click("#start-button")
    d.wait_state("running")
    assert d.posts("/api/rig/start") == 1
    d.page.click("#abort-button")
    d.wait_state("aborted")
    assert d.outside() == []


def test_trip_banner_shows_reason_and_values_until_acknowledged(
    srv: Server, open_dash: Callable[..., Dash], shots: Path
) -> None:
    idle(srv)
    d = open_dash(srv, "operator")
    d.reveal("#f-controller")
    d.page.select_option("#f-controller", UNSTABLE_PR["controller"])
    d.fill("gains", "kp=2e5, ki=1e6")
    d.fill("ramp_s", "0")
    d.fill("duration_s", "60")
    d.page.click("details.group:has(#f-limits-travel_limit_um) > summary")
    d.fill("limits.travel_limit_um", "800")
    d.page.click("#start-button")
    d.page.wait_for_selector("#trip-banner", state="visible", timeout=60000)
    reason = d.text("#trip-reason")  # in words, with the values
    assert reason.startswith("Travel limit: ") and reason.endswith("reached, limit 800 µm")
    values = d.text("#trip-values")
    assert "Position" in values and "Limit" in values and "800 µm" in values
    d.wait_health("tripped")
    d.wait_state("tripped")
    assert not d.page.is_enabled("#start-button") and d.page.is_enabled("#ack-button")
    spec = rig_state(srv)["run"]["spec"]
    assert spec["gains"] == UNSTABLE_PR["gains"] and spec["limits"]["travel_limit_um"] == 800
    d.page.screenshot(path=str(shots / "trip-banner.png"), full_page=True)

    d.page.click("#ack-button")
    d.wait_state("idle")
    d.page.wait_for_selector("#trip-banner", state="hidden")
    d.wait_health("connected")
    assert d.page.is_enabled("#start-button")
    assert d.posts("/api/rig/acknowledge") == 1
    assert d.outside() == []


def test_page_reconnects_by_itself_after_a_server_restart(
    server_factory: Callable[..., Server],
    open_dash: Callable[..., Dash],
    tmp_path: Path,
    shots: Path,
) -> None:
    first = server_factory("--speed", "5", data_dir=tmp_path / "restart")
    d = open_dash(first, "operator", via="url")
    first.stop()
    d.wait_health("disconnected")
    d.wait("() => /reconnecting/.test(document.getElementById('notice').textContent)")
    assert d.page.is_visible("#notice")
    d.page.screenshot(path=str(shots / "reconnecting.png"), full_page=False)
    second = server_factory("--speed", "5", data_dir=tmp_path / "restart", port=first.port)
    d.wait_health("connected", timeout_s=60)
    d.wait("() => /Reconnected/.test(document.getElementById('notice').textContent)")
    # same cookie, same role, live again: the rig's samples arrive on the new connection
    assert d.text("#role-badge") == "operator"
    frames = int(d.js("() => window.__redraws"))
    d.wait("n => window.__redraws > n", frames)
    assert len([u for u in d.sockets if u.endswith("/ws")]) >= 2
    assert second.proc.poll() is None
    assert d.outside() == []


def test_health_turns_stale_when_heartbeats_stop(
    server_factory: Callable[..., Server], open_dash: Callable[..., Dash]
) -> None:
    s = server_factory("--speed", "5")
    d = open_dash(s, "viewer", via="url")
    s.proc.send_signal(signal.SIGSTOP)  # the server freezes: socket open, nothing arrives
    try:
        d.wait_health("stale", timeout_s=9)  # > 3 s without a heartbeat, before the 10 s reopen
        assert "no heartbeat" in d.text("#health-text")
    finally:
        s.proc.send_signal(signal.SIGCONT)
    d.wait_health("connected")
    assert d.outside() == []


def test_the_page_asks_nothing_outside_localhost(
    srv: Server, open_dash: Callable[..., Dash]
) -> None:
    idle(srv)
    d = open_dash(srv, "operator")
    d.page.select_option("#recipe-picker", index=1)  # a recipe fills the form
    d.wait("() => document.getElementById('f-recipe').value !== ''")
    assert not d.page.is_hidden("#recipe-info")
    assert "not yet confirmed" in d.text("#recipe-info").lower()
    has_condition = d.page.query_selector("#f-recipe_condition") is not None
    if has_condition:  # TestSpec.recipe_condition, where the scheduling work added it
        assert d.page.input_value("#f-recipe_condition") == "0"
    d.page.select_option("#recipe-picker", "recipe:paper-table-iii:15")  # the paper's grid
    assert d.page.input_value("#f-frequency_hz") == "60"
    assert d.page.input_value("#f-amplitude_um") == "250"
    assert d.page.input_value("#f-recipe") == "paper-table-iii"
    d.page.select_option("#recipe-picker", "")  # custom: no recipe
    assert d.page.input_value("#f-recipe") == ""
    if has_condition:
        assert d.page.input_value("#f-recipe_condition") == ""
    d.page.click("[data-tab=history]")
    d.page.click("[data-tab=live]")
    d.wait("() => window.Plotly !== undefined && window.__redraws > 0")
    paths = {urlsplit(u).path for _, u in d.requests}
    assert {"/", "/static/plotly.min.js", "/static/js/main.js", "/api/spec/schema"} <= paths
    assert d.sockets and all(urlsplit(u).hostname in LOCAL_HOSTS for u in d.sockets)
    assert d.outside() == []
