"""Typed websocket messages: one schema for the server, the stored log and the tests.

Every message has a ``type`` literal and a per-connection increasing ``seq`` (> 0) that the
hub assigns when it sends; the models are built once without it (``seq`` = 0) and
serialised once for all clients.
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, Field

SCHEMA_VERSION = 1


class _Msg(BaseModel):
    seq: int = Field(0, ge=0, description="per-connection sequence number, assigned on send")


class StateInfo(BaseModel):
    state: str
    previous: str | None = None
    transition_seq: int = 0
    at: float | None = Field(None, description="unix time of the transition, s")
    run_id: str | None = None
    reason: str | None = None
    values: dict[str, Any] = Field(default_factory=dict)
    by: str | None = None


class RunInfo(BaseModel):
    run_id: str
    spec: dict[str, Any]
    state: str
    started_at: float
    ended_at: float | None = None
    elapsed_s: float = 0.0
    duration_s: float
    reason: str | None = None
    summary: dict[str, Any] = Field(default_factory=dict)
    by: str | None = None


class Hello(_Msg):
    type: Literal["hello"] = "hello"
    schema_version: int = SCHEMA_VERSION
    rig: dict[str, Any]
    state: StateInfo
    run: RunInfo | None = None
    role: str
    latest: dict[str, Any] | None = None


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
        "target_um"
    )


class Cycle(_Msg):
    type: Literal["cycle"] = "cycle"
    run_id: str
    metrics: dict[str, float | int]


class TripMsg(_Msg):
    type: Literal["trip"] = "trip"
    run_id: str | None
    reason: str
    values: dict[str, Any] = Field(default_factory=dict)


class Heartbeat(_Msg):
    type: Literal["heartbeat"] = "heartbeat"
    time: float
    health: dict[str, Any]
    dropped_pages: int = 0


MESSAGE_TYPES = (Hello, State, Page, Cycle, TripMsg, Heartbeat)
