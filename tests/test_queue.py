"""The test queue and recipes through the REST API and the CLI, on a real server."""

from __future__ import annotations

import json
import subprocess
import sys
from typing import Any

import pytest

from server.recipes import load_builtin_recipes
from server.scheduling.plan import QueueRequest, expand, recipe_spec
from tests.conftest import Server, wait_for

SHORT = {
    "controller": "dac",
    "frequency_hz": 50,
    "amplitude_um": 200,
    "ramp_s": 0.2,
    "duration_s": 1.0,
}


def test_recipe_to_spec() -> None:
    recipes = load_builtin_recipes()
    iso = recipe_spec(recipes["iso-12156-1"], 0, sample_label="fuel A")
    assert (iso.frequency_hz, iso.amplitude_um, iso.duration_s) == (50.0, 500.0, 4500.0)
    assert iso.normal_force_n == pytest.approx(1.96133)
    assert iso.recipe == "iso-12156-1" and iso.sample_label == "fuel A"
    grid = expand(QueueRequest(recipe="paper-table-iii", condition="all"), recipes)
    assert len(grid) == 16
    assert {(s.frequency_hz, s.amplitude_um) for s in grid} == {
        (f, a) for f in (30.0, 40.0, 50.0, 60.0) for a in (100.0, 150.0, 200.0, 250.0)
    }
    with pytest.raises(ValueError):
        QueueRequest(recipe="iso-12156-1", spec=SHORT)  # type: ignore[arg-type]


def queue(s: Server) -> dict[str, Any]:
    with s.op() as c:
        return c.get("/api/queue").json()


def test_batch_runs_in_order_with_reorder_and_remove(server: Server) -> None:
    with server.op() as c:
        assert c.post("/api/queue/pause").json()["paused"] is True
        batch = [
            {"spec": {**SHORT, "amplitude_um": a}, "sample_label": f"s{a}"}
            for a in (100, 150, 200, 250)
        ]
        r = c.post("/api/queue", json=batch)
        assert r.status_code == 200, r.text
        ids = [i["id"] for i in r.json()["added"]]
        assert c.delete(f"/api/queue/{ids[1]}").status_code == 200  # remove the 150 um one
        order = [ids[3], ids[0], ids[2]]
        assert c.post("/api/queue/reorder", json={"ids": order}).status_code == 200
        assert c.post("/api/queue/reorder", json={"ids": ids}).status_code == 422
        assert c.delete("/api/queue/nope").status_code == 404
        assert [i["id"] for i in queue(server)["items"]] == order
        c.post("/api/queue/resume")
    done = wait_for(
        lambda: (q := queue(server)) and all(i["status"] == "done" for i in q["items"]) and q,
        timeout=60,
    )
    ended = [(i["id"], i["outcome"], i["note"]) for i in done["items"]]
    assert ended == [(i, "completed", None) for i in order]
    run_ids = [i["run_id"] for i in done["items"]]
    assert len(set(run_ids)) == 3
    # runs happened in queue order: run ids carry the start time; events tell the order
    with server.op() as c:
        events = c.get("/api/events", params={"limit": 1000}).json()
    starts = [e["run_id"] for e in events if e["type"] == "state" and e["state"] == "starting"]
    assert starts[-3:] == run_ids


def test_queue_needs_operator_and_validates(server: Server) -> None:
    with server.client(server.viewer) as v:
        assert v.get("/api/queue").status_code == 200
        assert v.post("/api/queue", json={"spec": SHORT}).status_code == 403
    with server.op() as c:
        r = c.post("/api/queue", json={"recipe": "no-such-recipe"})
        assert r.status_code == 422 and "recipe" in r.text
        r = c.post("/api/queue", json={"spec": {**SHORT, "frequency_hz": 999}})
        assert r.status_code == 422 and "frequency_hz" in r.text
        r = c.post("/api/queue", json={"recipe": "paper-table-iii", "condition": 99})
        assert r.status_code == 422


