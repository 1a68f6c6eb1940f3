"""The run log's REST API against a real ``hfrr serve`` subprocess (sim rig at speed 10)."""

from __future__ import annotations

import io
import json
from datetime import UTC, datetime, timedelta
from typing import Any
from urllib.parse import unquote

import httpx
import pandas as pd
import pytest

from server.model.cycles import CYCLE_FIELDS
from tests.conftest import SAMPLE_COLUMNS_CSV, Server, module_server, wait_for

SPEC = {"controller": "dac", "frequency_hz": 50, "amplitude_um": 200, "ramp_s": 0.3}
CYCLE_COLUMNS_CSV = ["index", *CYCLE_FIELDS]


srv = module_server("runs-api", "--speed", "10")


def rig_state(c: httpx.Client) -> str:
    return str(c.get("/api/rig").json()["state"]["state"])


def make_run(s: Server, wait: bool = True, **spec: Any) -> str:
    """Start a run through the REST API; wait until it has ended (if ``wait``)."""
    with s.op() as c:
        wait_for(lambda: rig_state(c) not in ("starting", "running"), 60)
        r = c.post("/api/rig/start", json={**SPEC, **spec})
        assert r.status_code == 200, r.text
        run_id = str(r.json()["run"]["run_id"])
        if wait:
            wait_for(lambda: rig_state(c) not in ("starting", "running"), 60)
            # the run log has the end once the run row is no longer live
            wait_for(lambda: not c.get(f"/api/runs/{run_id}").json()["live"], 30)
    return run_id


@pytest.fixture(scope="module")
def runs(srv: Server) -> dict[str, str]:
    """Two completed 2 s runs with different operators and samples."""
    a = make_run(srv, duration_s=2.0, operator="ann", sample_label="S-1", recipe="paper")
    b = make_run(srv, duration_s=2.0, operator="bob", sample_label="S-2")
    return {"a": a, "b": b}


def comments(text: str) -> dict[str, str]:
    out = {}
    for line in text.splitlines():
        if line.startswith("# "):
            key, _, value = line[2:].partition(": ")
            out[key] = unquote(value)  # header values are percent-escaped (one cell each)
    return out


def test_runs_are_listed_newest_first_with_filters_and_paging(
    srv: Server, runs: dict[str, str]
) -> None:
    with srv.client(srv.viewer) as c:
        body = c.get("/api/runs").json()
        ids = [r["run_id"] for r in body["runs"]]
        assert ids.index(runs["b"]) < ids.index(runs["a"])  # newest first
        assert body["total"] >= 2 and body["limit"] == 50 and body["offset"] == 0
        a = next(r for r in body["runs"] if r["run_id"] == runs["a"])
        assert a["outcome"] == "completed" and a["operator"] == "ann"
        assert a["sample_label"] == "S-1" and a["recipe"] == "paper"
        assert a["samples"] == 20_000 and 0 < a["size_bytes"] < 20_000 * 12  # raw format v2
        assert a["summary"]["cycles"] > 90 and a["live"] is False

        def ids_of(**q: Any) -> list[str]:
            r = c.get("/api/runs", params=q)
            assert r.status_code == 200, r.text
            return [x["run_id"] for x in r.json()["runs"]]

        assert ids_of(operator="ann") == [runs["a"]]
        assert ids_of(sample="S-2") == [runs["b"]]
        assert ids_of(operator="ann", sample="S-2") == []
        assert runs["a"] in ids_of(outcome="completed")
        assert runs["a"] not in ids_of(outcome="tripped")
        assert runs["a"] in ids_of(rig="sim-1") and ids_of(rig="other") == []
        today = datetime.now(UTC).date()
        assert runs["a"] in ids_of(since=today.isoformat(), until=today.isoformat())
        assert ids_of(since=(today + timedelta(days=1)).isoformat()) == []
        assert ids_of(until=(today - timedelta(days=1)).isoformat()) == []
        assert runs["a"] in ids_of(since=f"{today.isoformat()}T00:00:00Z")
        started = a["started_at"]
        assert runs["a"] in ids_of(since=str(started - 1), until=str(started + 0.001))  # unix s
        assert runs["a"] not in ids_of(since=str(started + 0.001))
        page1 = c.get("/api/runs", params={"limit": 1}).json()
        page2 = c.get("/api/runs", params={"limit": 1, "offset": 1}).json()
        assert page1["total"] == page2["total"] == body["total"]
        assert [r["run_id"] for r in page1["runs"] + page2["runs"]] == ids[:2]
        assert c.get("/api/runs", params={"offset": 10_000}).json()["runs"] == []


