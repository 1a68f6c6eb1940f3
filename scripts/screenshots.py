"""Take the documentation's screenshots from the current UI: ``docs/screenshots/*.png``.

Starts a real ``hfrr serve`` (simulated rig, ``--speed max``) in a temporary data directory,
adds a named operator with ``hfrr user add``, and drives Debian's Chromium (Playwright) at
1366×768, a common laptop screen, through an operator's day: the login page, an ISO 12156-1
test from the method to the report (heating, running, completed, the scar result), the
history, the queue, a plain-sim run, a trip, the viewer's page, the comparison and lab pages,
and the page while the server is gone. Page 1 of the PDF report is rendered with pdftoppm
(poppler-utils) when it is installed.

    PYTHONPATH=. .venv/bin/python scripts/screenshots.py [--out docs/screenshots]

It takes 2-4 minutes (the full 75-minute ISO test at ``--speed max`` is most of it). The
last line is ``key=value`` figures: shots taken and wall time.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any
from urllib.parse import unquote

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from tests.conftest import CHROMIUM, CHROMIUM_FLAGS, Server, start_server, wait_for  # noqa: E402

HFRR = (sys.executable, "-m", "server.cli")
#: page 1 of the PDF at 80 dpi (an A4 page 662×935 px)
PDFTOPPM = ("pdftoppm", "-png", "-r", "80", "-f", "1", "-l", "1", "-singlefile")
VIEWPORT = {"width": 1366, "height": 768}
OPERATOR = "Alice Martin"
IDS = {"sample_label": "DF-2026-0412", "specimen_ball": "BALL-B117", "specimen_disc": "DISC-D044"}
DAC = {"controller": "dac", "frequency_hz": 50, "amplitude_um": 200, "duration_s": 600}
UNSTABLE_PR = {
    "controller": "pr",
    "frequency_hz": 50,
    "amplitude_um": 200,
    "gains": {"kp": 2e5, "ki": 1e6},
    "ramp_s": 0,
    "limits": {"travel_limit_um": 800},
    "sample_label": "tuning-check",
}


def add_user(s: Server, name: str, role: str) -> str:
    """``hfrr user add NAME --role ROLE``: the token from the login URL it prints."""
    d = str(s.data_dir)
    out = subprocess.run(
        [*HFRR, "user", "add", name, "--role", role, "--url", s.base, "--data-dir", d],
        capture_output=True,
        text=True,
        check=True,
        env={**os.environ, "PYTHONPATH": str(REPO)},
    ).stdout
    return unquote(out.strip().split("token=", 1)[1])


class Shots:
    def __init__(self, out: Path) -> None:
        self.out = out
        self.taken: list[str] = []

    def page(self, page: Any, name: str, settle_ms: int = 400) -> None:
        page.wait_for_timeout(settle_ms)  # let plotly finish its frame
        page.screenshot(path=str(self.out / name))
        self.taken.append(name)
        print(f"  {name}", flush=True)


def wait_js(page: Any, fn: str, timeout_s: float = 60.0) -> None:
    page.wait_for_function(fn, timeout=timeout_s * 1000)


def wait_state(page: Any, state: str, timeout_s: float = 60.0) -> None:
    wait_js(
        page,
        f"() => document.getElementById('rig-state-text').textContent === '{state}'",
        timeout_s,
    )


def login(ctx: Any, s: Server, token: str) -> Any:
    page = ctx.new_page()
    page.set_default_timeout(60000)
    page.goto(f"{s.base}/login?token={token}")
    wait_js(page, "() => document.getElementById('health').dataset.health === 'connected'")
    wait_js(page, "() => document.querySelector('#recipe-picker option[value^=\"recipe:iso\"]')")
    return page


def iso_test(page: Any, shots: Shots) -> str:
    """The operator's ISO 12156-1 test, method to result; returns the run id."""
    page.select_option("#recipe-picker", "recipe:iso-12156-1:0")
    for name, value in IDS.items():
        page.fill(f"#f-{name}", value)
    page.check("#f-checklist-give")
    page.fill("#f-checklist-fluid_volume_ml", "2.0")
    page.check("#f-checklist-specimens_cleaned")
    page.check("#f-checklist-specimens_mounted")
    page.fill("#f-checklist-lab_rh_pct", "45")
    page.eval_on_selector(".control-body", "n => { n.scrollTop = 0; }")
    shots.page(page, "dashboard-method.png")
    page.eval_on_selector(".control-body", "n => { n.scrollTop = n.scrollHeight; }")
    page.click("#start-button")
    wait_js(page, "() => window.__dashboard.status.stateName === 'heating'")
    wait_js(page, "() => window.__dashboard.plots.slow.length > 20")
    shots.page(page, "dashboard-heating.png")
    wait_state(page, "running", 180)
    wait_js(page, "() => window.__dashboard.plots.cycles.length > 400")
    shots.page(page, "dashboard-running.png")
    wait_state(page, "completed", 600)
    wait_js(page, "() => !document.getElementById('run-next').hidden")
    shots.page(page, "dashboard-completed.png")
    run_id = str(page.text_content("#run-id"))
    page.click("#run-next-link")
    page.wait_for_selector("#result-form")
    page.fill("#rf-scar_x_um", "262")
    page.fill("#rf-scar_y_um", "248")
    page.click("#result-submit")
    page.wait_for_selector("#run-result .verdict")
    page.eval_on_selector("#run-view-results", "n => n.scrollIntoView({block: 'start'})")
    shots.page(page, "result.png")
    wait_js(page, "() => Number(document.getElementById('run-view-bath').dataset.points) > 100")
    page.eval_on_selector("#run-view-bath", "n => n.scrollIntoView({block: 'start'})")
    shots.page(page, "history-lubricity.png", 800)
    page.eval_on_selector("#tab-history", "n => { n.scrollTop = 0; }")
    shots.page(page, "history.png")
    return run_id


