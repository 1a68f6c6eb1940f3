"""Samples CSV export speed and server memory on a simulated 75-minute run.

Starts ``hfrr serve --speed max`` on a fresh data directory, runs a 4500 s DAC test (about
a minute at full speed on one core), then streams ``/api/runs/{id}/samples.csv`` over HTTP
(45 M rows) and measures the throughput and the server's peak RSS growth while it streams
(psutil, sampled every 20 ms in a thread). Targets: >= 50 MB/s, < 100 MB growth.

    .venv/bin/python bench/csv_export.py [--duration-s 4500] [--keep]

MB here is 10^6 bytes. The last line is ``mb_per_s=<n> rss_growth_mb=<n>``.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx
import psutil

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from tests.conftest import start_server


class PeakRss:
    """Peak resident set size of a process (bytes), sampled in a thread."""

    def __init__(self, pid: int, every_s: float = 0.02) -> None:
        self.proc = psutil.Process(pid)
        self.every_s = every_s
        self.peak = self.proc.memory_info().rss
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self._stop.is_set():
            self.peak = max(self.peak, self.proc.memory_info().rss)
            time.sleep(self.every_s)

    def __enter__(self) -> PeakRss:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration-s", type=float, default=4500.0, help="simulated run length, s")
    ap.add_argument("--keep", action="store_true", help="keep the data directory")
    args = ap.parse_args()

    data_dir = Path(tempfile.mkdtemp(prefix="hfrr-bench-csv-"))
    srv = start_server(data_dir, "--speed", "max", "--log-level", "warning")
    proc = srv.proc
    try:
        client = srv.client(srv.operator)
        client.timeout = httpx.Timeout(60.0)
        spec = {"controller": "dac", "frequency_hz": 50, "amplitude_um": 200}
        t0 = time.perf_counter()
        r = client.post("/api/rig/start", json={**spec, "duration_s": args.duration_s})
        r.raise_for_status()
        run_id = r.json()["run"]["run_id"]
        while True:
            time.sleep(0.5)
            d = client.get(f"/api/runs/{run_id}").json()
            if not d["live"]:
                break
        run_s = time.perf_counter() - t0
        print(
            f"run {run_id}: {d['outcome']} after {run_s:.1f} s wall, {d['samples']} samples, "
            f"{d['size_bytes'] / 1e6:.0f} MB raw, {d['cycles']} cycles"
        )
        if d["outcome"] != "completed":
            raise SystemExit(f"run ended {d['outcome']} ({d['reason']})")

        base = psutil.Process(proc.pid).memory_info().rss
        n_bytes = 0
        n_lines = 0
        with PeakRss(proc.pid) as rss:
            t1 = time.perf_counter()
            with client.stream("GET", f"/api/runs/{run_id}/samples.csv") as resp:
                resp.raise_for_status()
                for piece in resp.iter_raw(1 << 20):
                    n_bytes += len(piece)
                    n_lines += piece.count(b"\n")
            dt = time.perf_counter() - t1
        growth = (rss.peak - base) / 1e6
        print(
            f"samples.csv: {n_bytes / 1e6:.0f} MB, {n_lines} lines in {dt:.1f} s; "
            f"server RSS {base / 1e6:.0f} MB before, peak {rss.peak / 1e6:.0f} MB"
        )
        print(f"mb_per_s={n_bytes / 1e6 / dt:.1f} rss_growth_mb={growth:.1f}")
        return 0
    finally:
        srv.stop()
        if args.keep:
            print(f"data kept in {data_dir}", file=sys.stderr)
        else:
            shutil.rmtree(data_dir, ignore_errors=True)
        os.sync()


if __name__ == "__main__":
    raise SystemExit(main())
