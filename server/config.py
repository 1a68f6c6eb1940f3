"""Server settings (pydantic-settings): environment variables with the prefix ``HFRR_``.

pydantic-settings gives typed, validated configuration from the environment and a ``.env``
file with one model; the CLI options of ``hfrr serve`` override it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict


class Settings(BaseSettings):
    """Every setting of the server; see README "Settings"."""

    model_config = SettingsConfigDict(env_prefix="HFRR_", env_file=".env", extra="ignore")

    host: str = "127.0.0.1"
    port: int = Field(8000, ge=0, le=65535)
    rig: Literal["sim", "serial"] = "sim"
    speed: float | None = Field(1.0, gt=0, description="sim only; None = as fast as possible")
    data_dir: Path = Path("data")
    rig_id: str = Field("sim-1", pattern=r"^[A-Za-z0-9_.-]{1,40}$")
    lab_name: str = Field("HFRR laboratory", max_length=200, description="on test reports")
    no_auth: bool = False
    operator_token: str | None = Field(None, min_length=16)
    viewer_token: str | None = Field(None, min_length=16)
    allowed_origins: list[str] = Field(default_factory=list)
    port_url: str | None = Field(None, description="serial rig: device, pty or socket:// URL")
    bus_voltage_v: float = Field(42.0, gt=0, le=100)
    serial_baud: int = Field(3_000_000, ge=9600, le=12_000_000, description="serial rig, baud")
    serial_decimation: int = Field(
        1, ge=1, le=100, description="serial rig: DSP sends every N-th sample (slow lines)"
    )
    dsp_heartbeat_timeout_ms: int = Field(
        500, ge=20, le=10_000, description="DSP ramps the coil down after this host silence, ms"
    )
    database_url: str | None = Field(None, description="SQLAlchemy URL; default SQLite in data_dir")
    shared_data_dir: Path | None = Field(
        None, description="lab share (NAS mount): runs' files copied to <dir>/<rig_id>, read by all"
    )
    sim_auto_confirm: bool = True
    calibration_policy: Literal["warn", "refuse"] = Field(
        "warn", description="standard run with overdue/failed verification or calibration"
    )
    min_free_mb: float = Field(
        200.0, ge=0, description="free disk kept beyond a run's expected raw data, MB"
    )
    allowed_hosts: list[str] = Field(
        default_factory=list,
        description="Host header names served besides IP literals, loopback and this machine's "
        'names; "*" turns the Host check off',
    )
    trusted_proxies: list[str] = Field(
        default_factory=list,
        description="addresses whose X-Forwarded-For/-Proto are believed (default none)",
    )
    max_body_bytes: int = Field(
        1024 * 1024, ge=1024, le=1024**3, description="largest request body, bytes (413 past it)"
    )
    max_ws_clients: int = Field(
        200, ge=1, le=100_000, description="websocket viewers at once (close 1013 past it)"
    )
    max_queue_items: int = Field(
        1000, ge=1, le=100_000, description="waiting queue items at most (409 past it)"
    )
    raw_retention_days: float | None = Field(
        None, gt=0, description="full-rate raw samples kept this long after a run, days"
    )
    raw_retention_action: Literal["decimate", "drop"] = "decimate"
    raw_retention_factor: int = Field(10, ge=2, le=10_000, description="decimate: keep 1 in N")
    raw_retention_interval_s: float = Field(3600.0, gt=0, description="retention check period")
