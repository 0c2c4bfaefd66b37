"""The daemon's mission-download client and home-position query (MAVLink mission protocol).

:func:`download` runs the download as the MAVLink mission protocol describes it, against PX4's
mission manager: MISSION_REQUEST_LIST (resent until a MISSION_COUNT arrives), one
MISSION_REQUEST_INT per item (each resent on a timeout; an item of another sequence is ignored),
then MISSION_ACK. A vehicle that never answers raises :class:`~pmpc_offboard.errors.VehicleError`
naming the step. :func:`fetch_home` asks for HOME_POSITION (MAV_CMD_REQUEST_MESSAGE). This module
is the codec of these messages: degE7, millimetres and MAV_FRAME handling stay here.
"""

from __future__ import annotations

import asyncio
import logging
import math
from typing import Any, Final

from pmpc_offboard.errors import VehicleError
from pmpc_offboard.link.px4 import Px4Client
from pmpc_offboard.mavlink_enums import MavCmd, MavMissionType
from pmpc_offboard.mission import items as mi
from pmpc_offboard.mission.items import FRAME_MISSION, FenceZone, MissionItem
from pmpc_offboard.mission.path import Home

from pymavlink.dialects.v20 import common as mavlink  # isort: skip

log = logging.getLogger(__name__)

MISSION: Final = MavMissionType.MISSION
FENCE: Final = MavMissionType.FENCE
RALLY: Final = MavMissionType.RALLY
_INT_FRAMES: Final = frozenset({5, 6})
_HOME_POSITION_ID: Final = 242
_MAV = mavlink.MAVLink(None)


def decode_item(msg: Any) -> MissionItem:
    """Return the :class:`MissionItem` of a MISSION_ITEM_INT (x/y degE7 -> degrees)."""
    frame = int(msg.frame)
    if frame == FRAME_MISSION:
        x, y = float(msg.x), float(msg.y)
    else:
        x, y = float(msg.x) * 1e-7, float(msg.y) * 1e-7
    params = (float(msg.param1), float(msg.param2), float(msg.param3), float(msg.param4),
              x, y, float(msg.z))
    return MissionItem(int(msg.seq), int(msg.command), frame, params, bool(msg.autocontinue),
                       f"downloaded mission item {int(msg.seq)}")


def decode_fence(items: list[MissionItem]) -> tuple[FenceZone, ...]:
    """Return the zones of a downloaded fence list (polygons: param1 consecutive vertices)."""
    zones: list[FenceZone] = []
    i = 0
    while i < len(items):
        item = items[i]
        if item.command in (mi.FENCE_CIRCLE_INCLUSION, mi.FENCE_CIRCLE_EXCLUSION):
            zones.append(FenceZone(item.command == mi.FENCE_CIRCLE_INCLUSION,
                                   center=(item.lat_deg, item.lon_deg),
                                   radius_m=item.params[0], origin=f"fence item {i}"))
            i += 1
        elif item.command in (mi.FENCE_POLYGON_INCLUSION, mi.FENCE_POLYGON_EXCLUSION):
            n = round(item.params[0]) if math.isfinite(item.params[0]) else 0
            group = items[i:i + n]
            if n < 3 or len(group) < n:
                raise VehicleError(f"fence item {i}: polygon of {n} vertices is incomplete")
            zones.append(FenceZone(item.command == mi.FENCE_POLYGON_INCLUSION,
                                   tuple((g.lat_deg, g.lon_deg) for g in group),
                                   origin=f"fence items {i}..{i + n - 1}"))
            i += n
        else:
            i += 1  # a return point or something a fence does not use
    return tuple(zones)


async def _recv(q: asyncio.Queue[Any], mtype: str, timeout_s: float, **match: int) -> Any:
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout_s
    while True:
        left = end - loop.time()
        if left <= 0.0:
            raise TimeoutError
        msg = await asyncio.wait_for(q.get(), left)
        if msg.get_type() == mtype and all(int(getattr(msg, k, -1)) == v
                                           for k, v in match.items()):
            return msg


async def download(client: Px4Client, mission_type: int = MISSION, *, timeout_s: float = 1.0,
                   retries: int = 5) -> list[MissionItem]:
    """Return the vehicle's list of ``mission_type`` (0 mission, 1 fence, 2 rally)."""
    ts, tc = client.target_sysid, client.target_compid
    with client.listen("MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ACK") as q:
        count: int | None = None
        for _ in range(retries + 1):
            client.send(_MAV.mission_request_list_encode(ts, tc, mission_type))
            try:
                count = int((await _recv(q, "MISSION_COUNT", timeout_s,
                                         mission_type=mission_type)).count)
                break
            except TimeoutError:
                continue
        if count is None:
            raise VehicleError(f"mission download (type {mission_type}): no MISSION_COUNT after "
                               f"{retries + 1} MISSION_REQUEST_LIST")
        items: list[MissionItem] = []
        for seq in range(count):
            for _ in range(retries + 1):
                client.send(_MAV.mission_request_int_encode(ts, tc, seq, mission_type))
                try:
                    msg = await _recv(q, "MISSION_ITEM_INT", timeout_s, seq=seq,
                                      mission_type=mission_type)
                    items.append(decode_item(msg))
                    break
                except TimeoutError:
                    continue
            else:
                raise VehicleError(f"mission download (type {mission_type}): item {seq} of "
                                   f"{count} not received after {retries + 1} requests")
        client.send(_MAV.mission_ack_encode(ts, tc, 0, mission_type))
    log.info("downloaded %d item(s) of mission type %d", len(items), mission_type)
    return items


async def fetch_home(client: Px4Client, *, timeout_s: float = 1.0, retries: int = 5) -> Home:
    """Return the vehicle's home (HOME_POSITION: degE7, mm AMSL, local x/y/z)."""
    with client.listen("HOME_POSITION") as q:
        for _ in range(retries + 1):
            client.send(_MAV.command_long_encode(client.target_sysid, client.target_compid,
                                                 int(MavCmd.REQUEST_MESSAGE), 0, _HOME_POSITION_ID,
                                                 0, 0, 0, 0, 0, 0))
            try:
                m = await _recv(q, "HOME_POSITION", timeout_s)
            except TimeoutError:
                continue
            local = (float(m.x), float(m.y), float(m.z))
            if not all(math.isfinite(c) for c in local):
                local = (0.0, 0.0, 0.0)
            return Home(m.latitude * 1e-7, m.longitude * 1e-7, m.altitude * 1e-3, local)
    raise VehicleError(f"no HOME_POSITION after {retries + 1} requests: the vehicle has no home "
                       f"yet (a GPS fix is needed before a mission can be flown)")


__all__ = ["FENCE", "MISSION", "RALLY", "decode_fence", "decode_item", "download", "fetch_home"]
