"""The vehicle's mission, fence and rally storage (PX4's dataman) and the item model it holds.

An item is kept as PX4 keeps it after parsing (``mavlink_mission.cpp`` parse step): the command,
a frame class (global with absolute or relative altitude, or the mission frame for commands
without a position), latitude/longitude in degrees as doubles, altitude, params 1–4 and, for
mission-frame commands, params 5–7. :func:`parse_item` applies PX4's acceptance rules and returns
the MAV_MISSION_RESULT PX4 would answer. The store keeps each list for the simulator's lifetime;
a transfer writes a complete new list in one commit, so a partial upload never touches it.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Final

from pmpc_offboard.mavlink_enums import MavCmd, MavFrame, MavMissionResult, MavMissionType
from sim_bridge.core.px4crc import crc32_part

#: The mission protocol's numbers, under the names this module uses (``mavlink_enums``).
MissionType = MavMissionType
MissionResult = MavMissionResult
#: MAV_FRAME values a mission item may use (global, relative, mission, and their INT forms).
Frame = MavFrame
#: MAV_CMD values the executor acts on (others are stored and passed over).
Cmd = MavCmd


#: Commands PX4 accepts with a global position (x/y latitude/longitude, z altitude).
_GLOBAL_COMMANDS: Final = frozenset({
    16, 17, 19, 21, 22, 31, 80, 84, 85, 201, 195, 5000, 5001, 5002, 5003, 5004, 5100,
    4501,  # MAV_CMD_CONDITION_GATE
})
#: Commands PX4 accepts in MAV_FRAME_MISSION (no position; params are raw).
_MISSION_FRAME_COMMANDS: Final = frozenset({
    177, 80, 201, 42600, 211,  # DO_JUMP, ROI, DO_WINCH, DO_GRIPPER
    178, 179, 189, 2003, 203, 204, 205, 1000, 532, 1001, 2000, 2001, 2500, 2501, 200, 206,
    260, 214, 530, 534, 3000, 93, 20, 196, 197, 112, 114, 187,
})
#: Fence commands (only in fence transfers) and the rally command (only in rally transfers).
FENCE_COMMANDS: Final = frozenset({5000, 5001, 5002, 5003, 5004})
POSITION_COMMANDS: Final = frozenset({16, 17, 19, 21, 22, 31, 84, 85})
_GLOBAL_FRAMES: Final = frozenset({Frame.GLOBAL, Frame.GLOBAL_RELATIVE_ALT, Frame.GLOBAL_INT,
                                   Frame.GLOBAL_RELATIVE_ALT_INT})
_INT_FRAMES: Final = frozenset({Frame.GLOBAL_INT, Frame.GLOBAL_RELATIVE_ALT_INT})


@dataclass(frozen=True)
class MissionItem:
    """One stored item (PX4's ``mission_item_s`` reduced to what is executed or echoed back)."""

    command: int
    #: Frame.GLOBAL, Frame.GLOBAL_RELATIVE_ALT or Frame.MISSION (the INT variants are folded).
    frame: Frame
    autocontinue: bool
    #: params 1..4 (NaN = unset).
    params: tuple[float, float, float, float]
    #: [deg] latitude / longitude (global frames) or params 5 / 6 (mission frame).
    x: float
    y: float
    #: [m] altitude (relative to home or AMSL, by frame) or param 7.
    z: float

    @property
    def has_position(self) -> bool:
        """Return True for a global-frame item (x, y, z are latitude, longitude, altitude)."""
        return self.frame is not Frame.MISSION

    @property
    def relative_alt(self) -> bool:
        """Return True if ``z`` is relative to home."""
        return self.frame is Frame.GLOBAL_RELATIVE_ALT


@dataclass(frozen=True)
class WireItem:
    """A MISSION_ITEM(_INT) as received: x/y are degE7 ints in int mode, else float degrees."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: float
    y: float
    z: float
    mission_type: int


def parse_item(w: WireItem, int_mode: bool) -> tuple[MissionResult, MissionItem | None]:
    """Return PX4's verdict on a received item and the stored form if accepted.

    Global frames (GLOBAL, GLOBAL_RELATIVE_ALT and, in int mode, their _INT variants) need a
    command PX4 knows with a position, MAV_FRAME_MISSION a command without one; anything else is
    UNSUPPORTED (command) or UNSUPPORTED_FRAME. A NaN or out-of-range latitude/longitude of a
    global item is INVALID (PX4 leaves that to its feasibility check; storing it would only
    defer the failure).
    """
    frame, cmd = int(w.frame), int(w.command)
    params = (float(w.param1), float(w.param2), float(w.param3), float(w.param4))
    if frame in (Frame.GLOBAL, Frame.GLOBAL_RELATIVE_ALT) or (frame in _INT_FRAMES and int_mode):
        if cmd not in _GLOBAL_COMMANDS:
            return MissionResult.UNSUPPORTED, None
        if cmd in (80, 201) and _nan_round(params[0]) not in (0, 3):  # MAV_ROI_NONE / LOCATION
            return MissionResult.INVALID_PARAM1, None
        if int_mode:  # MISSION_ITEM_INT: x/y are degE7 whatever the frame
            lat, lon = float(w.x) * 1e-7, float(w.y) * 1e-7
        else:
            lat, lon = float(w.x), float(w.y)
        if not (math.isfinite(lat) and math.isfinite(lon) and abs(lat) <= 90.0
                and abs(lon) <= 180.0):
            return MissionResult.INVALID, None
        absolute = frame in (Frame.GLOBAL, Frame.GLOBAL_INT)
        kind = Frame.GLOBAL if absolute else Frame.GLOBAL_RELATIVE_ALT
        return MissionResult.ACCEPTED, MissionItem(
            cmd, kind, bool(w.autocontinue), params, lat, lon, float(w.z))
    if frame == Frame.MISSION:
        if cmd not in _MISSION_FRAME_COMMANDS:
            return MissionResult.UNSUPPORTED, None
        if cmd in (80, 201) and _nan_round(params[0]) not in (0, 1, 2):  # NONE, WPNEXT, WPINDEX
            return MissionResult.INVALID_PARAM1, None
        return MissionResult.ACCEPTED, MissionItem(
            cmd, Frame.MISSION, bool(w.autocontinue), params, float(w.x), float(w.y),
            float(w.z))
    return MissionResult.UNSUPPORTED_FRAME, None


def wire_fields(item: MissionItem, int_mode: bool) -> tuple[int, float | int, float | int]:
    """Return (frame, x, y) of ``item`` as PX4 sends it back in int or float mode."""
    if item.frame is Frame.MISSION:
        if int_mode:
            return Frame.MISSION, _round_int(item.x), _round_int(item.y)
        return Frame.MISSION, item.x, item.y
    if int_mode:
        frame = Frame.GLOBAL_RELATIVE_ALT_INT if item.relative_alt else Frame.GLOBAL_INT
        return frame, _round_int(item.x * 1e7), _round_int(item.y * 1e7)
    return (Frame.GLOBAL_RELATIVE_ALT if item.relative_alt else Frame.GLOBAL), item.x, item.y


def _nan_round(v: float) -> int | None:
    return round(v) if math.isfinite(v) else None


def _round_int(v: float) -> int:
    return round(v) if math.isfinite(v) else 0


def item_crc(w: WireItem, int_mode: bool, crc: int) -> int:
    """Return the running checksum after one received item (PX4 keeps one per transfer).

    Over frame, command, autocontinue and the seven params as sent (x/y as int32 in int mode,
    float32 otherwise); PX4 uses it to tell an identical re-upload, which keeps the current
    item, from a new mission. The byte layout is this simulator's, not PX4's struct.
    """
    xy = (struct.pack("<ii", _clip_i32(w.x), _clip_i32(w.y)) if int_mode
          else _f32(w.x) + _f32(w.y))
    raw = (struct.pack("<BHB", int(w.frame) & 0xFF, int(w.command) & 0xFFFF,
                       int(w.autocontinue) & 0xFF)
           + b"".join(_f32(v) for v in (w.param1, w.param2, w.param3, w.param4))
           + xy + _f32(w.z))
    return crc32_part(raw, crc)


def _f32(v: float) -> bytes:
    try:
        return struct.pack("<f", v)
    except (OverflowError, struct.error):
        return struct.pack("<f", math.inf if v > 0 else -math.inf)


def _clip_i32(v: float) -> int:
    return max(-(2**31), min(2**31 - 1, round(v))) if math.isfinite(v) else 0


#: Largest list PX4 SITL stores per type (CONFIG_NUM_MISSION_ITMES_SUPPORTED 10000 on px4_sitl,
#: DM_KEY_FENCE_POINTS_MAX 64, DM_KEY_SAFE_POINTS_MAX 32).
MAX_COUNT: Final = {MissionType.MISSION: 10000, MissionType.FENCE: 64, MissionType.RALLY: 32}


@dataclass
class _Slot:
    items: tuple[MissionItem, ...] = ()
    crc: int = 0


@dataclass
class MissionStore:
    """Mission, fence and rally lists plus the current mission index; observers see commits."""

    _slots: dict[MissionType, _Slot] = field(
        default_factory=lambda: {t: _Slot() for t in MAX_COUNT})
    #: index of the current mission item (MISSION_CURRENT.seq; PX4 ``_current_seq``).
    current_seq: int = 0
    #: bumped on every commit or current-index change (observers compare it).
    version: int = 0
    _observers: list[Callable[[MissionType], None]] = field(default_factory=list)

    def items(self, mission_type: MissionType) -> tuple[MissionItem, ...]:
        """Return the stored list of ``mission_type``."""
        return self._slots[mission_type].items

    def count(self, mission_type: MissionType) -> int:
        """Return the number of stored items of ``mission_type``."""
        return len(self._slots[mission_type].items)

    def crc(self, mission_type: MissionType) -> int:
        """Return the checksum of the stored list (0 when empty)."""
        return self._slots[mission_type].crc

    def observe(self, fn: Callable[[MissionType], None]) -> None:
        """Call ``fn(mission_type)`` after every change of that list or of the current index."""
        self._observers.append(fn)

    def commit(self, mission_type: MissionType, items: Sequence[MissionItem], crc: int,
               current_seq: int = -1) -> None:
        """Replace the list of ``mission_type`` with a complete new one.

        Callers skip committing an identical list (PX4 does), which keeps the current index.
        For the mission the current index becomes ``current_seq`` (a received item flagged
        current) or, with none flagged, the previous index kept inside the new list (PX4's
        navigator constrains it).
        """
        slot = self._slots[mission_type]
        slot.items, slot.crc = tuple(items), crc
        if mission_type is MissionType.MISSION:
            if 0 <= current_seq < len(items):
                self.current_seq = current_seq
            else:
                self.current_seq = max(0, min(self.current_seq, len(items) - 1))
        self._notify(mission_type)

    def clear(self, mission_type: MissionType) -> None:
        """Empty one list (or all three for MissionType.ALL)."""
        kinds = list(MAX_COUNT) if mission_type is MissionType.ALL else [mission_type]
        for k in kinds:
            self.commit(k, (), 0)

    def set_current(self, seq: int) -> bool:
        """Make ``seq`` the current mission item; False if it is not in the list."""
        if not 0 <= seq < self.count(MissionType.MISSION):
            return False
        self.current_seq = seq
        self._notify(MissionType.MISSION)
        return True

    def _notify(self, mission_type: MissionType) -> None:
        self.version += 1
        for fn in list(self._observers):
            fn(mission_type)


__all__ = [
    "FENCE_COMMANDS",
    "MAX_COUNT",
    "POSITION_COMMANDS",
    "Cmd",
    "Frame",
    "MissionItem",
    "MissionResult",
    "MissionStore",
    "MissionType",
    "WireItem",
    "item_crc",
    "parse_item",
    "wire_fields",
]
