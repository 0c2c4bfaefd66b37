"""The service's edge to ``pmpc_offboard.link``: typed telemetry in, commands and setpoints out.

:class:`Px4Vehicle` wraps a :class:`~pmpc_offboard.link.px4.Px4Client`. It turns the codec's
typed telemetry into the service's samples (``state_assembly``) and status (``supervisor``),
satisfies the supervisor's ``VehicleCommands`` and the control loop's ``SetpointSink``. All MAVLink
encoding stays in ``link.codec`` (quaternion from ZYX Euler here is frame maths, ``frames``).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pmpc_offboard.algorithm.layout import Interface
from pmpc_offboard.frames import quat_from_euler
from pmpc_offboard.link import codec, message_ids
from pmpc_offboard.link.command_results import StreamError
from pmpc_offboard.link.decoding import (
    Attitude,
    AttitudeQuaternion,
    ExtendedSysState,
    Heartbeat,
    LocalPosition,
    Odometry,
)
from pmpc_offboard.link.px4 import Px4Client
from pmpc_offboard.service.state_assembly import AttitudeSample, PositionSample, StateAssembler
from pmpc_offboard.service.vehicle_status import VehicleStatus

FloatArray = NDArray[np.float64]

log = logging.getLogger(__name__)

#: Telemetry the daemon needs, by MAVLink message id.
LOCAL_POSITION_NED = message_ids.LOCAL_POSITION_NED
ATTITUDE_QUATERNION = message_ids.ATTITUDE_QUATERNION
EXTENDED_SYS_STATE = message_ids.EXTENDED_SYS_STATE


#: Resends of a flight command without an ACK (8 attempts, 0.5 s apart). Commands are
#: idempotent; on a link losing 30 % each way an attempt is answered with p = 0.49, so MAVSDK's
#: 4 attempts fail 7 % of the time (measured in tests/reliability) and 8 fail 0.5 %.
COMMAND_RETRIES = 7

class Px4Vehicle:
    """PX4 commands, setpoints and telemetry for the service, over one ``Px4Client``.

    ``home_alt_amsl_m``: altitude AMSL of the local origin, when known (the built-in simulator's
    home): the take-off command then asks for ``takeoff_alt_m`` above it; otherwise PX4's default
    take-off height (MIS_TAKEOFF_ALT) applies.
    """

    def __init__(
        self,
        client: Px4Client,
        *,
        takeoff_alt_m: float = 1.0,
        home_alt_amsl_m: float | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.client = client
        self.takeoff_alt_m = takeoff_alt_m
        self.home_alt_amsl_m = home_alt_amsl_m
        self.clock = clock
        self.setpoints_sent = 0
        self._have_quaternion = False
        self._have_local_position = False

    # -- VehicleCommands ----------------------------------------------------------------------

    async def arm(self) -> Any:
        """Arm (raises ``CommandFailed`` if PX4 refuses)."""
        return await self.client.arm(retries=COMMAND_RETRIES)

    async def disarm(self, force: bool = False) -> Any:
        """Disarm (``force`` also in the air)."""
        return await self.client.disarm(force=force, retries=COMMAND_RETRIES)

    async def takeoff(self, alt_m: float = math.nan) -> Any:
        """Take off to ``takeoff_alt_m`` above home if home is known, else PX4's default."""
        if self.home_alt_amsl_m is not None and math.isfinite(self.home_alt_amsl_m):
            return await self.client.takeoff(self.home_alt_amsl_m + self.takeoff_alt_m,
                                             retries=COMMAND_RETRIES)
        return await self.client.takeoff(retries=COMMAND_RETRIES)

    async def set_mode_offboard(self) -> Any:
        """Switch to OFFBOARD."""
        return await self.client.set_mode_offboard(retries=COMMAND_RETRIES)

    async def land(self) -> Any:
        """Switch to AUTO.LAND."""
        return await self.client.land(retries=COMMAND_RETRIES)

    # -- SetpointSink -------------------------------------------------------------------------

    def send_setpoint(self, u: FloatArray, interface: Interface, t_vehicle_s: float) -> None:
        """Send SET_ATTITUDE_TARGET: q + thrust (attitude) or body rates + thrust (rates)."""
        boot_ms = self.client.time_boot_ms()
        if interface is Interface.RATES:
            msg = codec.rates_target_msg(u[1:4], float(u[0]), time_boot_ms=boot_ms,
                                         target_system=self.client.target_sysid)
        else:
            q = quat_from_euler(float(u[1]), float(u[2]), float(u[3]))
            msg = codec.attitude_target_msg(q, float(u[0]), time_boot_ms=boot_ms,
                                            target_system=self.client.target_sysid)
        self.client.send(msg)
        self.setpoints_sent += 1

    # -- telemetry ----------------------------------------------------------------------------

    async def request_streams(self, rate_hz: float, timeout_s: float = 5.0) -> dict[int, float]:
        """Ask for position/attitude at the control rate, landed state at 5 Hz; check arrival.

        A stream that does not reach its rate is logged, not fatal: the control loop clocks on
        what arrives and the watchdog handles what does not.
        """
        rates = {LOCAL_POSITION_NED: rate_hz, ATTITUDE_QUATERNION: rate_hz,
                 EXTENDED_SYS_STATE: 5.0}
        try:
            return await self.client.ensure_streams(rates, timeout_s, tolerance=0.5,
                                                    window_s=0.5)
        except StreamError as exc:
            log.warning("%s", exc)
            return exc.measured_hz

    def dispatch(
        self, value: Any, assembler: StateAssembler, status: VehicleStatus,
        notify: Callable[[], None],
    ) -> None:
        """Feed one typed telemetry value into the assembler / status (no I/O)."""
        rx = self.clock()
        if isinstance(value, LocalPosition):
            self._have_local_position = True
            assembler.on_position(PositionSample(
                value.t_s, np.asarray(value.pos_ned_m), np.asarray(value.vel_ned_m_s), rx))
            notify()
        elif isinstance(value, AttitudeQuaternion):
            self._have_quaternion = True
            assembler.on_attitude(AttitudeSample.from_quaternion(
                value.t_s, np.asarray(value.q_wxyz), np.asarray(value.rates_frd_rad_s), rx))
            notify()
        elif isinstance(value, Attitude) and not self._have_quaternion:
            assembler.on_attitude(AttitudeSample(
                value.t_s, np.asarray(value.euler_rad), np.asarray(value.rates_frd_rad_s), rx))
            notify()
        elif isinstance(value, Odometry) and not (self._have_local_position
                                                  and self._have_quaternion):
            # ODOMETRY only stands in for the streams we asked for: PX4 sends it at its own
            # rate and phase, and mixing it in made the state's sample times jitter (ticks 9-34
            # ms apart where the streams were 20 ms; transitions then fell outside the period)
            assembler.on_position(PositionSample(
                value.t_s, np.asarray(value.pos_ned_m), np.asarray(value.vel_ned_m_s), rx))
            assembler.on_attitude(AttitudeSample.from_quaternion(
                value.t_s, np.asarray(value.q_wxyz), np.asarray(value.rates_frd_rad_s), rx))
            notify()
        elif isinstance(value, Heartbeat):
            status.on_heartbeat(value.mode, value.armed, assembler.vehicle_time_s)
        elif isinstance(value, ExtendedSysState):
            status.on_landed_state(value.landed_state)

    async def run_telemetry(
        self, assembler: StateAssembler, status: VehicleStatus, notify: Callable[[], None]
    ) -> None:
        """Consume the client's telemetry until the link closes or the task is cancelled."""
        types = [LocalPosition, AttitudeQuaternion, Attitude, Odometry, Heartbeat,
                 ExtendedSysState]
        async with self.client.subscribe(maxsize=512, types=types) as sub:
            async for value in sub:
                self.dispatch(value, assembler, status, notify)