def test_run_detail_has_spec_summary_events_and_size(srv: Server, runs: dict[str, str]) -> None:
    with srv.client(srv.viewer) as c:
        d = c.get(f"/api/runs/{runs['a']}").json()
    assert d["spec"]["duration_s"] == 2.0 and d["spec"]["operator"] == "ann"
    assert d["controller"] == "dac" and d["software_version"] and d["started_by"]
    assert d["ended_at"] >= d["started_at"]
    assert abs(d["summary"]["amplitude_um"] - 200.0) < 2.0
    assert d["cycles"] == d["summary"]["cycles"]
    files = sorted((srv.data_dir / "runs").glob(f"{d['run_id']}.*hfrr"))
    assert [p.name for p in files] == [f"{d['run_id']}.cycles.hfrr", f"{d['run_id']}.hfrr"]
    assert d["size_bytes"] == sum(p.stat().st_size for p in files)  # samples + cycles
    states = [e["state"] for e in d["events"] if e["type"] == "state"]
    assert states == ["starting", "running", "completed"]
    assert d["events"][0]["by"].startswith("operator")


def test_samples_csv_loads_with_pandas(srv: Server, runs: dict[str, str]) -> None:
    with srv.client(srv.viewer) as c:
        r = c.get(f"/api/runs/{runs['a']}/samples.csv")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv")
    assert "attachment" in r.headers["content-disposition"]
    assert b"\r\n" in r.content  # RFC 4180 line ends
    head = comments(r.text[:20_000])
    assert head["run_id"] == runs["a"] and head["recipe"] == "paper"
    assert json.loads(head["spec"])["duration_s"] == 2.0
    assert "position_um [µm]" in head["units"] and head["exported_by_software_version"]
    df = pd.read_csv(io.BytesIO(r.content), comment="#")
    assert list(df.columns) == SAMPLE_COLUMNS_CSV
    assert len(df) == 20_000  # one row per 10 kHz sample
    assert all(str(t) == "float64" for t in df.dtypes)
    assert df["t_s"].iloc[0] == 0.0
    assert df["t_s"].diff().iloc[1:].round(6).eq(1e-4).all()
    assert df["target_um"].iloc[-1] == pytest.approx(200.0)
    assert df["normal_force_n"].mean() == pytest.approx(6.0, abs=0.1)
    assert df["position_um"].abs().max() == pytest.approx(200.0, abs=10.0)


def test_samples_csv_decimated_and_windowed(srv: Server, runs: dict[str, str]) -> None:
    url = f"/api/runs/{runs['a']}/samples.csv"
    with srv.client(srv.viewer) as c:
        full = pd.read_csv(io.BytesIO(c.get(url).content), comment="#")
        dec = pd.read_csv(io.BytesIO(c.get(url, params={"decimate": 10}).content), comment="#")
        win = pd.read_csv(
            io.BytesIO(c.get(url, params={"start_s": 0.5, "end_s": 1.0}).content), comment="#"
        )
        both = c.get(url, params={"decimate": 7, "start_s": 1.5})
    assert len(dec) == 2000 and dec["t_s"].iloc[1] == pytest.approx(1e-3)
    pd.testing.assert_frame_equal(dec, full.iloc[::10].reset_index(drop=True))
    assert len(win) == 5000
    assert win["t_s"].iloc[0] == pytest.approx(0.5) and win["t_s"].iloc[-1] == pytest.approx(0.9999)
    b = pd.read_csv(io.BytesIO(both.content), comment="#")
    expect = full[(full["t_s"] >= 1.5 - 1e-9) & (full.index % 7 == 0)].reset_index(drop=True)
    pd.testing.assert_frame_equal(b, expect)
    assert comments(both.text[:20_000])["decimate"].startswith("7")


