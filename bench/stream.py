"""Websocket streaming figures: N clients for D seconds on a DAC test at speed 1.

Starts a real ``hfrr serve`` (sim rig, speed 1) on a free loopback port, starts a long DAC
test, and measures for 1 client and then for 10 clients: pages per second per client, the
sample-to-client latency (receive time minus the production time of the newest sample in
each page; also of the oldest), the server process's CPU % of one core and the overrun count.

    .venv/bin/python bench/stream.py [--seconds 30] [--clients 10]

Last line: ``p99_ms=<n> overruns=<n> cpu_1=<pct> cpu_10=<pct>``
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import psutil
from websockets.sync.client import connect

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from tests.conftest import Server, start_server


def client(srv: Server, seconds: float, out: dict[str, list[float]], go: threading.Event) -> None:
    pages = 0
    lat_new: list[float] = []
    lat_old: list[float] = []
    headers = {"Authorization": f"Bearer {srv.operator}"}
    with connect(srv.ws_url, additional_headers=headers, open_timeout=10) as ws:
        t_end = None
        while t_end is None or time.time() < t_end:
            try:
                raw = ws.recv(timeout=1.0)
            except TimeoutError:
                continue
            now = time.time()
            if t_end is None:  # read and discard until the measurement starts
                if go.is_set():
                    t_end = now + seconds
                continue
            m = json.loads(raw)
            if m["type"] == "page" and m["produced_at"] > 0:
                pages += 1
                lat_new.append(now - m["produced_at"])
                lat_old.append(now - m["oldest_at"])
    out["pages_per_s"].append(pages / seconds)
    out["lat_new"].extend(lat_new)
    out["lat_old"].extend(lat_old)


def measure(srv: Server, n_clients: int, seconds: float) -> dict[str, float]:
    out: dict[str, list[float]] = {"pages_per_s": [], "lat_new": [], "lat_old": []}
    go = threading.Event()
    threads = [
        threading.Thread(target=client, args=(srv, seconds, out, go)) for _ in range(n_clients)
    ]
    for t in threads:
        t.start()
    time.sleep(1.0)
    proc = psutil.Process(srv.proc.pid)
    with srv.op() as c:
        over0 = c.get("/api/rig").json()["health"]["overruns"]
    cpu0 = proc.cpu_times()
    t0 = time.monotonic()
    go.set()
    for t in threads:
        t.join()
    cpu1 = proc.cpu_times()
    wall = time.monotonic() - t0
    with srv.op() as c:
        over1 = c.get("/api/rig").json()["health"]["overruns"]
    cpu = (cpu1.user + cpu1.system - cpu0.user - cpu0.system) / wall * 100.0
    new = np.array(out["lat_new"]) * 1e3
    old = np.array(out["lat_old"]) * 1e3
    return {
        "clients": n_clients,
        "pages_per_s_per_client": float(np.mean(out["pages_per_s"])),
        "p50_ms": float(np.percentile(new, 50)),
        "p99_ms": float(np.percentile(new, 99)),
        "oldest_p50_ms": float(np.percentile(old, 50)),
        "oldest_p99_ms": float(np.percentile(old, 99)),
        "cpu_pct": cpu,
        "overruns": over1 - over0,
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--clients", type=int, default=10)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        srv = start_server(Path(tmp), "--speed", "1")
        try:
            spec = {
                "controller": "dac",
                "frequency_hz": 50,
                "amplitude_um": 200,
                "duration_s": 3 * args.seconds + 60,
            }
            with srv.op() as c:
                r = c.post("/api/rig/start", json=spec)
                r.raise_for_status()
            time.sleep(2.0)
            one = measure(srv, 1, args.seconds)
            many = measure(srv, args.clients, args.seconds)
        finally:
            srv.stop()
    for row in (one, many):
        print(
            f"clients={row['clients']:>2} pages/s/client={row['pages_per_s_per_client']:.1f} "
            f"latency newest p50={row['p50_ms']:.1f} ms p99={row['p99_ms']:.1f} ms "
            f"(oldest sample in page p50={row['oldest_p50_ms']:.1f} p99={row['oldest_p99_ms']:.1f})"
            f" cpu={row['cpu_pct']:.1f}% overruns={row['overruns']}"
        )
    p99 = max(one["p99_ms"], many["p99_ms"])
    overruns = int(one["overruns"] + many["overruns"])
    print(
        f"p99_ms={p99:.1f} overruns={overruns} cpu_1={one['cpu_pct']:.1f} "
        f"cpu_10={many['cpu_pct']:.1f}"
    )


if __name__ == "__main__":
    main()
