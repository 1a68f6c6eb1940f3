"""Queue changes over the websocket: every change is a typed ``queue`` message to every
screen (real ``hfrr serve`` and websocket client), and the hub keeps it for a slow client
like a state message."""

from __future__ import annotations

import json
import threading
from typing import Any, cast

from websockets.sync.client import connect

from server.hub import Client
from server.model.messages import MESSAGE, QueueMsg
from server.scheduling.queue import MemoryStore, Queue
from server.spec import TestSpec
from tests.conftest import Server, ws_until

SHORT = {"controller": "dac", "frequency_hz": 50, "amplitude_um": 200, "duration_s": 0.5}


def next_queue(ws: Any, pred: Any = lambda q: True, timeout: float = 30.0) -> dict[str, Any]:
    """The next ``queue`` message whose snapshot satisfies ``pred`` (parsed and checked by
    the typed model first)."""
    msg = ws_until(ws, lambda m: m["type"] == "queue" and pred(m["queue"]), timeout)
    parsed = MESSAGE.validate_python(msg)
    assert isinstance(parsed, QueueMsg)
    snap: dict[str, Any] = msg["queue"]
    return snap


def status_of(snap: dict[str, Any], item_id: str) -> str | None:
    return next((i["status"] for i in snap["items"] if i["id"] == item_id), None)


def waiting_ids(snap: dict[str, Any]) -> list[str]:
    items = [i for i in snap["items"] if i["status"] in ("queued", "awaiting_operator")]
    return [i["id"] for i in sorted(items, key=lambda i: i["position"])]


def test_every_queue_change_reaches_a_viewer_as_a_queue_message(server_factory: Any) -> None:
    s: Server = server_factory("--speed", "max", env={"HFRR_SIM_AUTO_CONFIRM": "false"})
    headers = {"Authorization": f"Bearer {s.viewer}"}
    with connect(s.ws_url, additional_headers=headers, open_timeout=10) as ws, s.op() as c:
        assert json.loads(ws.recv(timeout=10))["type"] == "hello"
        revisions = []

        assert c.post("/api/queue/pause").status_code == 200
        snap = next_queue(ws, lambda q: q["paused"])
        revisions.append(snap["revision"])

        added = c.post("/api/queue", json=[{"spec": SHORT}, {"spec": SHORT}, {"spec": SHORT}])
        assert added.status_code == 200, added.text
        ids = [i["id"] for i in added.json()["added"]]
        snap = next_queue(ws, lambda q: set(ids) <= {i["id"] for i in q["items"]})
        assert waiting_ids(snap) == ids
        revisions.append(snap["revision"])

        order = [ids[2], ids[0], ids[1]]
        assert c.post("/api/queue/reorder", json={"ids": order}).status_code == 200
        snap = next_queue(ws, lambda q: waiting_ids(q) == order)
        revisions.append(snap["revision"])

        assert c.delete(f"/api/queue/{ids[1]}").status_code == 200
        snap = next_queue(ws, lambda q: status_of(q, ids[1]) is None)
        assert waiting_ids(snap) == [ids[2], ids[0]]
        revisions.append(snap["revision"])

        # resumed, the runner puts the head item before the operator (no auto-confirm)
        assert c.post("/api/queue/resume").status_code == 200
        snap = next_queue(ws, lambda q: not q["paused"])
        revisions.append(snap["revision"])
        snap = next_queue(ws, lambda q: status_of(q, ids[2]) == "awaiting_operator")
        revisions.append(snap["revision"])

        assert c.post(f"/api/queue/{ids[2]}/confirm").status_code == 200
        snap = next_queue(ws, lambda q: status_of(q, ids[2]) in ("confirmed", "running"))
        revisions.append(snap["revision"])
        snap = next_queue(ws, lambda q: status_of(q, ids[2]) == "running")
        assert snap["current"] == ids[2]
        revisions.append(snap["revision"])
        snap = next_queue(ws, lambda q: status_of(q, ids[2]) == "done", timeout=60)
        done = next(i for i in snap["items"] if i["id"] == ids[2])
        assert done["outcome"] == "completed" and done["run_id"]
        revisions.append(snap["revision"])

        # each message newer than the one before, and the REST answer agrees with the last
        assert revisions == sorted(revisions) and len(set(revisions)) == len(revisions)
        rest = c.get("/api/queue").json()
        assert rest["revision"] >= revisions[-1]
        assert status_of(rest, ids[2]) == "done"


def test_the_hub_keeps_queue_messages_for_a_slow_client_and_drops_its_pages() -> None:
    async def never(_: str) -> None:  # the client never reads: everything queues up
        raise AssertionError("not sent")

    client = Client(send=never, role="viewer", page_capacity=3, lag_pages=1000)
    for n in range(40):
        client.offer("page", json.dumps({"type": "page", "n": n}))
        if n % 10 == 5:
            client.offer("queue", json.dumps({"type": "queue", "n": n}))
    kept = [json.loads(e.text) for e in client.entries if e.text is not None]
    assert [m["n"] for m in kept if m["type"] == "queue"] == [5, 15, 25, 35]
    assert [m["n"] for m in kept if m["type"] == "page"] == [37, 38, 39]
    assert client.dropped_pages == 37


class _SlowSnapshotStore(MemoryStore):
    """Holds the first snapshot (between reading its revision and its items) until a second
    change has been made, as a REST request and the runner can interleave."""

    def __init__(self) -> None:
        super().__init__()
        self.hold = threading.Event()
        self.held = threading.Event()
        self.released = threading.Event()

    def paused(self) -> bool:
        if self.hold.is_set() and not self.held.is_set():
            self.held.set()
            self.released.wait(timeout=2.0)
        return super().paused()


def test_queue_changes_from_two_threads_go_out_in_revision_order() -> None:
    store = _SlowSnapshotStore()
    queue = Queue(store, cast(Any, None), auto_confirm=False)
    sent: list[int] = []
    queue.on_change = lambda snap: sent.append(snap.revision)
    spec = TestSpec.model_validate(SHORT)

    store.hold.set()
    first = threading.Thread(target=queue.add, args=([spec], "a"))
    first.start()
    assert store.held.wait(timeout=10)  # the first change's snapshot is under way
    second = threading.Thread(target=queue.add, args=([spec], "b"))
    second.start()
    second.join(timeout=0.5)  # it waits for the first snapshot to go out (or is done)
    store.released.set()
    first.join(timeout=10)
    second.join(timeout=10)

    assert queue.revision == 2
    assert sent == sorted(set(sent)) and sent[-1] == 2
