"""The operator's whole ISO 12156-1 test in the browser (issue 14), on a laptop-sized screen.

A named operator (``hfrr user add "Alice Martin" --role operator``) logs in with the token
the command printed, and at 1366×768 runs ISO 12156-1 on the simulated rig started with
``--speed max`` touching only the method, the IDs (sample, ball and disc specimen), the
checklist and Start; waits for the end; enters the scar (x, y) in the run's view, whose
ambient readings come pre-filled from the rig's record; opens the printable report and
downloads the PDF. At every step Start, Stop, the rig state and the time left must lie
inside the viewport and be the element drawn at their centre (not clipped or covered), and
the page itself must not scroll (only the form and the right-hand pane do).
The PDF's text, read back with pypdf, holds the run id, the sample ID, the operator's name
from the login, the MWSD and a verdict against each fuel specification.

The full 75-minute test at ``--speed max`` is the one slow part (about 40 s here).
"""

from __future__ import annotations

import io
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any
from urllib.parse import unquote, urlsplit

import pytest
from pypdf import PdfReader

from tests.conftest import Server, module_server
from tests.test_ui import CSP_RECORDER, Dash, browser, idle  # noqa: F401 (browser: fixture)

VIEWPORT = {"width": 1366, "height": 768}
OPERATOR = "Alice Martin"
IDS = {"sample_label": "DF-2026-0412", "specimen_ball": "BALL-B117", "specimen_disc": "DISC-D044"}
#: What the operator reads off the microscope (µm): inputs, the verdicts come from the server.
SCAR = {"scar_x_um": "262", "scar_y_um": "248"}
#: The controls and readouts that must stay on screen: Start, Stop, the state, the time left.
HFRR = (sys.executable, "-m", "server.cli")
ON_SCREEN = ("#start-button", "#stop-button", "#rig-state", "#hdr-remaining")

BOXES = """(sels) => sels.map((sel) => {
  const n = document.querySelector(sel);
  const r = n.getBoundingClientRect();
  const x = r.left + r.width / 2, y = r.top + r.height / 2;
  const hit = document.elementFromPoint(x, y);
  return { sel, left: r.left, top: r.top, right: r.right, bottom: r.bottom,
           drawn: hit !== null && (hit === n || n.contains(hit)),
           vw: window.innerWidth, vh: window.innerHeight,
           pageScroll: document.scrollingElement.scrollHeight - window.innerHeight };
})"""


srv_max = module_server("ui-iso-operator", "--speed", "max", name="srv_max")


def add_user(s: Server, name: str) -> str:
    """``hfrr user add NAME --role operator``: the token from the login URL it prints."""
    d = str(s.data_dir)
    done = subprocess.run(
        [*HFRR, "user", "add", name, "--role", "operator", "--url", s.base, "--data-dir", d],
        capture_output=True,
        text=True,
        check=False,
        env={**os.environ},
    )
    assert done.returncode == 0, done.stderr
    out = done.stdout
    assert out.startswith(f"{name} (operator): {s.base}/login?token="), out
    return unquote(out.strip().split("token=", 1)[1])


class Steps:
    """Bounding boxes of the ON_SCREEN elements at each named step."""

    def __init__(self, d: Dash) -> None:
        self.d = d
        self.seen: dict[str, list[dict[str, Any]]] = {}
        self.t0 = time.monotonic()
        self.at: dict[str, float] = {}  # s since the first step (printed, never asserted)

    def check(self, step: str) -> None:
        boxes = self.d.js(BOXES, list(ON_SCREEN))
        self.seen[step] = boxes
        self.at[step] = time.monotonic() - self.t0
        for b in boxes:
            inside = (
                b["left"] >= 0
                and b["top"] >= 0
                and b["right"] <= b["vw"]
                and b["bottom"] <= b["vh"]
                and b["right"] > b["left"]
                and b["bottom"] > b["top"]
            )
            assert inside and b["drawn"], f"{step}: {b['sel']} not on screen: {b}"
            assert b["pageScroll"] <= 0, f"{step}: the page itself scrolls: {b}"

    def table(self) -> str:
        """Per element: its box at the step where it came closest to an edge of the viewport,
        the room left to each edge there (left/top/right/bottom, px), and how many distinct
        boxes it had over the steps."""
        rows = []
        for sel in ON_SCREEN:
            mine = [
                (step, next(x for x in boxes if x["sel"] == sel))
                for step, boxes in self.seen.items()
            ]
            rooms = [
                (step, b, (b["left"], b["top"], b["vw"] - b["right"], b["vh"] - b["bottom"]))
                for step, b in mine
            ]
            step, b, room = min(rooms, key=lambda r: min(r[2]))
            distinct = {
                tuple(round(b[k]) for k in ("left", "top", "right", "bottom")) for _, b in mine
            }
            rows.append(
                f"{sel:16} {step:18} x {b['left']:.1f}–{b['right']:.1f}"
                f" y {b['top']:.1f}–{b['bottom']:.1f}  room l/t/r/b "
                + "/".join(f"{r:.0f}" for r in room)
                + f"  ({len(distinct)} distinct boxes over {len(mine)} steps)"
            )
        return "\n".join(rows)


def pdf_text(data: bytes) -> str:
    return "\n".join(p.extract_text() or "" for p in PdfReader(io.BytesIO(data)).pages)


