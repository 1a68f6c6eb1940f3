"""Typed websocket messages, and the state and run descriptions REST shares with them.

Every message has a ``type`` literal and a per-connection increasing ``seq`` (> 0) that the
hub assigns when it sends; the models are built once without it (``seq`` = 0) and
serialised once for all clients. :data:`MESSAGE` parses any of them (the tests' client).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Annotated, Literal

from pydantic import AliasChoices, BaseModel, Field, TypeAdapter, field_serializer

from server.devices.rig import RigHealth, RigInfo
from server.model.cycles import CycleBatch, CycleMetrics
from server.model.queue import QueueSnapshot
from server.model.states import RunState
from server.model.summary import RunSummary
from server.model.values import Values
from server.spec import TestSpec

SCHEMA_VERSION = 1


class Health(RigHealth):
    """The rig's health and the control worker's."""

    worker_alive: bool = False
    link_ok: bool | None = Field(None, description="samples or status arrive from the rig")


class StateInfo(BaseModel):
    """The current state and the transition that led to it."""

    state: RunState
    previous: RunState | None = None
    transition_seq: int = Field(0, validation_alias=AliasChoices("transition_seq", "seq"))
    at: float | None = Field(None, description="unix time of the transition, s")
    run_id: str | None = None
    reason: str | None = None
    values: Values = Field(default_factory=dict)
    by: str | None = None


class RunInfo(BaseModel):
    """The current (or last) run as the worker knows it."""

    run_id: str
    spec: TestSpec
    state: RunState
    started_at: float = Field(description="unix s")
    ended_at: float | None = Field(None, description="unix s")
    elapsed_s: float = 0.0
    duration_s: float
    reason: str | None = None
    summary: RunSummary | None = Field(None, description="set when the run has ended")
    by: str | None = None
    time_left_s: float | None = Field(
        None,
        description="test time to go, s: null while heating, settle left + duration while "
        "stabilising, null once ended",
    )


class RigView(RigInfo):
    """The rig's description with its health (the ``hello`` message)."""

    health: Health


class _Msg(BaseModel):
    seq: int = Field(0, ge=0, description="per-connection sequence number, assigned on send")


class Hello(_Msg):
    type: Literal["hello"] = "hello"
    schema_version: int = SCHEMA_VERSION
    rig: RigView
    state: StateInfo
    run: RunInfo | None = None
    role: str
    latest: CycleMetrics | None = None


class State(_Msg):
    type: Literal["state"] = "state"
    state: StateInfo
    run: RunInfo | None = None


class Page(_Msg):
    type: Literal["page"] = "page"
    run_id: str | None
    decimation: int
    produced_at: float = Field(0.0, description="unix time the newest sample was produced, s")
    oldest_at: float = Field(0.0, description="unix time the oldest sample was produced, s")
    columns: dict[str, list[float]] = Field(
        description="columnar samples: t_s, position_um, voltage_v, friction_n, amplitude_um, "
        "target_um, and contact_potential_v (V) when the rig has a contact channel"
    )
    slow: dict[str, list[float | None]] | None = Field(
        None,
        description="slow channels (SLOW_COLUMNS: t_s, fluid_temperature_c, heater_duty, "
        "ambient_temperature_c, ambient_rh_pct), <= 10 rows; null: none in this page",
    )
    t_motion_s: float | None = Field(
        None, description="rig time of the current run's motion start, s (null before)"
    )


class Cycles(_Msg):
    """The cycles completed since the last message, oldest first (one message per block or
    page interval instead of one per cycle: 250 cycles/s at --speed 5 times every viewer)."""

    type: Literal["cycles"] = "cycles"
    run_id: str
    metrics: list[CycleMetrics]

    @classmethod
    def of(cls, run_id: str, batch: CycleBatch) -> Cycles:
        """The message of the analyzer's ``batch``, unvalidated (its rows are CycleMetrics by
        construction): ``metrics`` is the batch itself, a sequence whose rows are made when
        read or sent, so a publisher that drops the message (``hfrr batch``) never makes
        them. The server's publisher turns it into a list before merging."""
        return cls.model_construct(run_id=run_id, metrics=batch)  # type: ignore[arg-type]

    @field_serializer("metrics")
    def _metrics_list(self, metrics: Sequence[CycleMetrics]) -> list[CycleMetrics]:
        return metrics if isinstance(metrics, list) else list(metrics)


class TripMsg(_Msg):
    type: Literal["trip"] = "trip"
    run_id: str | None
    reason: str
    values: Values = Field(default_factory=dict)


class CalibrationWarning(_Msg):
    """A standard run has started although the rig's verification or calibration is overdue
    or failed (the calibration policy ``warn`` let it start): ``warnings`` in words."""

    type: Literal["calibration_warning"] = "calibration_warning"
    run_id: str | None
    warnings: list[str]
    policy: str = "warn"


class Heartbeat(_Msg):
    type: Literal["heartbeat"] = "heartbeat"
    time: float
    health: Health
    dropped_pages: int = 0


class QueueMsg(_Msg):
    """The queue after a change: an add, reorder, removal, confirmation, pause or resume, or
    an item's start or end. Every screen shows it at once (no polling). Kept by the hub
    like ``state`` (never dropped for a slow client); ``queue.revision`` orders it against
    the REST answers (GET /api/queue and the changes' replies), which have the same shape."""

    type: Literal["queue"] = "queue"
    queue: QueueSnapshot


MESSAGE_TYPES = (Hello, State, Page, Cycles, TripMsg, CalibrationWarning, Heartbeat, QueueMsg)
Message = Annotated[
    Hello | State | Page | Cycles | TripMsg | CalibrationWarning | Heartbeat | QueueMsg,
    Field(discriminator="type"),
]
MESSAGE = TypeAdapter(Message)
