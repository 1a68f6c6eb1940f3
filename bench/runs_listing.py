"""``GET /api/runs`` with filters on a run log of 10,000 runs (issue 15: < 100 ms).

Fills a fresh data directory's database with ``--runs`` finished runs through the storage
layer (``RunDatabase.insert_run``, rows as the recorder writes them: a real spec and a real
summary JSON each, spread over ``--days`` at eight a day, three rigs, ten operators, 500
sample labels, mixed outcomes), starts the real server on it (``tests.conftest``
``start_server``, simulated rig) and times the listing, default page (50), with each filter
and with no filter, ``--repeat`` times each over HTTP on loopback.

    .venv/bin/python bench/runs_listing.py [--runs 10000] [--repeat 20]

The last line is ``list_ms_p95=<n> list_ms_median=<n> runs=<n>`` (p95 over every request).
"""

from __future__ import annotations

import argparse
import random
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from server.model.summary import RunSummary
from server.spec import TestSpec
from server.storage.db import RunDatabase, default_url
from server.storage.runfile import spec_columns
from server.storage.schema import RunColumns
from tests.conftest import start_server

OUTCOMES = ("completed", "completed", "completed", "stopped", "tripped", "interrupted", "failed")


def fill(data_dir: Path, n: int, days: float) -> tuple[float, float]:
    """Insert ``n`` runs; returns (first, last) started_at (unix s)."""
    rnd = random.Random(15)
    db = RunDatabase(default_url(data_dir))
    t_end = time.time()
    t0 = t_end - days * 86400.0
    rows: list[RunColumns] = []
    for i in range(n):
        started = t0 + (t_end - t0) * i / n
        spec = TestSpec(
            duration_s=4500.0,
            recipe="iso-12156-1",
            operator=f"op{rnd.randrange(10)}",
            sample_label=f"S-{rnd.randrange(500)}",
            specimen_label=f"B-{i}",
        )
        summary = RunSummary(
            samples=45_000_000, cycles=225_000, elapsed_s=4500.0, amplitude_um=200.0
        )
        rig = f"rig-{rnd.randrange(3)}"
        run_id = f"{rig}-{i:06d}"
        rows.append(
            {
                "id": run_id,
                "rig_id": rig,
                **spec_columns(spec),
                "started_by": "bench",
                "started_at": started,
                "ended_at": started + 4700.0,
                "state": rnd.choice(OUTCOMES),
                "values_json": "{}",
                "summary_json": summary.model_dump_json(),
                "raw_path": f"runs/{run_id}.hfrr",
                "raw_bytes": 360_000_000,
                "samples": 45_000_000,
                "elapsed_s": 4500.0,
            }
        )
    with db.engine.begin() as conn:
        for start in range(0, n, 1000):
            from sqlalchemy import insert

            from server.storage import schema

            conn.execute(insert(schema.runs), [dict(r) for r in rows[start : start + 1000]])
    db.dispose()
    return t0, t_end


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=10_000)
    ap.add_argument("--days", type=float, default=1250.0, help="span of the runs' start times")
    ap.add_argument("--repeat", type=int, default=20)
    args = ap.parse_args()
    data_dir = Path(tempfile.mkdtemp(prefix="hfrr-bench-list-"))
    try:
        t_fill = time.perf_counter()
        t0, t1 = fill(data_dir, args.runs, args.days)
        print(f"filled {args.runs} runs in {time.perf_counter() - t_fill:.1f} s", flush=True)
        mid = time.strftime("%Y-%m-%d", time.gmtime((t0 + t1) / 2))
        filters: dict[str, dict[str, str]] = {
            "none": {},
            "outcome": {"outcome": "tripped"},
            "since": {"since": mid},
            "until": {"until": mid},
            "day": {"since": mid, "until": mid},
            "operator": {"operator": "op3"},
            "sample": {"sample": "S-42"},
            "rig": {"rig": "rig-1"},
            "combined": {"outcome": "completed", "operator": "op3", "rig": "rig-2"},
            "offset": {"offset": "5000"},
        }
        srv = start_server(data_dir)
        times: list[float] = []
        try:
            with srv.client(srv.viewer) as v:
                for name, params in filters.items():
                    r = v.get("/api/runs", params=params)
                    assert r.status_code == 200, r.text
                    total = r.json()["total"]
                    own: list[float] = []
                    for _ in range(args.repeat):
                        t = time.perf_counter()
                        r = v.get("/api/runs", params=params)
                        own.append((time.perf_counter() - t) * 1e3)
                        assert r.status_code == 200
                    times += own
                    print(
                        f"{name:9s} total={total:6d} median={np.median(own):6.1f} ms "
                        f"p95={np.percentile(own, 95):6.1f} ms",
                        flush=True,
                    )
        finally:
            srv.stop()
        p95 = float(np.percentile(times, 95))
        med = float(np.median(times))
        print(f"list_ms_p95={p95:.1f} list_ms_median={med:.1f} runs={args.runs}")
    finally:
        shutil.rmtree(data_dir, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
