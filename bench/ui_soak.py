"""Soak the dashboard: the page open on a running test for a few minutes, in headless Chromium.

Starts ``hfrr serve`` (simulated rig, ``--speed 1`` by default) in a temporary data directory,
starts a long DAC test through the REST API, opens the dashboard as the operator and measures,
after a warm-up:

* redraws per second: the page's ``window.__redraws`` counter (frames in which a live figure
  was redrawn), overall and per interval (the lowest interval is the "sustained" rate);
* JS heap: ``Runtime.getHeapUsage`` (CDP) after a forced garbage collection at the start and
  at the end; the growth is what the page keeps, not garbage waiting for collection;
* long tasks (> 50 ms) from a ``PerformanceObserver('longtask')`` installed before the page's
  own scripts; the DOM node count at start and end; dropped websocket pages (server side).

Targets: >= 15 redraws/s sustained, heap growth < 20 MB (MB = 2**20 bytes here).
The last line is exactly ``redraws_per_s=<n> heap_growth_mb=<n>``.

    .venv/bin/python bench/ui_soak.py              # 5 minutes
    .venv/bin/python bench/ui_soak.py --minutes 2

Needs Debian's chromium (/usr/bin/chromium) and the playwright Python package (never
``playwright install``). The server is on 127.0.0.1 only; nothing leaves the machine.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from tests.conftest import CHROMIUM, CHROMIUM_FLAGS, start_server

LONGTASK_OBSERVER = """
window.__longtasks = {count: 0, total_ms: 0, max_ms: 0};
try {
  new PerformanceObserver((list) => {
    for (const e of list.getEntries()) {
      const lt = window.__longtasks;
      lt.count += 1; lt.total_ms += e.duration; lt.max_ms = Math.max(lt.max_ms, e.duration);
    }
  }).observe({entryTypes: ["longtask"]});
} catch (err) { window.__longtasks.error = String(err); }
"""
PAGE_STATS = """() => ({
  redraws: window.__redraws || 0,
  draw_ms: window.__drawMsTotal || 0,
  plots: window.__plotStats || {},
  figures: Object.fromEntries(Object.entries(window.__figures || {})
    .map(([k, f]) => [k, {reacts: f.reacts, swaps: f.swaps}])),
  longtasks: window.__longtasks || {},
  dom_nodes: document.getElementsByTagName('*').length,
  amplitude: document.getElementById('latest-amplitude').dataset.value,
  health: document.getElementById('health').dataset.health,
})"""
MIB = 1024 * 1024


def heap_used(cdp: Any, collect: bool) -> float:
    if collect:
        cdp.send("HeapProfiler.collectGarbage")
    return float(cdp.send("Runtime.getHeapUsage")["usedSize"])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--minutes", type=float, default=5.0, help="measured time (default 5)")
    ap.add_argument("--warmup-s", type=float, default=15.0, help="unmeasured start (default 15)")
    ap.add_argument("--interval-s", type=float, default=30.0, help="report every (default 30)")
    ap.add_argument("--speed", default="1", help="simulated rig speed (default 1 = real time)")
    ap.add_argument("--frequency-hz", type=float, default=50.0)
    ap.add_argument("--amplitude-um", type=float, default=200.0)
    ap.add_argument("--strict", action="store_true", help="exit 1 when a target is missed")
    args = ap.parse_args(argv)

    from playwright.sync_api import sync_playwright

    if not Path(CHROMIUM).exists():
        raise SystemExit(f"{CHROMIUM} not found: apt-get install -y chromium")
    measured_s = args.minutes * 60.0
    with tempfile.TemporaryDirectory(prefix="hfrr-soak-") as tmp:
        data_dir = Path(tmp)
        srv = start_server(data_dir, "--speed", args.speed)
        base = srv.base
        try:
            tokens = srv.tokens()
            op = srv.op()
            duration_s = (args.warmup_s + measured_s + 120.0) * float(args.speed)
            spec = {
                "controller": "dac",
                "frequency_hz": args.frequency_hz,
                "amplitude_um": args.amplitude_um,
                "duration_s": min(duration_s, 86400.0),
                "sample_label": "ui soak",
            }
            r = op.post("/api/rig/start", json=spec)
            r.raise_for_status()
            run_id = r.json()["run"]["run_id"]
            print(f"run {run_id}: {spec}", flush=True)
            with sync_playwright() as pw:
                browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_FLAGS)
                page = browser.new_page(viewport={"width": 1500, "height": 1100})
                page.add_init_script(LONGTASK_OBSERVER)
                outside: list[str] = []

                def record(req: Any) -> None:
                    if not req.url.startswith((base, "data:", "blob:")):
                        outside.append(req.url)

                page.on("request", record)
                page.goto(f"{base}/login?token={tokens['operator']}")
                page.wait_for_function(
                    "() => document.getElementById('latest-amplitude').dataset.value !== ''",
                    timeout=60000,
                )
                page.wait_for_timeout(args.warmup_s * 1000)
                cdp = page.context.new_cdp_session(page)
                cdp.send("HeapProfiler.enable")
                h0 = heap_used(cdp, collect=True)
                s0 = page.evaluate(PAGE_STATS)
                t0 = time.monotonic()
                print(
                    f"start: heap {h0 / MIB:.1f} MB, dom {s0['dom_nodes']} nodes, "
                    f"amplitude {float(s0['amplitude']):.3f} um",
                    flush=True,
                )
                rates: list[float] = []
                prev_t, prev = t0, s0
                while True:
                    left = t0 + measured_s - time.monotonic()
                    if left <= 0:
                        break
                    page.wait_for_timeout(min(args.interval_s, left) * 1000)
                    now = time.monotonic()
                    cur = page.evaluate(PAGE_STATS)
                    rate = (cur["redraws"] - prev["redraws"]) / (now - prev_t)
                    rates.append(rate)
                    frames = max(1, cur["redraws"] - prev["redraws"])
                    lt = cur["longtasks"]
                    print(
                        f"t={now - t0:6.0f} s  redraws/s {rate:5.1f}  "
                        f"ms/frame {(cur['draw_ms'] - prev['draw_ms']) / frames:5.1f}  "
                        f"heap {heap_used(cdp, collect=False) / MIB:6.1f} MB  "
                        f"long tasks {lt.get('count', 0)}  dom {cur['dom_nodes']}  "
                        f"health {cur['health']}",
                        flush=True,
                    )
                    prev_t, prev = now, cur
                t1 = time.monotonic()
                s1 = page.evaluate(PAGE_STATS)
                h1 = heap_used(cdp, collect=True)
                browser.close()
            rig = op.get("/api/rig").json()
            op.post("/api/rig/stop")
        finally:
            srv.stop()

    redraws_per_s = (s1["redraws"] - s0["redraws"]) / (t1 - t0)
    growth_mb = (h1 - h0) / MIB
    lt, lt0 = s1["longtasks"], s0["longtasks"]
    for name, (draws, ms) in s1["plots"].items():
        d0, m0 = s0["plots"].get(name, [0, 0])
        n = max(1, draws - d0)
        fig, fig0 = s1["figures"].get(name, {}), s0["figures"].get(name, {})
        reacts = fig.get("reacts", 0) - fig0.get("reacts", 0)
        swaps = fig.get("swaps", 0) - fig0.get("swaps", 0)
        print(
            f"{name}: {(draws - d0) / (t1 - t0):.1f} draws/s, {(ms - m0) / n:.1f} ms each "
            f"(synchronous part); {reacts} full Plotly.react, {swaps} data-only swaps"
        )
    print(
        f"long tasks (> 50 ms) while measured: {lt.get('count', 0) - lt0.get('count', 0)} "
        f"(total {lt.get('total_ms', 0) - lt0.get('total_ms', 0):.0f} ms); over the page's "
        f"life, load included: {lt.get('count', 0)}, longest {lt.get('max_ms', 0):.0f} ms"
    )
    print(f"dom nodes: {s0['dom_nodes']} -> {s1['dom_nodes']}")
    print(f"heap after GC: {h0 / MIB:.1f} MB -> {h1 / MIB:.1f} MB")
    print(f"lowest interval: {min(rates) if rates else redraws_per_s:.1f} redraws/s")
    print(f"server: dropped pages {rig.get('dropped_pages')}, overruns {rig['health']['overruns']}")
    print(f"requests outside the server: {len(outside)}")
    ok = redraws_per_s >= 15 and (min(rates) if rates else 0) >= 15 and growth_mb < 20
    print(f"targets (>= 15 redraws/s sustained, heap growth < 20 MB): {'met' if ok else 'MISSED'}")
    print(f"redraws_per_s={redraws_per_s:.1f} heap_growth_mb={growth_mb:.2f}")
    return 0 if ok or not args.strict else 1


if __name__ == "__main__":
    sys.exit(main())
