"""Each rig's live status, published into the shared run database (table ``lab_status``).

A :class:`LabPublisher` thread (never the event loop, never the control worker) writes this
rig's :class:`RigStatus` every ``every_s`` (0.5 s) and within ``poll_s`` (50 ms) of a state
transition (it watches the state machine's transition counter). Readers — any rig's
``GET /api/lab`` — read the table; there is no LISTEN/NOTIFY, the lab page polls that route
(so it works on SQLite and PostgreSQL alike). A row whose ``last_seen`` is older than
:data:`STALE_S` is shown stale: that rig stopped publishing (killed, cut off, shut down).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from typing import Any

from pydantic import BaseModel, Field
from sqlalchemy import Engine, insert, select, update

from server.model.events import StateChange
from server.model.states import RunState
from server.periodic import Periodic
from server.runs.manager import RigService
from server.storage import schema

log = logging.getLogger("hfrr.lab")

#: A rig not seen for longer than this is stale, s.
STALE_S = 3.0


class RigStatus(BaseModel):
    """What a rig publishes (units in the names; times unix s)."""

    rig_id: str
    kind: str = Field("", description="sim or serial")
    state: str
    phase: str | None = Field(None, description="heating / stabilising / motion, else null")
    run_id: str | None = None
    operator: str | None = None
    recipe: str | None = None
    fluid: str | None = None
    verification: bool = False
    time_left_s: float | None = None
    elapsed_s: float | None = None
    friction_coefficient: float | None = None
    film_pct: float | None = None
    fluid_temperature_c: float | None = None
    trips: int = Field(0, description="trips in this server's recent events")
    trip_reason: str | None = Field(None, description="the latched trip, if any")
    start_warnings: list[str] = Field(
        default_factory=list, description="warnings of the last start (calibration policy)"
    )
    transition_seq: int = 0
    published_at: float = 0.0


class LabRig(RigStatus):
    """A rig as ``GET /api/lab`` lists it: its status, when it was seen, quality problems."""

    last_seen: float
    age_s: float
    stale: bool
    problems: list[str] = Field(default_factory=list, description="verification/calibration")


_PHASES = {
    RunState.HEATING: "heating",
    RunState.STABILISING: "stabilising",
    RunState.STARTING: "motion",
    RunState.RUNNING: "motion",
}


def _finite(v: float | None) -> float | None:
    return None if v is None or v != v or v in (float("inf"), float("-inf")) else float(v)


def rig_status(service: RigService, start_warnings: list[str]) -> RigStatus:
    """This rig's status from the worker's snapshot (any thread)."""
    snap = service.snapshot()
    state = snap.state.state
    run = snap.run
    latest = snap.latest
    slow = snap.slow or {}
    active = state in _PHASES
    trips = sum(
        1 for e in list(service.events) if isinstance(e, StateChange) and e.state == "tripped"
    )
    temp = latest.fluid_temperature_c if latest is not None and active else None
    return RigStatus(
        rig_id=service.rig_id,
        kind=snap.rig.kind,
        state=state.value,
        phase=_PHASES.get(state),
        run_id=run.run_id if run else None,
        operator=(run.spec.operator or run.by) if run else None,
        recipe=run.spec.recipe if run else None,
        fluid=run.spec.fluid if run else None,
        verification=bool(run and run.spec.verification),
        time_left_s=_finite(run.time_left_s) if run and active else None,
        elapsed_s=_finite(run.elapsed_s) if run else None,
        friction_coefficient=_finite(latest.friction_coefficient) if latest else None,
        film_pct=_finite(latest.film_pct) if latest else None,
        fluid_temperature_c=_finite(temp if temp is not None else slow.get("fluid_temperature_c")),
        trips=trips,
        trip_reason=snap.state.reason if state is RunState.TRIPPED else None,
        start_warnings=list(start_warnings),
        transition_seq=snap.state.transition_seq,
        published_at=time.time(),
    )


def write_status(engine: Engine, status: RigStatus) -> None:
    """Upsert the rig's row (only this rig writes it, so update-then-insert is safe)."""
    t = schema.lab_status
    values: dict[str, Any] = {
        "last_seen": status.published_at,
        "state": status.state,
        "status_json": status.model_dump_json(),
    }
    with engine.begin() as conn:
        done = conn.execute(update(t).where(t.c.rig_id == status.rig_id).values(**values))
        if done.rowcount == 0:
            conn.execute(insert(t).values(rig_id=status.rig_id, **values))


def read_lab(engine: Engine, now: float | None = None) -> list[LabRig]:
    """Every rig that ever published, sorted by id, with ``stale`` and ``age_s``."""
    now = time.time() if now is None else now
    t = schema.lab_status
    with engine.connect() as conn:
        rows = conn.execute(select(t).order_by(t.c.rig_id)).all()
    out = []
    for row in rows:
        status = RigStatus.model_validate_json(row.status_json)
        age = max(0.0, now - float(row.last_seen))
        out.append(
            LabRig(**status.model_dump(), last_seen=row.last_seen, age_s=age, stale=age > STALE_S)
        )
    return out


class LabPublisher:
    """The publishing thread; ``start`` / ``stop`` from the app's lifespan."""

    def __init__(
        self,
        service: RigService,
        engine: Engine,
        *,
        every_s: float = 0.5,
        poll_s: float = 0.05,
        on_transition: Callable[[RigStatus], None] | None = None,
    ) -> None:
        self.service = service
        self.engine = engine
        self.every_s = every_s
        self.poll_s = poll_s
        self.on_transition = on_transition
        self.start_warnings: list[str] = []
        self.published = 0
        self.errors = 0
        self._last_seq = -1
        self._last_at = 0.0
        self._periodic = Periodic("hfrr-lab-status", self._step, poll_s)

    def start(self) -> None:
        self._periodic.start()

    def stop(self, timeout_s: float = 5.0) -> None:
        self._periodic.stop(timeout_s)

    def _step(self) -> None:
        """Publish on a state change, else every ``every_s``."""
        seq = self.service.machine.last.seq if self.service.machine.last else 0
        now = time.monotonic()
        if seq != self._last_seq or now - self._last_at >= self.every_s:
            self._publish(changed=seq != self._last_seq and self._last_seq >= 0)
            self._last_seq, self._last_at = seq, now

    def _publish(self, *, changed: bool) -> None:
        try:
            status = rig_status(self.service, self.start_warnings)
            write_status(self.engine, status)
            self.published += 1
            if changed and self.on_transition is not None:
                self.on_transition(status)
        except Exception:  # the database is away: keep trying, the rig goes on regardless
            self.errors += 1
            if self.errors in (1, 10) or self.errors % 1000 == 0:
                log.exception("lab status not published (%d failures)", self.errors)
