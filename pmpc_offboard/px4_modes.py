"""PX4's flight modes and commander numbers, written once: main/sub modes, names, custom_mode.

PX4 packs its mode into HEARTBEAT ``custom_mode`` as ``(main << 16) | (sub << 24)``
(``px4_custom_mode.h``); the sub mode only means something in AUTO. Names follow PX4
(``AUTO_LOITER`` is "Hold" in QGroundControl). The daemon's codec, the log replay and the
simulator all encode and decode modes here. Pure: no pymavlink, no I/O.
"""

from __future__ import annotations

from enum import IntEnum
from typing import Final

from pmpc_offboard.errors import InputError

#: HEARTBEAT ``base_mode`` flags (MAV_MODE_FLAG): ``custom_mode`` is valid / the vehicle is armed.
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED: Final = 1
MAV_MODE_FLAG_SAFETY_ARMED: Final = 128

#: MAV_CMD_COMPONENT_ARM_DISARM param2 that forces arming or disarming (PX4 honours a forced
#: disarm in the air too).
FORCE_ARM_DISARM_MAGIC: Final = 21196


class Px4MainMode(IntEnum):
    """PX4 main mode (bits 16..23 of ``custom_mode``)."""

    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7
    RATTITUDE = 8


class Px4AutoSubMode(IntEnum):
    """PX4 AUTO sub mode (bits 24..31 of ``custom_mode``)."""

    READY = 1
    TAKEOFF = 2
    LOITER = 3
    MISSION = 4
    RTL = 5
    LAND = 6
    FOLLOW_TARGET = 8
    PRECLAND = 9


#: PX4 mode name -> (main, sub); sub is 0 outside AUTO.
PX4_MODES: Final[dict[str, tuple[int, int]]] = {
    **{m.name: (int(m), 0) for m in Px4MainMode if m is not Px4MainMode.AUTO},
    **{f"AUTO_{s.name}": (int(Px4MainMode.AUTO), int(s)) for s in Px4AutoSubMode},
}
_MODE_BY_CODE: Final = {v: k for k, v in PX4_MODES.items()}


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """Return PX4's packed ``custom_mode = (main << 16) | (sub << 24)``; InputError if > 8 bits."""
    if not 0 <= main <= 255 or not 0 <= sub <= 255:
        raise InputError(f"PX4 mode main={main} sub={sub} out of range 0..255")
    return (int(main) << 16) | (int(sub) << 24)


def px4_mode_numbers(custom_mode: int) -> tuple[int, int]:
    """Return the (main, sub) numbers packed in a ``custom_mode``."""
    c = int(custom_mode)
    return (c >> 16) & 0xFF, (c >> 24) & 0xFF


def px4_mode_of(main: int, sub: int = 0) -> str | None:
    """Return the PX4 mode name of (main, sub), the sub mode ignored outside AUTO; None if none."""
    if main != Px4MainMode.AUTO:
        sub = 0
    return _MODE_BY_CODE.get((int(main), int(sub)))


def px4_mode_name(base_mode: int, custom_mode: int) -> str:
    """Return the PX4 mode name of a HEARTBEAT's ``base_mode``/``custom_mode`` or ``UNKNOWN``."""
    if not base_mode & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return "UNKNOWN"
    return px4_mode_of(*px4_mode_numbers(custom_mode)) or "UNKNOWN"


__all__ = [
    "FORCE_ARM_DISARM_MAGIC",
    "MAV_MODE_FLAG_CUSTOM_MODE_ENABLED",
    "MAV_MODE_FLAG_SAFETY_ARMED",
    "PX4_MODES",
    "Px4AutoSubMode",
    "Px4MainMode",
    "px4_custom_mode",
    "px4_mode_name",
    "px4_mode_numbers",
    "px4_mode_of",
]
