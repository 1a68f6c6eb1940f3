"""The DSP emulator's options: fault injection and the emulated bench (``hfrr dsp-emulator``)."""

from __future__ import annotations

from dataclasses import dataclass

from server.devices.dsp.protocol import PROTOCOL_VERSION, Capability
from server.devices.sim.thermal import ThermalFault


@dataclass
class Faults:
    """Fault injection. Times are seconds after the first accepted START (``None``: off)."""

    corrupt_fraction: float = 0.0  # probability that a byte sent is replaced
    drop_fraction: float = 0.0  # probability that a frame sent is lost (its seq is used)
    stall_after_s: float | None = None  # freeze (no I/O, no loop) for stall_for_s
    stall_for_s: float = 1.0
    die_after_s: float | None = None  # os._exit: the port closes abruptly
    ignore_heartbeats: bool = False  # HEARTBEAT frames do not feed the watchdog
    protocol_version: int = PROTOCOL_VERSION  # version in HELLO and in every header sent
    garbage_at_connect_s: float = 0.0  # random bytes instead of frames for this long
    thermal: ThermalFault | None = None  # heater/sensor fault, at_s from each START
    #: capabilities not offered (and so refused in CONFIGURE): CENTRING = a v2 DSP from
    #: before the centring addition
    hidden_capabilities: Capability = Capability.NONE


@dataclass(frozen=True)
class Bench:
    """What the emulated rig holds: the simulated fluid (None: the lumped plant, no contact
    potential channel), the seed of bath, film and air (the simulated rig's
    ``SimulationOptions.seed``), and the pace: ``speed`` x real time, None = as fast as the
    link takes the pages (``--speed max``)."""

    fluid: str | None = None
    seed: int = 0
    speed: float | None = 1.0