def test_cycles_csv_and_json(srv: Server, runs: dict[str, str]) -> None:
    with srv.client(srv.viewer) as c:
        d = c.get(f"/api/runs/{runs['a']}").json()
        r = c.get(f"/api/runs/{runs['a']}/cycles.csv")
        j = c.get(f"/api/runs/{runs['a']}/cycles").json()
        small = c.get(f"/api/runs/{runs['a']}/cycles", params={"max_points": 10}).json()
    assert r.status_code == 200
    head = comments(r.text[:20_000])
    assert "amplitude_um [µm]" in head["units"] and head["run_id"] == runs["a"]
    df = pd.read_csv(io.BytesIO(r.content), comment="#")
    assert list(df.columns) == CYCLE_COLUMNS_CSV
    assert len(df) == d["cycles"] == d["summary"]["cycles"]
    assert df["index"].is_monotonic_increasing and str(df["index"].dtype) == "int64"
    assert df["amplitude_um"].iloc[-1] == pytest.approx(200.0, abs=2.0)
    assert j["stride"] == 1 and j["points"] == len(df)
    assert j["columns"]["amplitude_um"][-1] == pytest.approx(df["amplitude_um"].iloc[-1], 1e-5)
    assert set(j["columns"]) == set(CYCLE_COLUMNS_CSV) and j["units"]["t_s"] == "s"
    assert 5 <= small["points"] <= 10 and small["stride"] > 1
    assert small["columns"]["index"] == [
        i for i in j["columns"]["index"] if i % small["stride"] == 0
    ]


def test_slow_csv_of_a_rig_without_a_temperature_channel(srv: Server, runs: dict[str, str]) -> None:
    """The paper's plain simulated rig has no slow channels: the slow CSV has its header and
    columns and no rows, and says why; the CSV headers say "not measured" for the bath."""
    with srv.client(srv.viewer) as c:
        r = c.get(f"/api/runs/{runs['a']}/slow.csv")
        j = c.get(f"/api/runs/{runs['a']}/slow").json()
        cyc = c.get(f"/api/runs/{runs['a']}/cycles.csv")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv")
    head = comments(r.text)
    assert "none recorded" in head["slow_channels"]
    assert head["summary.fluid_temperature_c_mean"] == "not measured"
    df = pd.read_csv(io.BytesIO(r.content), comment="#")
    assert len(df) == 0 and list(df.columns) == [
        "t_s",
        "fluid_temperature_c",
        "heater_duty",
        "ambient_temperature_c",
        "ambient_rh_pct",
    ]
    assert j["points"] == 0 and j["units"]["fluid_temperature_c"] == "°C"
    ch = comments(cyc.text[:20_000])
    assert float(ch["motion_started_at_rig_s"]) >= 0
    assert ch["summary.film_pct_mean"] == "not measured"
    cdf = pd.read_csv(io.BytesIO(cyc.content), comment="#")
    assert cdf["film_pct"].isna().all() and cdf["fluid_temperature_c"].isna().all()


def test_unknown_run_is_404(srv: Server) -> None:
    with srv.op() as c:
        for path in ("", "/samples.csv", "/cycles.csv", "/cycles", "/slow.csv", "/slow"):
            r = c.get(f"/api/runs/no-such-run{path}")
            assert r.status_code == 404, path
            assert "no-such-run" in r.json()["detail"]
        assert c.delete("/api/runs/no-such-run").status_code == 404


