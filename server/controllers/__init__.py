"""Controllers: PI (eq. 13), PR (eq. 14), DAC (eqs. 15-18) and an open-loop sine drive."""

from server.controllers.base import (
    Controller,
    ControllerKind,
    DACController,
    DACGains,
    OpenLoopDrive,
    OpenLoopGains,
    PIController,
    PIGains,
    PRController,
    PRGains,
    make_controller,
    parse_gains,
)

__all__ = [
    "Controller",
    "ControllerKind",
    "DACController",
    "DACGains",
    "OpenLoopDrive",
    "OpenLoopGains",
    "PIController",
    "PIGains",
    "PRController",
    "PRGains",
    "make_controller",
    "parse_gains",
]
