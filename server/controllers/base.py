"""Typed controller objects over the compiled control laws, with one common interface.

Every controller has typed ``gains``, builds the flat parameter and state vectors the kernel
runs on, and offers ``step`` (one sample, from Python), ``reset`` and ``state`` (inspectable).
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import numpy as np

from server.controllers import layout as lay
from server.controllers.gains import (
    ControllerKind,
    DACGains,
    OpenLoopGains,
    PIGains,
    PRGains,
    Window,
    _Gains,
    parse_gains,
)
from server.controllers.sdft import new_estimator, samples_per_period
from server.controllers.steps import control_sample
from server.params import CONTROL_PERIOD_S

_KIND_CODE = {
    ControllerKind.DAC: lay.KIND_DAC,
    ControllerKind.PI: lay.KIND_PI,
    ControllerKind.PR: lay.KIND_PR,
    ControllerKind.OPEN_LOOP: lay.KIND_OPEN_LOOP,
    ControllerKind.OFF: lay.KIND_OFF,
}


class Controller:
    """Common interface: typed gains, per-sample ``step``, ``reset``, inspectable ``state``.

    ``frequency_hz`` is the drive/reference frequency, ``amplitude_m`` the target amplitude
    (m), ``ramp_s`` a soft ramp of the target from 0. ``window`` selects the one-period STFT
    window ("hamming" is eq. (18), "rect" the exact one-period DFT); ``antiwindup`` clamps the
    integrators at the bus. The arrays ``cp``, ``cs``, ``es``, ``eb`` are what the kernel runs.
    """

    kind: ClassVar[ControllerKind]

    def __init__(
        self,
        gains: _Gains,
        *,
        frequency_hz: float,
        amplitude_m: float,
        ramp_s: float = 0.0,
        bus_voltage_v: float = 42.0,
        period_s: float = CONTROL_PERIOD_S,
        window: Window = "rect",
        antiwindup: bool = True,
        t0_s: float = 0.0,
    ) -> None:
        if frequency_hz <= 0 or not math.isfinite(frequency_hz):
            raise ValueError(f"frequency_hz must be positive, got {frequency_hz}")
        if frequency_hz * period_s > 0.25:
            raise ValueError(f"frequency_hz={frequency_hz} too high for period {period_s} s")
        self.gains = gains
        self.frequency_hz = frequency_hz
        self.amplitude_m = amplitude_m
        self.window: Window = window
        nwin, frac = samples_per_period(frequency_hz, period_s)
        cp = np.zeros(lay.CP_SIZE)
        cp[lay.CP_KIND] = _KIND_CODE[self.kind]
        cp[lay.CP_FREQ_HZ] = frequency_hz
        cp[lay.CP_AMP_M] = amplitude_m
        cp[lay.CP_RAMP_S] = ramp_s
        cp[lay.CP_VBUS] = bus_voltage_v
        cp[lay.CP_WINDOW] = lay.WINDOW_HAMMING if window == "hamming" else lay.WINDOW_RECT
        cp[lay.CP_NWIN] = nwin
        cp[lay.CP_FRAC] = frac
        cp[lay.CP_T] = period_s
        cp[lay.CP_ANTIWINDUP] = 1.0 if antiwindup else 0.0
        self.set_start_time(cp, t0_s)
        w0 = 2.0 * math.pi * frequency_hz
        cp[lay.CP_OMEGA0] = w0
        cp[lay.CP_PR_WD] = 2.0 / period_s * math.sin(w0 * period_s / 2.0)
        cp[lay.CP_COS_WT] = math.cos(w0 * period_s)
        cp[lay.CP_SIN_WT] = math.sin(w0 * period_s)
        self._fill_gains(cp)
        self.cp = cp
        self.cs = np.zeros(lay.CS_SIZE)
        self.es, self.eb = new_estimator(nwin)

    #: gain name -> slot of the parameter vector it fills
    _GAIN_SLOTS: ClassVar[dict[str, int]]

    def _fill_gains(self, cp: np.ndarray) -> None:
        for name, slot in self._GAIN_SLOTS.items():
            cp[slot] = getattr(self.gains, name)

    @staticmethod
    def set_start_time(cp: np.ndarray, t0_s: float) -> None:
        """Start the ramp and the reference phase at ``t0_s`` (s of simulated/DSP time)."""
        w0t0 = 2.0 * math.pi * cp[lay.CP_FREQ_HZ] * t0_s
        cp[lay.CP_T0] = t0_s
        cp[lay.CP_COS_WT0] = math.cos(w0t0)
        cp[lay.CP_SIN_WT0] = math.sin(w0t0)

    def reset(self) -> None:
        """Zero the integrators, resonator and estimator history (plant assumed at rest)."""
        self.cs[:] = 0.0
        self.es[:] = 0.0
        self.eb[:] = 0.0

    def step(self, k: int, x_meas_m: float) -> float:
        """One control period at sample index ``k`` (t = k T); returns u_cmd in V."""
        u, _, _, _ = control_sample(self.cp, self.cs, self.es, self.eb, k, x_meas_m)
        return float(u)

    def stop_drive(self) -> None:
        """Switch the output off (u = 0) from the next sample on, keeping the state readable."""
        self.cp[lay.CP_KIND] = lay.KIND_OFF

    @property
    def state(self) -> dict[str, float]:
        """Integrators, resonator, last output and the estimator's reading (SI units)."""
        return {
            "integrator_1": float(self.cs[lay.CS_I1]),
            "integrator_2": float(self.cs[lay.CS_I2]),
            "resonator_1": float(self.cs[lay.CS_R1]),
            "resonator_2": float(self.cs[lay.CS_R2]),
            "u_v": float(self.cs[lay.CS_U]),
            "error_m": float(self.cs[lay.CS_EA]),
            "amplitude_m": float(self.es[lay.ES_AMP]),
            "dc_m": float(self.es[lay.ES_DC]),
        }


