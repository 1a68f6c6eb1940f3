"""The calibration gate on every standard start: queue starts as REST ones (one gate, in
server/lab/service.py), and the typed ``calibration_warning`` websocket message (real
servers at --speed max; a fresh rig has no calibration and no verification: problems)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from server.lab.service import LabService
from server.model.messages import MESSAGE
from server.model.queue import QueueStatus
from server.model.states import RunState
from server.scheduling.queue import Queue
from server.spec import TestSpec
from server.storage.recorder import StorageRecorder
from tests.conftest import Server, wait_for, ws_until
from tests.test_server import ws_connect
from tests.test_storage import _service
from tests.test_verification import finish, iso_spec

#: A short ISO 12156-1 run (a standard run) without the heating phase.
STANDARD = iso_spec("reference-high", duration_s=1, fluid_temperature_c=None)


def queued_item(c: Any, item_id: str) -> dict[str, Any] | None:
    """The item once it has left the waiting states (None before)."""
    items = c.get("/api/queue", params={"finished": 10}).json()["items"]
    item = next((i for i in items if i["id"] == item_id), None)
    return item if item and item["status"] in ("done", "running") else None


def test_refuse_policy_refuses_a_queued_standard_run(tmp_path: Path) -> None:
    """The queue runner with the app's parts (recorder, rig service, lab service, queue)."""
    rec = StorageRecorder(tmp_path / "d", rig_id="rig-q")
    svc = _service(rec)
    try:
        queue = Queue(rec.queue_store(), svc, auto_confirm=True)
        queue.gate = LabService(svc, rec.db.engine, "refuse")
        (item,) = queue.add([TestSpec(**STANDARD)], by="tester")
        queue.step()
        assert item.status is QueueStatus.DONE and item.outcome == "refused"
        assert item.run_id is None and item.note is not None
        assert "calibration policy 'refuse'" in item.note
        assert "stroke calibration missing" in item.note
        assert svc.machine.state is RunState.IDLE and svc.run is None
        stored = {i.id: i for i in rec.queue_store().load()}[item.id]
        assert stored.outcome == "refused" and stored.note == item.note
        assert stored.finished_at is not None and stored.finished_at >= item.created_at
        # a run that follows no standard is not gated: the queue goes on with it
        (plain,) = queue.add([TestSpec(controller="dac", duration_s=0.2)], by="tester")
        queue.step()
        assert plain.status is QueueStatus.RUNNING and plain.run_id and not plain.note
        wait_for(lambda: svc.machine.state is RunState.COMPLETED, 60)
        queue.step()
        assert plain.status is QueueStatus.DONE and plain.outcome is RunState.COMPLETED
        # the finished ones in the order they ended, the refusal first
        assert [i.id for i in queue.snapshot().items] == [item.id, plain.id]
    finally:
        svc.shutdown()
        rec.close()


def test_warn_policy_runs_a_queued_standard_run_and_says_why(
    server_factory: Callable[..., Server],
) -> None:
    srv = server_factory("--speed", "max")  # HFRR_CALIBRATION_POLICY=warn, the default
    with ws_connect(srv) as ws, srv.op() as c:
        ws_until(ws, lambda m: m["type"] == "hello")
        r = c.post("/api/queue", json={"spec": STANDARD})
        assert r.status_code == 200, r.text
        item = wait_for(lambda: queued_item(c, r.json()["added"][0]["id"]), 30)
        run_id = item["run_id"]
        assert run_id and item["outcome"] != "refused"
        assert item["note"].startswith("started with calibration warnings: ")
        assert "stroke calibration missing" in item["note"]
        msg = ws_until(ws, lambda m: m["type"] == "calibration_warning", 30)
        assert MESSAGE.validate_python(msg).type == "calibration_warning"  # typed, parses
        assert msg["run_id"] == run_id and msg["policy"] == "warn" and msg["seq"] > 0
        assert "stroke calibration missing" in msg["warnings"]
        finish(c, run_id)
        events = c.get(f"/api/runs/{run_id}").json()["events"]
        warned = [e for e in events if e["type"] == "calibration_warning"]
        assert len(warned) == 1 and warned[0]["warnings"] == msg["warnings"]
        assert warned[0]["by"] == f"queue:{item['id']}"
        # the REST start goes through the same gate and says it the same way
        r = c.post("/api/rig/start", json=STANDARD)
        assert r.status_code == 200 and r.json()["warnings"] == msg["warnings"]
        rest = ws_until(ws, lambda m: m["type"] == "calibration_warning", 30)
        assert rest["run_id"] == r.json()["run"]["run_id"]
        assert rest["warnings"] == msg["warnings"]
        finish(c, rest["run_id"])
