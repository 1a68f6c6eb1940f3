"""Centre before drive: a short position move to x = 0 before a test's drive starts.

After a trip or a stop the plate rests wherever friction held it (up to the travel limit). A
drive started there spends its first seconds pulling the offset in. So before the drive the
rigs run the offset loop alone: a position PI, eq. (13), with reference r = 0, until the
measured position has stayed within ``tolerance_m`` of zero for ``hold_s``.

Reaching the band is not enough. The PI then holds the plate with a voltage u_h whose force
Ks u_h / R is stored in the LuGre bristles, eq. (11) (sigma0 z = Ks u_h / R at rest at x = 0).
A drive started there either drops u_h and the bristles spring the plate back by
z = Ks u_h / (R (sigma0 + k)) (120 µm after a travel trip), or keeps it and the held force
drifts the sliding plate off centre. So the move also ends with the holding force relaxed:
while |u_h| > :data:`RELAXED_V` it runs a relaxation burst, a sine reference of decaying
amplitude (:data:`RELAX_AMPLITUDE_M` down to 0 over :data:`RELAX_CYCLES` cycles of
:data:`RELAX_HZ`), whose travelled path lets the bristle state decay (dz/dt = v - sigma0 |v|
z / S(v): z decays with the path length over S / sigma0, about 0.5 mm), and then holds in the
band again (docs/model.md, "Centre before drive").

The move is a sequence of steps of :data:`CENTRE_CHUNK` samples from its start; the decisions
(band held, relaxed, next burst amplitude) are taken at step ends only, so the simulated rig,
the DSP emulator and the firmware (``firmware/src/centring.c``) run the same samples.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from server.controllers.base import Controller, make_controller
from server.controllers.gains import ControllerKind, PIGains
from server.controllers.layout import CP_AMP_M, CP_KI, CS_I1
from server.devices.sim.kernel import OUT_XM, TRIP_NONE
from server.devices.sim.simulator import Block, Simulation, concat_blocks
from server.params import PlantParams

#: centred when |x| stays within this, m
CENTRE_TOLERANCE_M = 5e-6
#: for this long, s
CENTRE_HOLD_S = 0.01
#: give up (and drive anyway) after this, s
CENTRE_TIMEOUT_S = 2.0
#: the centring PI, eq. (13)
CENTRE_GAINS = PIGains(kp=1.0e4, ki=1.0e6)
#: samples per centring step (the decisions are taken between steps), 2 ms at 10 kHz
CENTRE_CHUNK = 20
#: relaxation burst: the reference's frequency (below the pre-sliding resonance
#: sqrt(sigma0 / M) / 2 pi = 70 Hz of Table I), its first amplitude and its length
RELAX_HZ = 50.0
RELAX_AMPLITUDE_M = 100e-6
RELAX_CYCLES = 10


def relaxed_voltage_v(plant: PlantParams, tolerance_m: float = CENTRE_TOLERANCE_M) -> float:
    """The holding voltage whose release moves the plate by ``tolerance_m`` in pre-sliding:
    R (sigma0 + k) tolerance / Ks, V (Table I: 0.1147 V for 5 µm)."""
    return plant.R * (plant.sigma0 + plant.k) * tolerance_m / plant.Ks


#: held at most this much at the end of the move, V
RELAXED_V = relaxed_voltage_v(PlantParams())


def centring_controller(period_s: float, bus_voltage_v: float) -> Controller:
    """The position PI of the move (amplitude 0 until a relaxation burst sets it)."""
    return make_controller(
        ControllerKind.PI,
        CENTRE_GAINS,
        frequency_hz=RELAX_HZ,
        amplitude_m=0.0,
        bus_voltage_v=bus_voltage_v,
        period_s=period_s,
    )


def holding_voltage_v(ctrl: Controller) -> float:
    """The PI's integral share ki * int(e), V: the voltage that holds the plate at rest."""
    return float(ctrl.cp[CP_KI] * ctrl.cs[CS_I1])


@dataclass
class CentringResult:
    """How the centring move ended: its duration (s), the plate's offset then and at the
    start (m, measured), whether it reached the band with the holding force relaxed (False:
    the timeout ended it), the holding voltage at the end (V) and the relaxation bursts."""

    duration_s: float
    offset_m: float
    start_offset_m: float
    centred: bool
    holding_v: float = 0.0
    bursts: int = 0

    def values(self) -> dict[str, float]:
        """The event's values: duration in s, offsets in µm, centred 1/0, holding V, bursts."""
        return {
            "duration_s": round(self.duration_s, 4),
            "offset_um": round(self.offset_m * 1e6, 2),
            "start_offset_um": round(self.start_offset_m * 1e6, 2),
            "centred": 1.0 if self.centred else 0.0,
            "holding_v": round(self.holding_v, 4),
            "relax_bursts": float(self.bursts),
        }


