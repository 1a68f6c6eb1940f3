"""Six ISO 12156-1 runs back to back on one server at ``--speed max``: does memory stay flat?

Starts the real server (``tests.conftest`` ``start_server``, simulated rig, ``--speed max``)
on a fresh data directory, and ``--runs`` times starts the ISO 12156-1 recipe (4500 s, with
its bath heating) through ``POST /api/rig/start``, waits for the run to be stored (not
``live``, and its conformance, written last, there), and reads the server's RSS
(``/proc/<pid>/status`` VmRSS) then. ``rss_growth_mb`` is the RSS at the end of the last
run minus that at the end of the first (MB = 2^20 B).

    .venv/bin/python bench/soak.py [--runs 6] [--duration-s 4500]

The last line is ``rss_growth_mb=<n> rss_first_mb=<n> rss_last_mb=<n> runs=<n>``.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from server.scheduling.plan import QueueRequest, expand
from tests.conftest import start_server, wait_for


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    raise RuntimeError("no VmRSS")


def ok(r: Any) -> Any:
    """The response if the start was taken, None while the rig is still ending a run."""
    if r.status_code == 409:
        return None
    assert r.status_code == 200, r.text
    return r


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=6)
    ap.add_argument("--duration-s", type=float, default=None, help="shorten each run, s")
    args = ap.parse_args()
    req: dict[str, Any] = {"recipe": "iso-12156-1", "condition": 0, "sample_label": "soak"}
    spec = expand(QueueRequest.model_validate(req))[0]
    if args.duration_s:
        spec = spec.model_copy(update={"duration_s": args.duration_s})
    body = spec.model_dump(mode="json")
    data_dir = Path(tempfile.mkdtemp(prefix="hfrr-bench-soak-"))
    srv = start_server(data_dir, "--speed", "max")
    rss: list[float] = []
    try:
        print(f"server pid {srv.proc.pid}: RSS at start {rss_mb(srv.proc.pid):.0f} MB", flush=True)
        with srv.op() as c:
            for i in range(args.runs):
                t0 = time.perf_counter()
                r = wait_for(lambda: ok(c.post("/api/rig/start", json=body)), 60, every=0.2)
                run_id = r.json()["run"]["run_id"]

                def stored(run_id: str = run_id) -> Any:
                    d = c.get(f"/api/runs/{run_id}").json()
                    done = not d["live"] and d["outcome"] not in ("starting",)
                    return d if done and d.get("conformance") is not None else None

                d = wait_for(stored, 900, every=0.5)
                rss.append(rss_mb(srv.proc.pid))
                print(
                    f"run {i + 1}: {d['outcome']} {d['samples']} samples, "
                    f"{time.perf_counter() - t0:.1f} s wall, RSS {rss[-1]:.0f} MB",
                    flush=True,
                )
    finally:
        srv.stop()
        shutil.rmtree(data_dir, ignore_errors=True)
    growth = rss[-1] - rss[0]
    print(
        f"rss_growth_mb={growth:.1f} rss_first_mb={rss[0]:.1f} rss_last_mb={rss[-1]:.1f} "
        f"runs={len(rss)}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
