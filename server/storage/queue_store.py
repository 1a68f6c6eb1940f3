"""The test queue's items and paused flag in the run database (per rig)."""

from __future__ import annotations

import json

from sqlalchemy import Connection, Engine, delete, insert, select, update

from server.model.queue import QueueItem, QueueStatus
from server.storage import schema


class SqlQueueStore:
    """The queue store (``server.scheduling.queue.QueueStore``) over the run database."""

    def __init__(self, engine: Engine, rig_id: str) -> None:
        self.engine = engine
        self.rig_id = rig_id
        self._paused_key = f"queue_paused:{rig_id}"

    def load(self) -> list[QueueItem]:
        q = schema.queue_items
        with self.engine.connect() as conn:
            rows = conn.execute(
                select(q).where(q.c.rig_id == self.rig_id, q.c.status != QueueStatus.REMOVED.value)
            ).all()
        return [
            QueueItem.model_validate({**r._mapping, "spec": json.loads(r.spec_json)}) for r in rows
        ]

    def save(self, item: QueueItem) -> None:
        self.save_many([item])

    def save_many(self, items: list[QueueItem]) -> None:
        """Save ``items`` in one transaction (a reorder of thousands: one commit, not one
        fsync per item)."""
        with self.engine.begin() as conn:
            for item in items:
                self._save(conn, item)

    def _save(self, conn: Connection, item: QueueItem) -> None:
        q = schema.queue_items
        values = {
            "rig_id": self.rig_id,
            "position": item.position,
            "status": item.status.value,
            "spec_json": item.spec.model_dump_json(),
            "run_id": item.run_id,
            "outcome": None if item.outcome is None else str(item.outcome),
            "created_at": item.created_at,
            "created_by": item.created_by,
            "confirmed_by": item.confirmed_by,
            "note": item.note,
            "started_at": item.started_at,
            "finished_at": item.finished_at,
        }
        done = conn.execute(update(q).where(q.c.id == item.id).values(**values)).rowcount
        if not done:
            conn.execute(insert(q).values(id=item.id, **values))

    def paused(self) -> bool:
        kv = schema.kv
        with self.engine.connect() as conn:
            v = conn.execute(select(kv.c.value).where(kv.c.key == self._paused_key)).scalar()
        return v == "1"

    def set_paused(self, paused: bool) -> None:
        kv = schema.kv
        with self.engine.begin() as conn:
            conn.execute(delete(kv).where(kv.c.key == self._paused_key))
            conn.execute(insert(kv).values(key=self._paused_key, value="1" if paused else "0"))