class PIController(Controller):
    """Position PI on e = a_r sin(w t) - x, eq. (13)."""

    kind = ControllerKind.PI
    gains: PIGains
    _GAIN_SLOTS: ClassVar[dict[str, int]] = {"kp": lay.CP_KP, "ki": lay.CP_KI}


class PRController(Controller):
    """Proportional-resonant on the position error, eq. (14), w0 = 2 pi f_r."""

    kind = ControllerKind.PR
    gains: PRGains
    _GAIN_SLOTS: ClassVar[dict[str, int]] = {"kp": lay.CP_KP, "ki": lay.CP_KI}


class DACController(Controller):
    """Direct Amplitude Control, eqs. (15)-(18), with e_a = a_r - a."""

    kind = ControllerKind.DAC
    gains: DACGains
    _GAIN_SLOTS: ClassVar[dict[str, int]] = {
        "kp": lay.CP_KP,
        "ki": lay.CP_KI,
        "kpb": lay.CP_KPB,
        "kib": lay.CP_KIB,
    }


class OpenLoopDrive(Controller):
    """u = V sin(w t): no feedback; the estimator still reports the amplitude."""

    kind = ControllerKind.OPEN_LOOP
    gains: OpenLoopGains
    _GAIN_SLOTS: ClassVar[dict[str, int]] = {"voltage_amplitude_v": lay.CP_V_OPEN}


_CLASSES: dict[ControllerKind, type[Controller]] = {
    ControllerKind.DAC: DACController,
    ControllerKind.PI: PIController,
    ControllerKind.PR: PRController,
    ControllerKind.OPEN_LOOP: OpenLoopDrive,
}


def make_controller(
    kind: ControllerKind | str, gains: _Gains | dict[str, Any] | None = None, **kwargs: Any
) -> Controller:
    """Build a controller of ``kind``; ``kwargs`` go to :class:`Controller`."""
    kind = ControllerKind(kind)
    typed = gains if isinstance(gains, _Gains) else parse_gains(kind, gains)
    return _CLASSES[kind](typed, **kwargs)
