"""MAV_CMD handling of the simulated vehicle (COMMAND_LONG / COMMAND_INT), and its observer seam.

:class:`CommandHandler` runs one command against the simulation and returns the MAV_RESULT for
the COMMAND_ACK and the messages to send after it, as PX4's commander and MAVLink module answer.
A :data:`CommandObserver` attached to the vehicle sees every command with its result (a
:class:`CommandEvent`) and may substitute the result the ACK carries: the seam for recording and
fault injection.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Final

from pymavlink.dialects.v20 import common as mavlink

from pmpc_offboard.errors import InputError
from pmpc_offboard.mavlink_enums import MavResult
from pmpc_offboard.px4_modes import FORCE_ARM_DISARM_MAGIC, MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
from sim_bridge.core.autopilot.modes import FlightMode
from sim_bridge.core.mission_store import MissionStore, MissionType
from sim_bridge.core.simulation import Simulation
from sim_bridge.mavlink.peers import Peer
from sim_bridge.mavlink.telemetry import TelemetryEncoder, VehicleSnapshot

__all__ = ["CommandEvent", "CommandHandler", "CommandObserver", "transition"]

_MESSAGE_INTERVAL_ID: Final = mavlink.MAVLINK_MSG_ID_MESSAGE_INTERVAL
_ACCEPTED: Final = int(MavResult.ACCEPTED)
_TEMPORARILY_REJECTED: Final = int(MavResult.TEMPORARILY_REJECTED)
_DENIED: Final = int(MavResult.DENIED)
_UNSUPPORTED: Final = int(MavResult.UNSUPPORTED)
_FAILED: Final = int(MavResult.FAILED)


@dataclass(frozen=True)
class CommandEvent:
    """One command the vehicle ran: COMMAND_LONG, COMMAND_INT or SET_MODE (as DO_SET_MODE)."""

    #: [s] simulation time at which it arrived
    t_s: float
    #: MAV_CMD id
    command: int
    #: param1..param7 (COMMAND_INT's x, y in degrees, z as sent)
    params: tuple[float, ...]
    #: MAV_RESULT the vehicle answers (before any observer's substitution)
    result: int
    #: the autopilot's armed state before and after the command ran
    armed_before: bool
    armed_after: bool
    #: index of the link it came on (VehicleConfig.links)
    link_index: int


#: Sees each command after it ran; returns None to keep the result, or a MAV_RESULT for the ACK
#: to carry instead (the command's effect on the vehicle stays: only the answer changes).
CommandObserver = Callable[[CommandEvent], int | None]


def transition(result: Any) -> int:
    """Return the MAV_RESULT PX4's commander sends for a refused state transition.

    PX4's commander answers every refused arming, disarming or mode transition (failed checks,
    disarm in the air, no offboard stream, RTL on the ground) with TEMPORARILY_REJECTED (DENIED
    is kept for malformed parameters); the pure autopilot reports these as DENIED.
    """
    r = int(result)
    return _TEMPORARILY_REJECTED if r == _DENIED else r


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


def _mode_from_px4(main: int, sub: int) -> FlightMode | None:
    try:
        return FlightMode.from_px4(main, sub)
    except (ValueError, KeyError, InputError):
        return None


class CommandHandler:
    """Runs MAV_CMDs against a simulation (its autopilot) and the mission store."""

    def __init__(
        self,
        simulation: Simulation,
        missions: MissionStore,
        encoder: TelemetryEncoder,
        snapshot: Callable[[], VehicleSnapshot],
        home_alt_m: float,
    ) -> None:
        self._sim = simulation
        self._missions = missions
        self._encoder = encoder
        self._snapshot = snapshot
        self._home_alt_m = home_alt_m

    def run(
        self, command: int, p: tuple[float, ...], peer: Peer | None = None
    ) -> tuple[int, list[Any]]:
        """Run one MAV_CMD (params p1..p7); return (MAV_RESULT, messages to send after the ACK).

        ``peer`` (who sent it) is needed by the per-peer stream commands.
        """
        sim = self._sim
        ap = sim.autopilot
        t = float(sim.t_s)
        if command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            if not math.isfinite(p[0]) or round(p[0]) not in (0, 1):
                return _DENIED, []
            force = math.isfinite(p[1]) and round(p[1]) == FORCE_ARM_DISARM_MAGIC
            if round(p[0]) == 0:
                return transition(ap.disarm(t, force=force)), []
            return transition(ap.arm(t, force=force)), []
        if command == mavlink.MAV_CMD_DO_SET_MODE:
            return self._set_mode(t, p), []
        if command == mavlink.MAV_CMD_NAV_TAKEOFF:
            alt = p[6] - self._home_alt_m if math.isfinite(p[6]) else None
            if alt is not None and not 0.1 <= alt <= 500.0:
                return _DENIED, []
            return transition(ap.takeoff(t, alt)), []
        if command == mavlink.MAV_CMD_NAV_LAND:
            return transition(ap.land(t)), []
        if command == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return transition(ap.return_to_launch(t)), []
        if command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            if peer is None or not _finite(p[0], p[1]):
                return _DENIED, []
            ok = peer.streams.set_interval_us(round(p[0]), float(p[1]), t)
            return (_ACCEPTED if ok else _FAILED), []
        if command == mavlink.MAV_CMD_REQUEST_MESSAGE:
            return self._request_message(p, peer)
        if command == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            return _ACCEPTED, [self._encoder.autopilot_version()]
        if command == mavlink.MAV_CMD_DO_SET_MISSION_CURRENT:
            ok = math.isfinite(p[0]) and self._missions.set_current(round(p[0]))
            return (_ACCEPTED if ok else _FAILED), []
        if command == mavlink.MAV_CMD_MISSION_START:
            # PX4: start the mission (from param1 if given) by switching to AUTO.MISSION
            if math.isfinite(p[0]) and p[0] >= 0 and round(p[0]) < self._missions.count(
                    MissionType.MISSION):
                self._missions.set_current(round(p[0]))
            return transition(ap.set_mode(t, FlightMode.AUTO_MISSION)), []
        return _UNSUPPORTED, []

    def _request_message(
        self, p: tuple[float, ...], peer: Peer | None
    ) -> tuple[int, list[Any]]:
        if not math.isfinite(p[0]):
            return _DENIED, []
        msg_id = round(p[0])
        if msg_id == _MESSAGE_INTERVAL_ID and peer is not None and math.isfinite(p[1]):
            rate = peer.streams.rate_hz(int(p[1]))
            iv = int(1e6 / rate) if rate > 0 else -1
            return _ACCEPTED, [self._encoder.mav.message_interval_encode(int(p[1]), iv)]
        # SYSTEM_TIME's unix time is the wall clock (the only field that is not simulated)
        m = self._encoder.encode(msg_id, self._snapshot(), int(time.time() * 1e6))
        return (_ACCEPTED, [m]) if m is not None else (_DENIED, [])

    def _set_mode(self, t: float, p: tuple[float, ...]) -> int:
        if not _finite(p[0], p[1], p[2]):
            return _DENIED
        base = round(p[0])
        if not base & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return _TEMPORARILY_REJECTED  # base-mode-only switching needs RC modes we lack
        mode = _mode_from_px4(round(p[1]), round(p[2]))
        if mode is None:
            return _TEMPORARILY_REJECTED  # PX4 rejects modes it cannot enter (no RC, no mission)
        return transition(self._sim.autopilot.set_mode(t, mode))
