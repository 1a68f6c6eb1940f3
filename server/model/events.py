"""Typed events of the run log and ``GET /api/events``: one model per kind, ``type`` tells.

Stored as JSON in the events table (``data_json``) and returned by REST as they are stored.
A state change names its ends ``previous`` and ``state``, as the websocket's ``StateInfo``
does; events stored before that naming (``from`` / ``to``) still read.
"""

from __future__ import annotations

import time
from typing import Annotated, Literal

from pydantic import AliasChoices, BaseModel, ConfigDict, Field, TypeAdapter

from server.model.states import RunState
from server.model.values import Values


class _Event(BaseModel):
    model_config = ConfigDict(extra="ignore")

    id: int | None = Field(None, description="row id in the run log (stored events only)")
    at: float = Field(default_factory=time.time, description="unix time, s")
    run_id: str | None = None
    by: str | None = Field(None, description="who: token label@address, or the component")


class StateChange(_Event):
    """The state machine moved (or recovery marked a run ``interrupted``)."""

    type: Literal["state"] = "state"
    seq: int | None = Field(None, description="the state machine's transition number")
    previous: RunState = Field(validation_alias=AliasChoices("previous", "from"))
    state: RunState = Field(validation_alias=AliasChoices("state", "to"))
    reason: str | None = None
    values: Values = Field(default_factory=dict)


Action = Literal[
    "start",
    "stop",
    "abort",
    "acknowledge",
    "result",
    "delete_run",
    "queue_add",
    "queue_reorder",
    "queue_remove",
    "queue_confirm",
    "queue_pause",
    "queue_resume",
]


class ControlAction(_Event):
    """An operator's request through the API, with who made it (before it is carried out).
    ``acknowledge`` is the acknowledgement of a latched trip."""

    type: Literal["action"] = "action"
    action: Action
    operator: str | None = Field(None, description="start: the spec's operator")
    sample: str | None = Field(None, description="start: the spec's sample label")
    item: str | None = Field(None, description="queue_remove / queue_confirm: the item id")
    items: list[str] | None = Field(None, description="queue_add: the new item ids")
    ids: list[str] | None = Field(None, description="queue_reorder: the new order")
    result_um: float | None = Field(None, description="result: the entered result, µm")
    deleted_run_id: str | None = Field(None, description="delete_run: the run deleted")
    outcome: RunState | None = Field(None, description="delete_run: how that run ended")
    started_at: float | None = Field(None, description="delete_run: when it started, unix s")


class TripEvent(_Event):
    """An interlock (or the rig) tripped the run; ``values`` say what it saw."""

    type: Literal["trip"] = "trip"
    reason: str
    values: Values = Field(default_factory=dict)


class StorageErrorEvent(_Event):
    """The run log failed (disk full, I/O or database error, writer behind)."""

    type: Literal["storage_error"] = "storage_error"
    message: str


class LinkEvent(_Event):
    """The rig link went silent while idle (``ok`` false) or came back."""

    type: Literal["link"] = "link"
    ok: bool
    silent_s: float | None = None


class CentringEvent(_Event):
    """The centring move before the drive ended: ``values`` duration_s, offset_um (at its
    end), start_offset_um, centred (1: in the band with the holding force relaxed, 0: the
    timeout ended it), holding_v (V, at its end), relax_bursts."""

    type: Literal["centring"] = "centring"
    values: Values = Field(default_factory=dict)


class RetentionEvent(_Event):
    """The raw-data retention applied to a finished run's full-rate samples (issue 15):
    ``decimate`` kept every ``factor``-th sample, ``drop`` removed them."""

    type: Literal["retention"] = "retention"
    action: Literal["decimate", "drop"]
    factor: int | None = None
    bytes_before: int
    bytes_after: int


class CalibrationWarningEvent(_Event):
    """A standard run started although the rig's verification or calibration is overdue or
    failed (``HFRR_CALIBRATION_POLICY=warn``); ``warnings`` say which, in words."""

    type: Literal["calibration_warning"] = "calibration_warning"
    warnings: list[str]
    policy: str = "warn"


Event = Annotated[
    StateChange
    | ControlAction
    | TripEvent
    | StorageErrorEvent
    | LinkEvent
    | CentringEvent
    | RetentionEvent
    | CalibrationWarningEvent,
    Field(discriminator="type"),
]
EVENT = TypeAdapter(Event)


def event_json(event: _Event) -> str:
    """The stored form: JSON without the row id and without unset (None) fields."""
    return event.model_dump_json(exclude={"id"}, exclude_none=True)


def parse_event(text: str, row_id: int | None = None) -> Event:
    """A stored event back as its model."""
    ev = EVENT.validate_json(text)
    ev.id = row_id
    return ev
