"""The autopilot's flight modes and offboard-loss actions (PX4's numbers and names)."""

from __future__ import annotations

from enum import StrEnum
from typing import Final

from pmpc_offboard.errors import InputError
from pmpc_offboard.px4_modes import PX4_MODES, px4_custom_mode, px4_mode_numbers, px4_mode_of

__all__ = ["OBL_ACTIONS", "FlightMode"]


class FlightMode(StrEnum):
    """Flight modes of the simulated vehicle, named like PX4's (no manual modes: there is no RC).

    A member's name is its PX4 mode name (``pmpc_offboard.px4_modes.PX4_MODES``), its value the
    name PX4's ground stations show.
    """

    POSCTL = "POSCTL"
    AUTO_TAKEOFF = "AUTO.TAKEOFF"
    AUTO_LOITER = "AUTO.LOITER"
    AUTO_LAND = "AUTO.LAND"
    AUTO_RTL = "AUTO.RTL"
    AUTO_MISSION = "AUTO.MISSION"
    OFFBOARD = "OFFBOARD"

    @property
    def px4_main_mode(self) -> int:
        """Return PX4's main mode number (POSCTL 3, AUTO 4, OFFBOARD 6)."""
        return PX4_MODES[self.name][0]

    @property
    def px4_sub_mode(self) -> int:
        """Return PX4's AUTO sub mode (TAKEOFF 2, LOITER 3, MISSION 4, RTL 5, LAND 6; else 0)."""
        return PX4_MODES[self.name][1]

    @property
    def px4_custom_mode(self) -> int:
        """Return HEARTBEAT.custom_mode = (main_mode << 16) | (sub_mode << 24)."""
        return px4_custom_mode(*PX4_MODES[self.name])

    @classmethod
    def from_px4(cls, main_mode: int, sub_mode: int = 0) -> FlightMode:
        """Return the mode of PX4's (main, sub) numbers; InputError if this vehicle lacks it."""
        main, sub = int(main_mode), int(sub_mode)
        name = px4_mode_of(main, sub)
        if name is None or name not in cls.__members__:
            raise InputError(f"PX4 mode main={main} sub={sub}: not supported by this vehicle")
        return cls[name]

    @classmethod
    def from_custom_mode(cls, custom_mode: int) -> FlightMode:
        """Return the mode of a HEARTBEAT ``custom_mode``; InputError if unsupported."""
        return cls.from_px4(*px4_mode_numbers(custom_mode))


#: COM_OBL_RC_ACT values (PX4) -> the mode this vehicle falls back to. There is no altitude or
#: manual mode here: 1 (altitude) and 2 (manual) fall back to position hold, like 0.
OBL_ACTIONS: Final[dict[int, FlightMode]] = {
    0: FlightMode.POSCTL,
    1: FlightMode.POSCTL,
    2: FlightMode.POSCTL,
    3: FlightMode.AUTO_RTL,
    4: FlightMode.AUTO_LAND,
    5: FlightMode.AUTO_LOITER,
}
