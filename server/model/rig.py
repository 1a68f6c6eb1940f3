"""REST shapes of the rig routes: the rig's snapshot, presets, health and login answers."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from server.devices.rig import RigInfo
from server.model.cycles import CycleMetrics
from server.model.messages import Health, RunInfo, StateInfo


class ClientInfo(BaseModel):
    """One websocket client's queue."""

    role: str
    queued: int
    sent: int
    dropped_pages: int


class RigSnapshot(BaseModel):
    """State, current run, latest cycle and health (``GET /api/rig``, run control)."""

    rig: RigInfo
    state: StateInfo
    run: RunInfo | None = None
    latest: CycleMetrics | None = None
    health: Health
    slow: dict[str, float | None] | None = Field(
        None,
        description="newest slow-channel values: fluid_temperature_c, heater_duty, "
        "ambient_temperature_c, ambient_rh_pct (t_s rig time); null: the rig sent none",
    )
    clients: list[ClientInfo] | None = Field(None, description="GET /api/rig only")
    dropped_pages: int | None = Field(None, description="GET /api/rig only")
    warnings: list[str] | None = Field(
        None, description="POST /api/rig/start: overdue/failed verification or calibration"
    )


class PresetSpec(BaseModel):
    frequency_hz: float
    amplitude_um: float
    normal_force_n: float


class Preset(BaseModel):
    """A named set of test conditions for the start form."""

    name: str
    title: str
    spec: PresetSpec


class JsonSchema(BaseModel):
    """A JSON schema document (draft 2020-12, as pydantic writes it)."""

    model_config = ConfigDict(extra="allow", populate_by_name=True)

    title: str
    type: str
    properties: dict[str, object]
    required: list[str] = Field(default_factory=list)
    defs: dict[str, object] = Field(default_factory=dict, alias="$defs")
    description: str | None = None


class Liveness(BaseModel):
    status: Literal["ok"] = "ok"
    worker_alive: bool
    version: str


RoleName = Literal["none", "viewer", "operator"]


class RoleAnswer(BaseModel):
    role: RoleName


class WhoAmI(RoleAnswer):
    auth: bool = Field(description="false when the server runs with --no-auth")
    name: str | None = Field(
        None, max_length=100, description="the logged-in user's name (a run's operator)"
    )
