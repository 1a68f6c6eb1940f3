"""Conformance of recipe runs and scar results through the API, on a real server."""

from __future__ import annotations

import io

import pandas as pd
import pytest

from tests.conftest import SHORT_ISO_RUN, Server, wait_for

#: A scar entry: MWSD 420 µm, air 25 °C at 50 % RH (AVP 1.58427 kPa).
SCAR = {
    "scar_x_um": 430,
    "scar_y_um": 410,
    "air_temperature_c": 25,
    "relative_humidity_start_pct": 50,
    "relative_humidity_end_pct": 50,
}


def run_to_end(s: Server, spec: dict) -> dict:
    with s.op() as c:
        r = c.post("/api/rig/start", json=spec)
        assert r.status_code == 200, r.text
        run_id = r.json()["run"]["run_id"]

        def ended() -> dict | None:
            got = c.get(f"/api/runs/{run_id}")
            if got.status_code != 200:
                return None
            info = got.json()
            return info if info["outcome"] not in ("starting", "running") else None

        info = wait_for(ended, timeout=60)
        # conformance is written right after the run's end
        return (
            wait_for(
                lambda: (i := c.get(f"/api/runs/{run_id}").json())["conformance"] and i, timeout=20
            )
            if spec.get("recipe")
            else info
        )


def test_recipe_run_reports_conformance_and_takes_a_result(server: Server) -> None:
    spec = {
        "recipe": "paper-table-iii",
        "recipe_condition": 10,
        "frequency_hz": 50,
        "amplitude_um": 200,
        "normal_force_n": 6,
        "duration_s": 3,
        "ramp_s": 0.2,
    }
    info = run_to_end(server, spec)
    run_id = info["run_id"]
    assert info["outcome"] == "completed"
    conf = info["conformance"]
    params = {p["parameter"]: p for p in conf["parameters"]}
    assert params["amplitude_um"]["status"] == "in_band"
    assert params["amplitude_um"]["share_in_band"] == pytest.approx(1.0)
    assert conf["status"] in ("conforming", "incomplete")
    with server.op() as c:
        scar = {
            "scar_x_um": 430,
            "scar_y_um": 410,
            "air_temperature_start_c": 24,
            "air_temperature_end_c": 26,
            "relative_humidity_start_pct": 45,
            "relative_humidity_end_pct": 55,
        }
        r = c.post(f"/api/runs/{run_id}/result", json=scar)
        assert r.status_code == 200, r.text
        res = r.json()
        assert res["mwsd_um"] == pytest.approx(420.0)
        assert res["ws14_um"] is None  # the paper's recipe asks for no humidity correction
        # the paper's grid is not a lubricity standard: stored, no pass/fail
        assert res["standard_result"] is False and res["verdicts"] == []
        assert "not a lubricity standard" in res["reason"]
        assert c.get(f"/api/runs/{run_id}/result").json()["mwsd_um"] == pytest.approx(420.0)
        assert c.get(f"/api/runs/{run_id}").json()["result"]["mwsd_um"] == pytest.approx(420.0)
        text = c.get(f"/api/runs/{run_id}/cycles.csv").text
        assert "# result" in text or "#result" in text.replace(" ", "")
        df = pd.read_csv(io.StringIO(text), comment="#")
        assert "amplitude_um" in df.columns and len(df) > 100
        for bad, field in [
            ({**scar, "scar_x_um": -5}, "scar_x_um"),
            ({**scar, "relative_humidity_end_pct": 101}, "relative_humidity_end_pct"),
        ]:
            r = c.post(f"/api/runs/{run_id}/result", json=bad)
            assert r.status_code == 422 and field in r.text
        assert c.post("/api/runs/nope/result", json=scar).status_code == 404
    with server.client(server.viewer) as v:
        assert v.post(f"/api/runs/{run_id}/result", json=scar).status_code == 403


def test_ws14_for_the_iso_recipe_and_a_run_without_recipe(server: Server) -> None:
    info = run_to_end(server, SHORT_ISO_RUN)
    conf = info["conformance"]
    params = {p["parameter"]: p for p in conf["parameters"]}
    assert conf["status"] != "conforming"  # stopped short of 75 min, no bath temperature
    assert params["fluid_temperature_c"]["status"] == "not_measured"
    with server.op() as c:
        res = c.post(f"/api/runs/{info['run_id']}/result", json=SCAR).json()
        # AVP = 0.5 * p_sat(25 C) = 0.5 * 3.16853 = 1.58427 kPa; WS1.4 = 420 + 60 (1.4 - AVP)
        assert res["avp_kpa"] == pytest.approx(1.58427, abs=1e-4)
        assert res["ws14_um"] == pytest.approx(420 + 60 * (1.4 - 1.58427), abs=0.01)
        plain = run_to_end(server, {"frequency_hz": 50, "amplitude_um": 200, "duration_s": 1})
        res = c.post(f"/api/runs/{plain['run_id']}/result", json=SCAR).json()
        assert res["mwsd_um"] == pytest.approx(420.0) and res["ws14_um"] is None
