"""The vehicle as the supervisor sees it: reported mode, armed and landed state; its commands."""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

from pmpc_offboard.mavlink_enums import AIRBORNE_LANDED_STATES

log = logging.getLogger(__name__)


class VehicleCommands(Protocol):
    """PX4 commands the supervisor uses (``link.px4.Px4Client`` satisfies it)."""

    async def arm(self) -> Any:
        """Arm; raise VehicleError if refused."""
        ...

    async def disarm(self, force: bool = False) -> Any:
        """Disarm; raise VehicleError if refused."""
        ...

    async def takeoff(self, alt_m: float = math.nan) -> Any:
        """Take off (AUTO.TAKEOFF); raise VehicleError if refused."""
        ...

    async def set_mode_offboard(self) -> Any:
        """Switch to OFFBOARD; raise VehicleError if refused."""
        ...

    async def land(self) -> Any:
        """Land (AUTO.LAND); raise VehicleError if refused."""
        ...


@dataclass
class VehicleStatus:
    """Mode, armed state and landed state from HEARTBEAT / EXTENDED_SYS_STATE."""

    mode: str = "UNKNOWN"
    armed: bool = False
    #: MAV_LANDED_STATE (``mavlink_enums.MavLandedState``; 0 until EXTENDED_SYS_STATE arrives)
    landed_state: int = 0
    heartbeats: int = 0
    #: mode history [(vehicle time s, mode)] for the summary.
    mode_changes: list[tuple[float, str]] = field(default_factory=list)
    _listeners: list[Callable[[VehicleStatus], None]] = field(default_factory=list)

    def add_listener(self, fn: Callable[[VehicleStatus], None]) -> None:
        """Call ``fn(status)`` synchronously on every heartbeat or landed-state update."""
        self._listeners.append(fn)

    def on_heartbeat(self, mode: str, armed: bool, t_vehicle_s: float = math.nan) -> None:
        """Update from a HEARTBEAT (mode name as ``px4_modes.px4_mode_name`` gives it)."""
        if mode != self.mode:
            self.mode_changes.append((t_vehicle_s, mode))
            log.info("vehicle mode %s -> %s", self.mode, mode)
        self.mode, self.armed = mode, armed
        self.heartbeats += 1
        for fn in list(self._listeners):
            fn(self)

    def on_landed_state(self, landed_state: int) -> None:
        """Update from EXTENDED_SYS_STATE (MAV_LANDED_STATE)."""
        self.landed_state = int(landed_state)
        for fn in list(self._listeners):
            fn(self)

    @property
    def in_air(self) -> bool:
        """Return True in air, taking off or landing (MAV_LANDED_STATE 2, 3, 4)."""
        return self.landed_state in AIRBORNE_LANDED_STATES
