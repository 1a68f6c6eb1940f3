"""The ``Rig`` contract: what the server needs from a rig, simulated or real.

A rig is configured with a :class:`DriveConfig`, started, and then produces
:class:`SampleBlock` s (columnar, SI) until it is stopped. ``poll`` is the only way samples
come out; it never blocks longer than its timeout. ``stop`` and ``abort`` must always work
and must leave the coil undriven. Implementations: ``sim.simulated_rig.SimulatedRig`` and
``dsp.serial_rig.SerialDspRig``; both go through the same compiled kernel or the DSP running it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from server.controllers.gains import ControllerKind, Window
from server.devices.sim.options import SimulationOptions

#: Columns of a :class:`SampleBlock`, SI units.
SAMPLE_COLUMNS = (
    "t_s",  # sample time since the rig's clock started, s
    "position_m",  # measured (encoder) position, m
    "voltage_v",  # applied coil voltage, V
    "friction_n",  # friction sensor (contact friction), N
    "normal_force_n",  # load cell, N
    "amplitude_m",  # the controller's amplitude estimate, m
    "offset_m",  # the controller's offset estimate, m
    "target_m",  # target amplitude (after the soft ramp), m
    "contact_potential_v",  # ball/disc contact potential, V (NaN: the rig has no channel)
)

#: Slow columns (10 Hz, the bath's and the heater loop's rate) of ``SampleBlock.slow``.
SLOW_COLUMNS = (
    "t_s",  # the same clock as the fast t_s, s
    "fluid_temperature_c",  # bath (fluid) temperature reading, °C
    "heater_duty",  # heater duty the loop commanded, 0-1
    "ambient_temperature_c",  # lab air temperature, °C
    "ambient_rh_pct",  # lab relative humidity, %
)

#: Contact potential across an open (electrically separated) contact is above this, V.
FILM_THRESHOLD_V = 0.0075


class RigError(RuntimeError):
    """A rig refused a command or lost its link; the message says why."""


class DriveConfig(BaseModel):
    """What a rig needs to run one test (SI). Built from a TestSpec by the server."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    controller: ControllerKind
    gains: dict[str, float] = Field(default_factory=dict)
    frequency_hz: float = Field(gt=0)
    amplitude_m: float = Field(ge=0)
    normal_force_n: float = Field(ge=0)
    ramp_s: float = Field(0.0, ge=0)
    voltage_amplitude_v: float | None = None
    window: Window = "hamming"
    travel_limit_m: float = Field(gt=0)
    bus_voltage_v: float = Field(42.0, gt=0)
    #: bath setpoint, °C; None = heater off (a rig without a heater ignores it)
    fluid_temperature_c: float | None = Field(None, ge=0, le=150)
    #: sim-only options (scenario, sensor noise, fluid, thermal fault); a real rig ignores them
    simulation: SimulationOptions | None = None


class RigInfo(BaseModel):
    """Identity and capabilities of a rig."""

    kind: str
    rig_id: str
    sample_rate_hz: float
    firmware: str = ""
    controllers: list[str] = Field(default_factory=list)


class RigHealth(BaseModel):
    """Link and loop health. ``overruns`` counts blocks produced later than real time."""

    connected: bool
    driving: bool
    #: the bath heater is powered (a test with a setpoint is on); False after stop
    heater_on: bool = False
    samples: int = 0
    blocks: int = 0
    overruns: int = 0
    last_sample_age_s: float | None = None
    lag_s: float = 0.0
    counters: dict[str, int] = Field(default_factory=dict)


@dataclass
class SampleBlock:
    """A run of consecutive samples: ``columns[name]`` is a float64 array per SAMPLE_COLUMNS.

    ``first_index`` is the index of the first sample since the rig's clock started;
    ``trip`` is a rig-side trip reason that ended this block (e.g. "travel"), if any;
    ``extra`` holds rig-specific columns (the simulated rig's true position, say);
    ``slow`` the SLOW_COLUMNS rows (10 Hz) that fell due with this block (empty dict when the
    rig has no slow channels; a block may carry zero slow rows). A block without a
    ``contact_potential_v`` column gets one of NaN (the rig has no contact channel).
    ``before_drive`` marks samples after the motion was asked for and before the drive: the
    centring move's, or at rest still in flight (the drive starts with
    the first block without it); ``centred`` holds the move's result on its last block
    (``duration_s``, ``offset_um``, ``start_offset_um``, ``centred`` 1/0, ``holding_v``,
    ``relax_bursts``).
    """

    first_index: int
    columns: dict[str, np.ndarray]
    trip: str | None = None
    trip_values: dict[str, float] = field(default_factory=dict)
    extra: dict[str, np.ndarray] = field(default_factory=dict)
    slow: dict[str, np.ndarray] = field(default_factory=dict)
    before_drive: bool = False
    centred: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if "contact_potential_v" not in self.columns and "t_s" in self.columns:
            self.columns["contact_potential_v"] = np.full(self.columns["t_s"].shape, np.nan)

    @property
    def n_slow(self) -> int:
        """Number of slow rows in this block."""
        t = self.slow.get("t_s")
        return 0 if t is None else int(t.shape[0])

    @property
    def n(self) -> int:
        return int(self.columns["t_s"].shape[0])


@runtime_checkable
class Rig(Protocol):
    """The contract every rig honours; see the module docstring.

    Optional (not part of the protocol, looked up by name): ``wear_scar_um()`` on a rig that
    simulates the wear of the ball returns the last test's predicted scar as
    ``{"mwsd_um", "x_um", "y_um"}`` (None when it has none).
    """

    def connect(self) -> RigInfo:
        """Open the link (idempotent); raise RigError when the rig cannot be reached."""
        ...

    def configure(self, config: DriveConfig) -> None:
        """Load a test; raise RigError when the rig refuses it. Does not drive the coil."""
        ...

    def start(self) -> None:
        """Start the loaded test: streaming (fast + slow) and the heater when a setpoint is
        set; the coil is NOT driven yet (the plate at rest)."""
        ...

    def start_motion(self) -> None:
        """Start the coil drive of the started test (the bath is stable, or no setpoint)."""
        ...

    def stop(self) -> None:
        """Stop now: coil off AND heater off. Idempotent; safe in every state."""
        ...

    def poll(self, timeout_s: float) -> SampleBlock | None:
        """Next block of samples, or None if none arrived within ``timeout_s``."""
        ...

    def health(self) -> RigHealth:
        """Current link and loop health."""
        ...

    def close(self) -> None:
        """Stop and release the link."""
        ...