def test_named_operator_runs_iso_12156_1_at_1366x768_and_gets_the_report(
    srv_max: Server,
    browser: Any,  # noqa: F811 (the fixture imported from test_ui)
    tmp_path: Path,
) -> None:
    s = srv_max
    idle(s)
    token = add_user(s, OPERATOR)
    ctx = browser.new_context(viewport=VIEWPORT, accept_downloads=True)
    try:
        page = ctx.new_page()
        page.set_default_timeout(30000)
        page.add_init_script(CSP_RECORDER)
        d = Dash(page, s)
        page.on("request", lambda r: d.requests.append((r.method, r.url)))
        steps = Steps(d)

        # log in with the token the CLI printed: the badge names the person
        page.goto(f"{s.base}/")
        page.fill("#login-token", token)
        page.click("#login-button")
        d.wait("() => document.getElementById('role-badge').dataset.role === 'operator'")
        d.wait("() => document.querySelector('#recipe-picker option[value^=\"recipe:iso\"]')")
        d.wait_health("connected")
        assert OPERATOR in d.text("#role-badge")
        steps.check("after login")

        # the method, the IDs, the checklist, Start: nothing else is touched
        page.select_option("#recipe-picker", "recipe:iso-12156-1:0")
        steps.check("method picked")
        for name, value in IDS.items():
            page.fill(f"#f-{name}", value)
        steps.check("IDs typed")
        page.check("#f-checklist-give")
        page.fill("#f-checklist-fluid_volume_ml", "2.0")
        page.check("#f-checklist-specimens_cleaned")
        page.check("#f-checklist-specimens_mounted")
        page.fill("#f-checklist-lab_rh_pct", "45")
        steps.check("checklist ticked")
        assert d.js("() => document.getElementById('advanced-summary').dataset.changed") == "false"
        page.click("#start-button")
        d.wait("() => window.__dashboard.status.stateName !== 'idle'")
        steps.check("after Start")
        d.wait("() => document.getElementById('hdr-phase').textContent !== '—'")
        steps.check("heating / running")
        d.wait_state("running", timeout_s=120)
        # rig time runs hundreds of times faster than the clock: the plots draw 5 frames/s
        d.wait("() => window.__dashboard.plots.fast === true")
        d.wait("() => /^\\d/.test(document.getElementById('hdr-remaining').textContent)")
        steps.check("running")

        # the end: the run's view asks for the scar, the ambient readings pre-filled
        d.wait_state("completed", timeout_s=300)
        d.wait("() => !document.getElementById('run-next').hidden")
        steps.check("completed")
        run_id = d.text("#run-id")
        with s.client(s.viewer) as v:
            run = v.get(f"/api/runs/{run_id}").json()
        assert run["spec"]["operator"] == OPERATOR  # from the login, not typed
        assert run["spec"]["fluid_temperature_c"] == 60.0  # the method set the bath
        assert {k: run["spec"][k] for k in IDS} == IDS
        page.click("#run-next-link")
        page.wait_for_selector("#result-form")
        d.wait("() => document.getElementById('rf-prefill').dataset.source === 'measured'")
        summary = run["summary"]
        assert float(page.input_value("#rf-relative_humidity_start_pct")) == pytest.approx(
            round(summary["ambient_rh_pct_start"], 1)
        )
        for name, value in SCAR.items():
            page.fill(f"#rf-{name}", value)
        steps.check("scar entry")
        page.click("#result-submit")
        d.wait("() => document.querySelectorAll('#run-result .verdict').length > 0")
        with s.client(s.viewer) as v:
            result = v.get(f"/api/runs/{run_id}/result").json()
        assert result["standard_result"] is True, result["reason"]
        specs = {v["spec"] for v in result["verdicts"]}
        assert specs == {"EN 590", "ASTM D975", "Worldwide Fuel Charter"}, specs

        # the report: the printable page in a new tab, then the PDF downloaded
        with ctx.expect_page() as report_page:
            page.click("#run-view-report")
        html = report_page.value
        html.wait_for_load_state()
        assert urlsplit(html.url).path == f"/api/runs/{run_id}/report"
        html_text = html.inner_text("body")
        html.close()
        steps.check("report opened")
        with page.expect_download() as dl:
            page.click("#run-view-report-pdf")
        pdf_path = tmp_path / "report.pdf"
        dl.value.save_as(pdf_path)
        steps.check("PDF downloaded")
    finally:
        ctx.close()

    text = pdf_text(pdf_path.read_bytes())
    flat = " ".join(text.split())
    mwsd = f"MWSD {result['mwsd_um']:.1f} µm"
    for needle in (run_id, IDS["sample_label"], OPERATOR, mwsd, "ISO 12156-1"):
        assert needle in flat, needle
        assert needle in " ".join(html_text.split()), needle
    for v in result["verdicts"]:
        row = f"{v['spec']} <= {v['limit_um']:.0f} µm"
        assert row in flat, row
        word = "PASS" if v["passes"] else "FAIL"
        after = flat[flat.index(row) :][:200]
        assert word in after, (v, after)
    assert "not a standard result" not in flat.lower()
    print("\nbounding boxes at 1366×768, each at its tightest step:\n" + steps.table())
    print("steps (s from login):", ", ".join(f"{k} {v:.1f}" for k, v in steps.at.items()))
    for step, boxes in steps.seen.items():
        print(
            f"{step:18}",
            "  ".join(
                f"{b['sel'][1:]} {b['left']:.0f},{b['top']:.0f}–{b['right']:.0f},{b['bottom']:.0f}"
                for b in boxes
            ),
        )
