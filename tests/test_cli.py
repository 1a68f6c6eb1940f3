"""``hfrr simulate`` end to end, as a subprocess."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

HFRR = [sys.executable, "-m", "server.cli"]
KEYS = {
    "amplitude_um",
    "rel_amplitude_error",
    "rel_offset",
    "thd",
    "t_converge_s",
    "max_abs_voltage_v",
    "tripped",
    "trip_reason",
}


def simulate(*args: str) -> dict:
    out = subprocess.run(
        [*HFRR, "simulate", "--json", *args], capture_output=True, text=True, check=True
    )
    return json.loads(out.stdout)


def test_dac_default_converges() -> None:
    s = simulate("--controller", "dac")
    assert set(s) >= KEYS
    assert abs(s["rel_amplitude_error"]) < 1e-3
    assert abs(s["amplitude_um"] - 200.0) < 0.2
    assert s["t_converge_s"] is not None and s["t_converge_s"] < 0.5
    assert s["tripped"] is False and s["trip_reason"] is None
    assert s["max_abs_voltage_v"] <= 42.0


def test_pi_has_steady_state_error() -> None:
    s = simulate("--controller", "pi", "--frequency-hz", "30", "--amplitude-um", "100")
    assert abs(s["rel_amplitude_error"]) > 0.05


def test_gain_option_and_csv(tmp_path: Path) -> None:
    csv_path = tmp_path / "run.csv"
    s = simulate(
        "--controller",
        "pi",
        "--gain",
        "kp=1000",
        "--gain",
        "ki=0",
        "--duration-s",
        "0.5",
        "--csv",
        str(csv_path),
    )
    assert s["gains"] == {"kp": 1000.0, "ki": 0.0}
    lines = csv_path.read_text().splitlines()
    assert lines[0].startswith("#")
    assert lines[1].split(",")[:3] == ["t_s", "position_um", "measured_position_um"]
    assert len(lines) == 2 + 5000


def test_open_loop_voltage() -> None:
    s = simulate("--controller", "open-loop", "--voltage-amplitude-v", "4", "--duration-s", "1")
    assert s["max_abs_voltage_v"] == pytest.approx(4.0, rel=1e-6)


@pytest.mark.parametrize(
    "args",
    [["--gain", "bogus=1"], ["--gain", "kp"], ["--frequency-hz", "-5"], ["--controller", "x"]],
)
def test_bad_input_is_refused(args: list[str]) -> None:
    out = subprocess.run([*HFRR, "simulate", "--json", *args], capture_output=True, text=True)
    assert out.returncode == 2
    assert out.stderr.strip()