@pytest.mark.parametrize(
    ("path", "params"),
    [
        ("", {"limit": -1}),
        ("", {"limit": 0}),
        ("", {"limit": 5000}),
        ("", {"offset": -1}),
        ("", {"outcome": "exploded"}),
        ("", {"since": "yesterday"}),
        ("", {"until": "2024-13-45"}),
        ("/samples.csv", {"decimate": 0}),
        ("/samples.csv", {"decimate": "x"}),
        ("/samples.csv", {"start_s": "soon"}),
        ("/samples.csv", {"start_s": -1e8}),
        ("/samples.csv", {"start_s": 2, "end_s": 1}),
        ("/cycles", {"max_points": 1}),
        ("/slow", {"max_points": 1}),
    ],
)
def test_bad_query_is_422(srv: Server, runs: dict[str, str], path: str, params: Any) -> None:
    base = "/api/runs" if not path else f"/api/runs/{runs['a']}"
    with srv.client(srv.viewer) as c:
        r = c.get(base + path, params=params)
    assert r.status_code == 422, r.text


def test_reads_need_a_viewer_token(srv: Server, runs: dict[str, str]) -> None:
    with srv.client() as c:
        for path in ("/api/runs", f"/api/runs/{runs['a']}", f"/api/runs/{runs['a']}/samples.csv"):
            assert c.get(path).status_code == 401, path
    with srv.client("not-a-token-at-all-0000") as c:
        assert c.get("/api/runs").status_code == 401


def test_run_in_progress_exports_up_to_now_and_cannot_be_deleted(srv: Server) -> None:
    run_id = make_run(srv, wait=False, duration_s=600.0, operator="eve")
    try:
        with srv.client(srv.viewer) as v:
            assert v.get(f"/api/runs/{run_id}").status_code == 200  # listed from the start

            def recorded() -> int:
                d = v.get(f"/api/runs/{run_id}").json()
                return int(d["samples"]) if d["samples"] >= 10_000 else 0

            wait_for(recorded, 60)
            d = v.get(f"/api/runs/{run_id}").json()
            assert d["live"] is True and d["outcome"] in ("starting", "running")
            r = v.get(f"/api/runs/{run_id}/samples.csv")
            assert r.status_code == 200
            assert "live" in comments(r.text[:20_000])
            df = pd.read_csv(io.BytesIO(r.content), comment="#")
            assert list(df.columns) == SAMPLE_COLUMNS_CSV and len(df) >= 10_000
            assert df["t_s"].diff().iloc[1:].round(6).eq(1e-4).all()  # no gap, no torn row
            cyc = pd.read_csv(
                io.BytesIO(v.get(f"/api/runs/{run_id}/cycles.csv").content), comment="#"
            )
            assert len(cyc) > 0 and list(cyc.columns) == CYCLE_COLUMNS_CSV
            listed = v.get("/api/runs", params={"operator": "eve"}).json()["runs"]
            assert [x["run_id"] for x in listed] == [run_id] and listed[0]["live"]
        with srv.op() as c:
            r = c.delete(f"/api/runs/{run_id}")
            assert r.status_code == 409 and "in progress" in r.json()["detail"]
    finally:
        with srv.op() as c:
            assert c.post("/api/rig/stop").status_code == 200
            wait_for(lambda: not c.get(f"/api/runs/{run_id}").json()["live"], 30)
    with srv.client(srv.viewer) as v:
        d = v.get(f"/api/runs/{run_id}").json()
        assert d["outcome"] == "stopped" and d["reason"] == "operator_stop"
        r = v.delete(f"/api/runs/{run_id}")
        assert r.status_code == 403
        assert v.get(f"/api/runs/{run_id}").status_code == 200  # still there
    raw = srv.data_dir / d["raw_path"]
    assert raw.exists()
    with srv.op() as c:
        r = c.delete(f"/api/runs/{run_id}")
        assert r.status_code == 200, r.text
        assert r.json()["deleted"] == run_id and r.json()["freed_bytes"] == d["size_bytes"]
        assert c.get(f"/api/runs/{run_id}").status_code == 404
        assert c.get(f"/api/runs/{run_id}/samples.csv").status_code == 404
        assert run_id not in [x["run_id"] for x in c.get("/api/runs").json()["runs"]]
        events = c.get("/api/events").json()
        deleted = [e for e in events if e.get("action") == "delete_run"]
        assert deleted[-1]["deleted_run_id"] == run_id
        assert deleted[-1]["by"].startswith("operator")
        assert c.delete(f"/api/runs/{run_id}").status_code == 404
    assert not raw.exists()