class Centring:
    """The move's decisions: feed it each step's measured positions and the PI's holding
    voltage at the step's end; ``amplitude_m`` and ``burst_start_n`` are the reference the
    next step runs; ``done`` tells when to switch to the drive."""

    def __init__(
        self,
        period_s: float,
        start_offset_m: float,
        *,
        tolerance_m: float = CENTRE_TOLERANCE_M,
        hold_s: float = CENTRE_HOLD_S,
        timeout_s: float = CENTRE_TIMEOUT_S,
        relaxed_v: float = RELAXED_V,
        k0: int = 0,
    ) -> None:
        self.period_s = period_s
        #: kernel sample index of the move's first sample (the bursts' phase origin)
        self.k0 = k0
        self.tolerance_m = tolerance_m
        self.relaxed_v = relaxed_v
        self.hold_n = max(1, round(hold_s / period_s))
        self.timeout_n = max(1, round(timeout_s / period_s))
        self.burst_n = RELAX_CYCLES * round(1.0 / (RELAX_HZ * period_s))
        self.start_offset_m = start_offset_m
        self.n = 0
        self.bursts = 0
        #: sample of the move at which the running burst started (None: holding to 0)
        self.burst_start_n: int | None = None
        self.amplitude_m = 0.0
        self.centred = False
        self.holding_v = 0.0
        self._inside = 0
        self._last_m = start_offset_m

    def feed(self, x_meas_m: np.ndarray, holding_v: float) -> None:
        """One step's samples ``x_meas_m`` (m) and the holding voltage after it (V)."""
        for x in x_meas_m:
            self._inside = self._inside + 1 if abs(x) <= self.tolerance_m else 0
        self.n += int(x_meas_m.shape[0])
        self.holding_v = holding_v
        if x_meas_m.shape[0]:
            self._last_m = float(x_meas_m[-1])
        if self.n % CENTRE_CHUNK:
            return  # a part step (a trip or the end of a block): decide at the step's end
        if self.burst_start_n is not None:
            done = self.n - self.burst_start_n
            if done >= self.burst_n:
                self.burst_start_n = None
                self.amplitude_m = 0.0
                self._inside = 0
            else:
                self.amplitude_m = RELAX_AMPLITUDE_M * (1.0 - done / self.burst_n)
        elif self._inside >= self.hold_n:
            if abs(holding_v) <= self.relaxed_v:
                self.centred = True
            elif self.n < self.timeout_n:
                self.bursts += 1
                self.burst_start_n = self.n
                self.amplitude_m = RELAX_AMPLITUDE_M

    @property
    def step_left(self) -> int:
        """Samples to the end of the current step."""
        return CENTRE_CHUNK - self.n % CENTRE_CHUNK

    @property
    def done(self) -> bool:
        return self.centred or self.n >= self.timeout_n

    def result(self) -> CentringResult:
        return CentringResult(
            self.n * self.period_s,
            self._last_m,
            self.start_offset_m,
            self.centred,
            self.holding_v,
            self.bursts,
        )


def apply_reference(ctrl: Controller, centring: Centring) -> None:
    """Set the PI's reference for the next step: the burst's amplitude, its phase from the
    burst's first sample."""
    ctrl.cp[CP_AMP_M] = centring.amplitude_m
    start = centring.burst_start_n
    if start is not None and centring.n == start:
        ctrl.set_start_time(ctrl.cp, (centring.k0 + start) * centring.period_s)


def run_centring(sim: Simulation, centring: Centring, n: int) -> Block:
    """Run up to ``n`` samples of the move on ``sim`` (its controller the centring PI) step by
    step, until it is done or a trip; returns them as one block."""
    parts: list[Block] = []
    done = 0
    while done < n and not centring.done:
        apply_reference(sim.controller, centring)
        b = sim.run(min(centring.step_left, n - done))
        parts.append(b)
        done += b.n
        centring.feed(b.data[OUT_XM], holding_voltage_v(sim.controller))
        if b.trip_code != TRIP_NONE:
            break
    return concat_blocks(parts) if parts else sim.run(0)