def test_cli_queue_add_and_list(server: Server) -> None:
    base = [sys.executable, "-m", "server.cli", "queue"]
    common = ["--url", server.base, "--token", server.operator]
    with server.op() as c:
        c.post("/api/queue/pause")
    out = subprocess.run(
        [*base, "add", *common, "--spec", json.dumps(SHORT), "--sample", "cli"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 0, out.stderr
    out = subprocess.run([*base, "list", *common], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and "cli" in out.stdout and "queued" in out.stdout
    bad = subprocess.run(
        [*base, "add", "--url", server.base, "--token", "wrong", "--spec", json.dumps(SHORT)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert bad.returncode == 2 and "401" in bad.stderr


def test_restart_keeps_queue_and_never_restarts_the_interrupted_item(
    server_factory: Any, tmp_path: Any
) -> None:
    import signal

    data = tmp_path / "q"
    s = server_factory("--speed", "5", data_dir=data)
    with s.op() as c:
        c.post("/api/queue/pause")
        long_item = c.post("/api/queue", json={"spec": {**SHORT, "duration_s": 300}}).json()
        later = c.post(
            "/api/queue", json=[{"spec": SHORT, "sample_label": f"later{i}"} for i in range(2)]
        ).json()
        c.post("/api/queue/resume")
    long_id = long_item["added"][0]["id"]
    later_ids = [i["id"] for i in later["added"]]
    wait_for(
        lambda: next(i for i in queue(s)["items"] if i["id"] == long_id)["status"] == "running"
    )
    with s.op() as c:
        c.post("/api/queue/pause")
        # the run's row is in the run log (its first commit; a kill within the first flush
        # interval would leave only the queue's record of it)
        run_id = next(i for i in queue(s)["items"] if i["id"] == long_id)["run_id"]
        assert c.get(f"/api/runs/{run_id}").status_code == 200
    s.stop(signal.SIGKILL)
    s2 = server_factory("--speed", "5", data_dir=data)
    q = queue(s2)
    by_id = {i["id"]: i for i in q["items"]}
    assert q["paused"] is True
    assert by_id[long_id]["status"] == "interrupted"
    assert [by_id[i]["status"] for i in later_ids] == ["queued", "queued"]
    with s2.op() as c:
        c.post("/api/queue/resume")
    done = wait_for(
        lambda: (
            all(i["status"] == "done" for i in queue(s2)["items"] if i["id"] in later_ids)
            and queue(s2)
        )
    )
    by_id = {i["id"]: i for i in done["items"]}
    assert by_id[long_id]["status"] == "interrupted"  # never started again by itself
    with s2.op() as c:
        runs = c.get("/api/runs", params={"limit": 10}).json()
    states = {r["run_id"]: r["outcome"] for r in runs["runs"]}
    assert by_id[long_id]["run_id"] in states and states[by_id[long_id]["run_id"]] == "interrupted"


def test_real_hardware_items_wait_for_the_operator() -> None:
    """Without auto-confirm (the serial rig), an item waits until confirmed, then runs."""
    import time

    from server.devices.sim.simulated_rig import SimulatedRig
    from server.runs.manager import RigService
    from server.scheduling.queue import MemoryStore, Queue
    from server.spec import TestSpec

    svc = RigService(SimulatedRig(speed=None), lambda _m: None, rig_id="t")
    svc.start_worker()
    try:
        q = Queue(MemoryStore(), svc, auto_confirm=False)
        (item,) = q.add([TestSpec(**SHORT)], by="op")
        for _ in range(5):
            q.step()
        assert q.items[item.id].status == "awaiting_operator"
        assert svc.machine.state.value == "idle"  # nothing started by itself
        q.confirm(item.id, by="op@bench")
        q.step()
        assert q.items[item.id].status == "running"
        deadline = time.monotonic() + 30
        while q.items[item.id].status != "done" and time.monotonic() < deadline:
            q.step()
            time.sleep(0.02)
        assert q.items[item.id].outcome == "completed"
        assert q.items[item.id].confirmed_by == "op@bench"
    finally:
        svc.shutdown()
