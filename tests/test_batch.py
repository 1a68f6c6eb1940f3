"""``hfrr batch``: a plan run headless on the simulated rig, stored and exported."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pandas as pd


def test_batch_runs_a_plan_and_writes_csvs(tmp_path: Path) -> None:
    plan = tmp_path / "plan.json"
    plan.write_text(
        json.dumps(
            [
                {
                    "spec": {"frequency_hz": 40, "amplitude_um": 150, "duration_s": 2},
                    "sample_label": "a",
                },
                {"recipe": "paper-table-iii", "condition": 5, "sample_label": "b"},
            ]
        )
    )
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "server.cli",
            "batch",
            str(plan),
            "--json",
            "--data-dir",
            str(tmp_path / "data"),
            "--out",
            str(tmp_path / "out"),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr
    results = json.loads(out.stdout)
    assert [r["outcome"] for r in results] == ["completed", "completed"]
    assert results[0]["conformance"] is None and results[1]["conformance"] == "conforming"
    assert "test 2/2" in out.stderr and "left" in out.stderr  # progress with time left
    samples = pd.read_csv(results[0]["files"][0], comment="#")
    assert len(samples) == 20000 and "position_um" in samples.columns
    cycles = pd.read_csv(results[1]["files"][1], comment="#")
    assert abs(cycles["amplitude_um"].iloc[-1] - 150.0) < 1.5  # condition 5: 40 Hz / 150 um
    assert (tmp_path / "data" / "runs.db").exists()


def test_batch_refuses_a_bad_plan(tmp_path: Path) -> None:
    plan = tmp_path / "plan.json"
    plan.write_text(json.dumps([{"spec": {"frequency_hz": 900}}]))
    out = subprocess.run(
        [sys.executable, "-m", "server.cli", "batch", str(plan), "--data-dir", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 2 and "frequency_hz" in out.stderr
