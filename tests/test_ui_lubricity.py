"""The whole lubricity test in the browser (issue 12): a heated test with a simulated fluid on
the real simulated rig at ``--speed max``, watched and operated in a real headless Chromium.

It checks what an operator sees: the phase (heating, stabilising, running) with the time left
(unknown while heating), the bath plot (fluid temperature with setpoint and band, heater
duty, lab air) and film % beside μ populated, the end-of-test summary, the past run's view
with the same plots from the stored cycles and slow series, and the result form pre-filled
with the rig's ambient record (an override recorded as ``ambient_source: operator``).
Screenshots: dashboard-heating.png, dashboard-running.png, history-lubricity.png.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from tests.conftest import Server, module_server
from tests.test_ui import Dash, browser, idle, open_dash, rig_state, shots  # noqa: F401

FLUID = "reference-high"


srv_max = module_server("ui-lubricity", "--speed", "max", name="srv_max")


RECORD_PHASES = """() => {
  window.__phasesSeen = [];
  const node = document.getElementById('phase');
  const note = () => {
    const p = node.dataset.phase;
    if (p && window.__phasesSeen[window.__phasesSeen.length - 1] !== p) window.__phasesSeen.push(p);
  };
  new MutationObserver(note).observe(node, { attributes: true, childList: true, subtree: true });
}"""


def test_heated_fluid_test_shows_phases_bath_film_summary_and_prefills_the_result(
    srv_max: Server,
    open_dash: Callable[..., Dash],  # noqa: F811 (the fixture imported from test_ui)
    shots: Path,  # noqa: F811
) -> None:
    s = srv_max
    idle(s)
    d = open_dash(s, "operator")
    d.wait("() => document.getElementById('f-fluid') !== null")
    d.js(RECORD_PHASES)
    d.reveal("#f-controller")
    d.page.select_option("#f-controller", "dac")
    d.fill("frequency_hz", "50")
    d.fill("amplitude_um", "200")
    d.fill("duration_s", "900")
    d.fill("fluid", FLUID)
    d.fill("fluid_temperature_c", "60")
    d.fill("temperature_settle_s", "10")
    d.fill("sample_label", "ui-lubricity")
    # the operator's confirmations at start (stored with the run)
    d.js("() => document.querySelectorAll('#spec-fields details').forEach((n) => (n.open = true))")
    d.page.check("#f-checklist-give")
    d.fill("checklist.fluid_volume_ml", "2.0")
    d.page.check("#f-checklist-specimens_cleaned")
    d.page.check("#f-checklist-specimens_mounted")
    d.fill("checklist.lab_rh_pct", "45")
    d.page.click("#start-button")

    # heating: phase shown, time left unknown, the bath plot fills with a rising temperature
    d.wait("() => (window.__phasesSeen || []).includes('heating')")
    d.wait("() => window.__plotStats.bath[0] > 0 && window.__dashboard.plots.slow.length > 5")
    heating_left = d.text("#remaining")
    phase_then = d.js("() => document.getElementById('phase').dataset.phase")
    d.page.screenshot(path=str(shots / "dashboard-heating.png"), full_page=True)
    if phase_then == "heating":
        assert heating_left == "unknown (heating)"
    assert d.text("#latest-setpoint") == "60.0 ± 2 °C"

    # running: the bath in band, film % beside μ, phases in order
    d.wait_state("running", timeout_s=120)
    d.wait(
        "() => Number.isFinite(parseFloat(document.getElementById('latest-film').dataset.value))"
    )
    d.wait("() => document.querySelectorAll('#plot-bath .scatterlayer .trace').length === 6")
    d.wait("() => window.__dashboard.plots.cycles.length > 100")
    seen = d.js("() => window.__phasesSeen")
    assert seen.index("heating") < seen.index("running")
    assert "stabilising" in seen and seen.index("stabilising") < seen.index("running")
    fluid = float(d.js("() => document.getElementById('latest-fluid').dataset.value"))
    assert abs(fluid - 60.0) <= 2.0
    assert d.js("() => document.getElementById('latest-fluid').dataset.inBand") == "true"
    ambient = d.text("#latest-ambient")
    assert "°C" in ambient and "RH" in ambient
    film = d.js(
        """() => { const p = window.__dashboard.plots; let n = 0;
        for (let k = 0; k < p.cycles.length; k += 1) {
          if (Number.isFinite(p.cycles.at('film_pct', k))) n += 1;
        }
        return n; }"""
    )
    assert film > 100  # film % per cycle reached the trend buffer
    assert d.text("#remaining") not in ("—", "unknown (heating)")
    # the bath plot's run time: motion start is 0, the heating before it negative
    x0 = d.js("() => window.__dashboard.plots.runTime(window.__dashboard.plots.slow.at('t_s', 0))")
    assert x0 < 0
    d.page.wait_for_timeout(300)
    d.page.screenshot(path=str(shots / "dashboard-running.png"), full_page=True)

    # stop: the end-of-test summary with the bath and ambient figures
    d.page.keyboard.press("Escape")
    d.wait_state("stopped")
    d.wait("() => !document.getElementById('run-summary').hidden")
    summary = rig_state(s)["run"]["summary"]
    mean = d.page.text_content("#run-summary-figures [data-key=fluid_temperature_c_mean] dd")
    assert mean == f"{summary['fluid_temperature_c_mean']:.2f} °C"
    assert (
        d.js(
            "() => document.querySelector('#run-summary-figures [data-key=heating_time_s]')"
            ".dataset.measured"
        )
        == "true"
    )
    assert "µm" in str(d.page.text_content("#run-summary-figures [data-key=simulated_mwsd_um] dd"))
    run_id = rig_state(s)["run"]["run_id"]

    # the past run's view: bath plot from the slow series, film on the trends, summary
    d.page.click("[data-tab=history]")
    row = f"#history-table tr[data-run-id='{run_id}']"
    d.page.wait_for_selector(row)
    assert d.page.get_attribute(f"{row} a.csv-slow", "href") == f"/api/runs/{run_id}/slow.csv"
    d.page.click(f"{row} .view-run")
    d.wait("() => Number(document.getElementById('run-view-bath').dataset.points) > 100")
    d.wait("() => document.querySelectorAll('#run-view-bath .scatterlayer .trace').length === 6")
    d.wait("() => document.querySelectorAll('#run-view-plots .scatterlayer .trace').length === 8")
    d.page.wait_for_selector("#run-view-end-summary [data-key=film_pct_mean]")

    # the result form, pre-filled from the rig's ambient record
    d.page.wait_for_selector("#result-form")
    rounded = {
        "air_temperature_start_c": summary["ambient_temperature_c_start"],
        "air_temperature_end_c": summary["ambient_temperature_c_end"],
        "relative_humidity_start_pct": summary["ambient_rh_pct_start"],
        "relative_humidity_end_pct": summary["ambient_rh_pct_end"],
    }
    for name, value in rounded.items():
        assert float(d.page.input_value(f"#rf-{name}")) == pytest.approx(round(value, 1)), name
    assert d.page.input_value("#rf-air-mode") == "ends"
    assert d.js("() => document.getElementById('rf-prefill').dataset.source") == "measured"
    assert "simulated" in d.text("#rf-simulated")
    d.page.screenshot(path=str(shots / "history-lubricity.png"), full_page=True)

    # the operator overrides the end RH and takes the simulated scar: both recorded
    d.page.click("#rf-use-simulated")
    d.page.fill("#rf-relative_humidity_end_pct", "51.5")
    d.wait("() => document.getElementById('rf-prefill').dataset.source === 'operator'")
    d.page.click("#result-submit")
    d.wait("() => document.getElementById('result-sources') !== null")
    with s.client(s.viewer) as v:
        stored: dict[str, Any] = v.get(f"/api/runs/{run_id}/result").json()
    inputs = stored["inputs"]
    assert inputs["ambient_source"] == "operator" and inputs["scar_source"] == "simulated"
    assert inputs["relative_humidity_end_pct"] == 51.5
    assert inputs["scar_x_um"] == round(summary["simulated_scar_x_um"])
    assert inputs["air_temperature_start_c"] == pytest.approx(
        round(summary["ambient_temperature_c_start"], 1)
    )
    assert d.js("() => document.getElementById('result-sources').dataset.ambient") == "operator"
    assert d.outside() == []
