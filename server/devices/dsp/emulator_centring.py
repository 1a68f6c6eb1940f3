"""The DSP emulator's centring move before the drive (CONFIGURE flag CENTRE, section 8.5b).

The same move as the simulated rig's (:mod:`server.devices.sim.centring`: the position PI to
x = 0, relaxation bursts until the holding voltage is below the release threshold, decisions
every 20 ticks from the move's start), on the emulator's simulation; its end is reported in
one CENTRING message. The coil-driving protections stay those of the run: the kernel's travel
guard (armed at START_MOTION), the heartbeat watchdog and STOP (both switch the coil off).
"""

from __future__ import annotations

from server.devices.dsp.protocol import MOTION_NOT_STARTED, CentringResult
from server.devices.dsp.protocol import Centring as CentringMessage
from server.devices.sim.centring import (
    CENTRE_TOLERANCE_M,
    Centring,
    centring_controller,
    run_centring,
)
from server.devices.sim.kernel import quantise
from server.devices.sim.simulator import Block, Simulation


class CentringMove:
    """One move on ``sim`` from its present position; ``rel0`` is the run tick (since START)
    of the move's first tick. ``needed`` is False when the plate is in the band already."""

    def __init__(self, sim: Simulation, bus_voltage_v: float, rel0: int) -> None:
        period = sim.rig.control_period_s
        x0 = float(quantise(float(sim.xs[0]), sim.rig.encoder_resolution_m))
        self.rel0 = rel0
        self.move = Centring(period, x0, k0=sim.k)
        self.needed = abs(x0) > CENTRE_TOLERANCE_M
        if self.needed:
            sim.controller = centring_controller(period, bus_voltage_v)
            sim.refresh_substeps()
        else:
            self.move.centred = True

    @property
    def done(self) -> bool:
        return self.move.done

    def run(self, sim: Simulation, n: int) -> Block:
        """Up to ``n`` ticks of the move (fewer when it ends or trips)."""
        return run_centring(sim, self.move, n)

    def message(self) -> CentringMessage:
        """The CENTRING message: the move's start while it runs, its end once done."""
        r = self.move.result()
        if not self.done:
            return CentringMessage(
                self.rel0, MOTION_NOT_STARTED, r.start_offset_m, r.offset_m, r.holding_v,
                CentringResult.MOVING, 0,
            )  # fmt: skip
        return CentringMessage(
            start_index=self.rel0,
            drive_index=self.rel0 + self.move.n,
            start_offset_m=r.start_offset_m,
            offset_m=r.offset_m,
            holding_v=r.holding_v,
            result=CentringResult.CENTRED if r.centred else CentringResult.TIMEOUT,
            bursts=min(r.bursts, 255),
        )

    def describe(self, rate_hz: float) -> str:
        """The move for the event log: start or end, result, offsets, holding voltage."""
        if not self.done:
            return f"x0_um={self.move.start_offset_m * 1e6:.1f}"
        m = self.message()
        return (
            f"result={m.result.name.lower()} x0_um={m.start_offset_m * 1e6:.1f} "
            f"x_um={m.offset_m * 1e6:.1f} holding_v={m.holding_v:.3f} "
            f"duration_s={m.duration_s(rate_hz):.4f} bursts={m.bursts}"
        )
