"""Parquet downloads of a run (samples and cycles) against a real ``hfrr serve`` subprocess:
read with pandas and polars, the same values as the CSVs, metadata and units in the schema."""

from __future__ import annotations

import io
import json

import numpy as np
import pandas as pd
import polars as pl
import pyarrow.parquet as pq
import pytest

from tests.conftest import Server, module_server
from tests.test_runs_api import make_run

srv = module_server("parquet", "--speed", "10")


@pytest.fixture(scope="module")
def run_id(srv: Server) -> str:
    return make_run(srv, duration_s=1.5, operator="ann", sample_label="P-1")


def get(srv: Server, path: str) -> bytes:
    with srv.client(srv.viewer) as c:
        r = c.get(path)
        assert r.status_code == 200, r.text
        return r.content


def csv_frame(srv: Server, path: str) -> pd.DataFrame:
    return pd.read_csv(io.BytesIO(get(srv, path)), comment="#")


def assert_same_values(csv: pd.DataFrame, frame: pd.DataFrame, decimals: dict[str, int]) -> None:
    """The Parquet values round to the CSV's (the CSV has fixed decimals per column)."""
    assert list(frame.columns) == list(csv.columns)
    assert len(frame) == len(csv) > 0
    for name in csv.columns:
        got = frame[name].to_numpy(dtype=np.float64)
        want = csv[name].to_numpy(dtype=np.float64)
        tol = 0.5 * 10.0 ** -decimals[name] * 1.001 + 1e-12 * np.abs(want)
        assert np.array_equal(np.isnan(got), np.isnan(want)), name
        ok = ~np.isnan(want)
        assert np.all(np.abs(got[ok] - want[ok]) <= tol[ok]), name


SAMPLE_DECIMALS = {
    "t_s": 4,
    "position_um": 3,
    "voltage_v": 4,
    "friction_n": 5,
    "normal_force_n": 5,
    "amplitude_um": 3,
    "offset_um": 3,
    "target_um": 3,
    "true_position_um": 3,
    "contact_potential_v": 5,
}


@pytest.mark.parametrize("query", ["", "?decimate=7&start_s=0.2&end_s=1.1"])
def test_samples_parquet_matches_the_csv(srv: Server, run_id: str, query: str) -> None:
    base = f"/api/runs/{run_id}/samples"
    csv = csv_frame(srv, base + ".csv" + query)
    blob = get(srv, base + ".parquet" + query)
    by_pandas = pd.read_parquet(io.BytesIO(blob))
    by_polars = pl.read_parquet(io.BytesIO(blob)).to_pandas()
    assert_same_values(csv, by_pandas, SAMPLE_DECIMALS)
    assert_same_values(csv, by_polars, SAMPLE_DECIMALS)
    if query:  # 0.2 s to 1.1 s, every 7th sample since the run's first
        assert abs(len(csv) - 9000 / 7) <= 1
    schema = pq.read_schema(io.BytesIO(blob))
    meta = {k.decode(): v.decode() for k, v in (schema.metadata or {}).items()}
    assert meta["run_id"] == run_id and meta["operator"] == "ann"
    assert json.loads(meta["spec"])["duration_s"] == 1.5
    assert meta["export"] == "raw samples" and meta["sample_rate_hz"] == "10000"
    unit = schema.field("position_um").metadata
    assert unit is not None and unit[b"unit"] == "µm".encode()


def test_cycles_parquet_matches_the_csv(srv: Server, run_id: str) -> None:
    csv = csv_frame(srv, f"/api/runs/{run_id}/cycles.csv")
    blob = get(srv, f"/api/runs/{run_id}/cycles.parquet")
    decimals = {"index": 0, "t_s": 6, "thd": 6, "friction_coefficient": 6}
    decimals |= {n: 4 for n in ("amplitude_um", "target_um", "offset_um", "peak_voltage_v")}
    decimals |= {n: 5 for n in ("friction_mean_n", "normal_force_n")}
    decimals |= {"film_pct": 2, "fluid_temperature_c": 3}
    frame = pd.read_parquet(io.BytesIO(blob))
    assert str(frame["index"].dtype) == "int64"
    assert_same_values(csv, frame, decimals)
    assert_same_values(csv, pl.read_parquet(io.BytesIO(blob)).to_pandas(), decimals)
    schema = pq.read_schema(io.BytesIO(blob))
    assert schema.metadata is not None and schema.metadata[b"export"] == b"cycles"
    assert schema.field("friction_mean_n").metadata == {
        b"unit": b"N",
        b"description": b"mean |friction| over the cycle",
    }


def test_parquet_refuses_bad_options(srv: Server, run_id: str) -> None:
    with srv.client(srv.viewer) as c:
        r = c.get(f"/api/runs/{run_id}/samples.parquet?start_s=1&end_s=0.5")
        assert r.status_code == 422 and "end_s" in r.text
        r = c.get(f"/api/runs/{run_id}/samples.parquet?decimate=0")
        assert r.status_code == 422 and "decimate" in r.text
        assert c.get("/api/runs/nope/cycles.parquet").status_code == 404
