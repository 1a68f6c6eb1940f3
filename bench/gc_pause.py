"""Garbage-collector pauses inside a running server, while a test runs.

Starts the real app (``create_app``, uvicorn in this process on a free loopback port, the
simulated rig, no auth on loopback), starts a DAC test at ``--speed`` and records every
cyclic-GC collection of the process (``gc.callbacks``) for ``--seconds``. A collection
holds the GIL: for its whole length the serial link's reader thread cannot read, and the
DSP's page ring holds only 155 ms (docs/dsp-protocol.md 12).

    .venv/bin/python bench/gc_pause.py [--seconds 30] [--speed max] [--runs 3]

Last line: ``gc_pause_ms_max=<n> gen2_pause_ms_max=<n> collections=<n> gen2=<n>``
"""

from __future__ import annotations

import argparse
import gc
import json
import sys
import tempfile
import threading
import time
import urllib.request
from pathlib import Path

import uvicorn

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from server.app import create_app
from server.config import Settings
from tests.conftest import free_port

pauses: list[tuple[float, int]] = []  # (ms, generation)
_start: list[float] = []


def _watch(phase: str, info: dict[str, int]) -> None:
    if phase == "start":
        _start.append(time.perf_counter())
    elif _start:
        pauses.append(((time.perf_counter() - _start.pop()) * 1e3, info["generation"]))


def _call(base: str, path: str, body: dict[str, object] | None = None) -> dict[str, object]:
    data = None if body is None else json.dumps(body).encode()
    req = urllib.request.Request(base + path, data=data, method="GET" if body is None else "POST")
    req.add_header("Content-Type", "application/json")
    with urllib.request.urlopen(req, timeout=30) as r:
        out: dict[str, object] = json.loads(r.read() or b"{}")
        return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--speed", default="max", help="simulation speed: max or a factor")
    ap.add_argument("--runs", type=int, default=3, help="tests run one after another")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        speed = None if args.speed == "max" else float(args.speed)
        settings = Settings(data_dir=Path(tmp), no_auth=True, speed=speed)
        port = free_port()
        server = uvicorn.Server(
            uvicorn.Config(create_app(settings), host="127.0.0.1", port=port, log_level="warning")
        )
        thread = threading.Thread(target=server.run, daemon=True)
        thread.start()
        base = f"http://127.0.0.1:{port}"
        deadline = time.monotonic() + 60
        while not server.started and time.monotonic() < deadline:
            time.sleep(0.05)
        gc.callbacks.append(_watch)
        spec = {"controller": "dac", "frequency_hz": 50.0, "amplitude_um": 200.0}
        for _ in range(args.runs):
            _call(base, "/api/rig/start", {**spec, "duration_s": 4500.0})
            time.sleep(args.seconds / args.runs)
            _call(base, "/api/rig/stop", {})
            time.sleep(1.0)
        gc.callbacks.remove(_watch)
        server.should_exit = True
        thread.join(30)
    gen2 = [ms for ms, g in pauses if g == 2]
    worst = max((ms for ms, _ in pauses), default=0.0)
    print(f"{len(pauses)} collections in {args.seconds:g} s; longest: {sorted(pauses)[-5:]}")
    print(
        f"gc_pause_ms_max={worst:.1f} gen2_pause_ms_max={max(gen2, default=0.0):.1f} "
        f"collections={len(pauses)} gen2={len(gen2)}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