def report(ctx: Any, s: Server, run_id: str, shots: Shots, tmp: Path) -> None:
    page = ctx.new_page()
    page.goto(f"{s.base}/api/runs/{run_id}/report")
    shots.page(page, "report-page.png")
    pdf = page.request.get(f"{s.base}/api/runs/{run_id}/report.pdf")
    page.close()
    if shutil.which("pdftoppm") is None:
        print("  report.png not redone: pdftoppm (poppler-utils) is not installed")
        return
    (tmp / "report.pdf").write_bytes(pdf.body())
    subprocess.run(
        [*PDFTOPPM, str(tmp / "report.pdf"), str(shots.out / "report")],
        check=True,
    )
    shots.taken.append("report.png")
    print("  report.png", flush=True)


def queue_and_plain_sim(page: Any, s: Server, shots: Shots) -> str:
    """A paused queue with tests waiting, then a plain-sim DAC run; returns its run id."""
    page.click("[data-tab=live]")
    with s.op() as c:
        c.post("/api/queue/pause")
        for n, amp in enumerate((100, 150, 250), 1):
            spec = {**DAC, "amplitude_um": amp, "duration_s": 30, "sample_label": f"Q-{n}"}
            c.post("/api/queue", json={"spec": spec, "operator": OPERATOR})
        iso = {"recipe": "iso-12156-1", "sample_label": "DF-2026-0413", "operator": OPERATOR}
        c.post("/api/queue", json=iso)
    wait_js(page, "() => document.querySelectorAll('#queue-list .queue-item').length >= 4")
    shots.page(page, "queue.png")
    with s.op() as c:
        for item in c.get("/api/queue").json()["items"]:
            c.delete(f"/api/queue/{item['id']}")
        c.post("/api/queue/resume")
        run_id = c.post("/api/rig/start", json={**DAC, "sample_label": "plain-sim"}).json()
    wait_state(page, "running")
    wait_js(page, "() => window.__dashboard.plots.cycles.length > 300")
    shots.page(page, "dashboard-plain-sim.png")
    with s.op() as c:
        c.post("/api/rig/stop")
    wait_state(page, "stopped")
    return str(run_id["run"]["run_id"])


def fluid_runs(s: Server) -> list[str]:
    """Two 10-minute heated runs at the ISO set points on other fluids (for the comparison)."""
    ids = []
    heated = {"frequency_hz": 50, "amplitude_um": 500, "normal_force_n": 1.961, "duration_s": 600}
    with s.op() as c:
        for fluid in ("reference-low", "ulsd-additive"):
            spec = {**heated, "fluid_temperature_c": 60, "fluid": fluid, "sample_label": fluid}
            ids.append(str(c.post("/api/rig/start", json=spec).json()["run"]["run_id"]))
            wait_for(lambda: c.get("/api/rig").json()["state"]["state"] == "completed", 120)
    return ids


def trip(page: Any, s: Server, shots: Shots) -> None:
    with s.op() as c:
        c.post("/api/rig/start", json=UNSTABLE_PR)
    page.wait_for_selector("#trip-banner", state="visible", timeout=60000)
    shots.page(page, "trip-banner.png")
    with s.op() as c:
        c.post("/api/rig/acknowledge")


def take(out: Path) -> list[str]:
    from playwright.sync_api import sync_playwright

    out.mkdir(parents=True, exist_ok=True)
    shots = Shots(out)
    with tempfile.TemporaryDirectory(prefix="hfrr-shots-") as tmp_name:
        tmp = Path(tmp_name)
        s = start_server(tmp / "data", "--speed", "max")
        try:
            token = add_user(s, OPERATOR, "operator")
            viewer = add_user(s, "Ben Okafor", "viewer")
            with sync_playwright() as pw:
                browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_FLAGS)
                ctx = browser.new_context(viewport=VIEWPORT, accept_downloads=True)
                first = ctx.new_page()
                first.goto(f"{s.base}/")
                first.wait_for_selector("#login-form", state="visible")
                shots.page(first, "login.png")
                first.close()
                page = login(ctx, s, token)
                iso_run = iso_test(page, shots)
                report(ctx, s, iso_run, shots, tmp)
                queue_and_plain_sim(page, s, shots)
                trip(page, s, shots)
                others = fluid_runs(s)
                vctx = browser.new_context(viewport=VIEWPORT)
                vpage = login(vctx, s, viewer)
                shots.page(vpage, "viewer.png", 800)
                vpage.goto(f"{s.base}/compare?runs={','.join([iso_run, *others])}")
                wait_js(vpage, "() => document.querySelectorAll('.js-plotly-plot').length > 0")
                shots.page(vpage, "compare.png", 1000)
                vpage.goto(f"{s.base}/lab")
                vpage.wait_for_load_state("networkidle")
                shots.page(vpage, "lab.png", 800)
                vctx.close()
                s.stop()  # the server gone: the page says so and keeps trying
                wait_js(
                    page,
                    "() => document.getElementById('health').dataset.health === 'disconnected'",
                    30,
                )
                shots.page(page, "reconnecting.png")
                ctx.close()
                browser.close()
        finally:
            s.stop()
    return shots.taken


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=REPO / "docs" / "screenshots")
    args = ap.parse_args()
    t0 = time.monotonic()
    taken = take(args.out)
    print(f"shots={len(taken)} wall_s={time.monotonic() - t0:.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
