"""The calibration gate on every standard start: queue starts as REST ones (one gate, in
server/lab/service.py), and the typed ``calibration_warning`` websocket message (real
servers at --speed max; a fresh rig has no calibration and no verification: problems)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from server.model.messages import MESSAGE
from tests.conftest import Server, wait_for, ws_until
from tests.test_server import ws_connect
from tests.test_verification import finish, iso_spec

#: A short ISO 12156-1 run (a standard run) without the heating phase.
STANDARD = iso_spec("reference-high", duration_s=1, fluid_temperature_c=None)


def queued_item(c: Any, item_id: str) -> dict[str, Any] | None:
    """The item once it has left the waiting states (None before)."""
    items = c.get("/api/queue", params={"finished": 10}).json()["items"]
    item = next((i for i in items if i["id"] == item_id), None)
    return item if item and item["status"] in ("done", "running") else None


def test_refuse_policy_refuses_a_queued_standard_run(
    server_factory: Callable[..., Server],
) -> None:
    srv = server_factory("--speed", "max", env={"HFRR_CALIBRATION_POLICY": "refuse"})
    with srv.op() as c:
        r = c.post("/api/queue", json={"spec": STANDARD})
        assert r.status_code == 200, r.text
        item_id = r.json()["added"][0]["id"]
        item = wait_for(lambda: queued_item(c, item_id), 30)
        assert item["status"] == "done" and item["outcome"] == "refused"
        assert item["run_id"] is None
        assert "calibration policy 'refuse'" in item["note"]
        assert "stroke calibration missing" in item["note"]
        assert c.get("/api/rig").json()["state"]["state"] == "idle"
        # a run that follows no standard is not gated: the queue goes on with it
        r = c.post("/api/queue", json={"spec": {"controller": "dac", "duration_s": 1}})
        item = wait_for(lambda: queued_item(c, r.json()["added"][0]["id"]), 30)
        assert item["status"] in ("running", "done") and item["outcome"] != "refused"
        assert item["run_id"] and not item["note"]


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
