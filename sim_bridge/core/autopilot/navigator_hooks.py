"""What the autopilot and a navigator (PX4's navigator module) exchange each commander step."""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum
from typing import Protocol

from sim_bridge.core.autopilot.modes import FlightMode
from sim_bridge.core.autopilot.params import AutopilotParams

__all__ = ["NavInput", "NavOutput", "NavRequest", "NavSetpoint", "NavigatorHook", "SetpointKind"]


class SetpointKind(IntEnum):
    """What a navigator setpoint asks of the controllers (PX4 position_setpoint.type)."""

    POSITION = 0
    TAKEOFF = 1
    LAND = 2
    IDLE = 3


@dataclass(frozen=True)
class NavSetpoint:
    """A navigator's setpoint in local NED: position (TAKEOFF: target height; LAND: x, y)."""

    kind: SetpointKind
    pos_ned_m: tuple[float, float, float]
    vel_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw_rad: float = 0.0
    #: [m/s] horizontal speed limit of the position controller (PX4: the cruise speed in AUTO).
    speed_xy_m_s: float = math.inf


@dataclass(frozen=True)
class NavRequest:
    """A mode change or a flight termination the navigator asks the commander for.

    ``mode``: AUTO_LOITER, AUTO_RTL or AUTO_LAND; ``failsafe``: the reason reported (None: none).
    """

    mode: FlightMode | None = None
    terminate: bool = False
    failsafe: str | None = None


@dataclass(frozen=True)
class NavInput:
    """What the navigator sees each commander step."""

    state: list[float]
    armed: bool
    landed: bool
    mode: FlightMode
    home_ned_m: tuple[float, float, float] | None
    params: AutopilotParams


@dataclass(frozen=True)
class NavOutput:
    """The navigator's answer: the AUTO.MISSION setpoint (None outside it) and a request."""

    setpoint: NavSetpoint | None = None
    request: NavRequest | None = None


class NavigatorHook(Protocol):
    """The mission executor the autopilot steps at the commander rate (``core.navigator``)."""

    def mission_available(self) -> bool:
        """Return True if a valid mission may start (AUTO.MISSION is refused otherwise)."""
        ...

    def update(self, t_s: float, inp: NavInput) -> NavOutput:
        """Advance to ``t_s`` and return the setpoint and any request."""
        ...
