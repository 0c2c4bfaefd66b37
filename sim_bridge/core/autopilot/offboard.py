"""Offboard setpoints and PX4's "proof of life" rules: intake, checks, stream and loss timing.

PX4 takes OFFBOARD only while a setpoint stream runs at more than 2 Hz and has run for more than
1 s, and the commander's failsafe triggers when it stops for COM_OF_LOSS_T. The last setpoint
type received wins (position, attitude, body rates or the torque interface's actuator target).
"""

from __future__ import annotations

import math
from enum import StrEnum
from typing import Final

from numpy.typing import ArrayLike

from pmpc_offboard.errors import InputError
from pmpc_offboard.frames import Quat, Vec3, quat_normalize_f
from sim_bridge.core.autopilot.scalars import finite_scalar, finite_vec
from sim_bridge.core.autopilot.setpoints import (
    ATT_IGNORE_ATTITUDE,
    ATT_IGNORE_THRUST,
    ATT_KNOWN_BITS,
    ActuatorTarget,
    AttitudeTarget,
    PositionTarget,
)

__all__ = [
    "OFFBOARD_STREAM_MIN_DURATION_S",
    "OFFBOARD_STREAM_TIMEOUT_S",
    "OffboardKind",
    "OffboardSetpoints",
]

#: [s] a setpoint stream with a gap longer than this is not "> 2 Hz" (PX4's offboard rules).
OFFBOARD_STREAM_TIMEOUT_S: Final = 0.5
#: [s] the stream must already run for more than this before OFFBOARD is accepted.
OFFBOARD_STREAM_MIN_DURATION_S: Final = 1.0


class OffboardKind(StrEnum):
    """Which offboard setpoint type drives the vehicle (the last one set wins, like PX4)."""

    POSITION = "position"
    ATTITUDE = "attitude"
    RATES = "rates"
    ACTUATOR = "actuator"


class OffboardSetpoints:
    """The offboard setpoints received and their stream's timing, in simulation time [s].

    Each ``set_*`` checks its input (InputError naming the field, nothing changed), stores it,
    notes the stream and returns True if the kind of setpoint changed.
    """

    def __init__(self, t_s: float = 0.0, hover_thrust: float = 0.0) -> None:
        self.reset(t_s, hover_thrust)

    def reset(self, t_s: float, hover_thrust: float) -> None:
        """Forget every setpoint; the stream starts anew at ``t_s``."""
        self.kind: OffboardKind | None = None
        self._last_t: float | None = None
        self._stream_start_t = t_s
        self.position: PositionTarget | None = None
        self.attitude: AttitudeTarget | None = None
        self.actuator: ActuatorTarget | None = None
        #: [rad] heading the position setpoints fly (a yaw-rate setpoint integrates it).
        self.yaw_rad = 0.0
        #: [0..1] collective kept when an attitude setpoint ignores the thrust.
        self.thrust_norm = hover_thrust

    @property
    def current(self) -> PositionTarget | AttitudeTarget | ActuatorTarget | None:
        """Return the last setpoint of the kind in use, or None."""
        if self.kind is OffboardKind.POSITION:
            return self.position
        if self.kind in (OffboardKind.ATTITUDE, OffboardKind.RATES):
            return self.attitude
        if self.kind is OffboardKind.ACTUATOR:
            return self.actuator
        return None

    def stream_ok(self, t_s: float) -> bool:
        """Return True if the stream would allow OFFBOARD at ``t_s``: > 2 Hz for > 1 s."""
        last = self._last_t
        return (
            last is not None
            and t_s - last <= OFFBOARD_STREAM_TIMEOUT_S
            and last - self._stream_start_t > OFFBOARD_STREAM_MIN_DURATION_S
        )

    def lost(self, t_s: float, timeout_s: float) -> bool:
        """Return True if no setpoint arrived within ``timeout_s`` [s] before ``t_s``."""
        return self._last_t is None or t_s - self._last_t > timeout_s

    def _note(self, t: float, kind: OffboardKind) -> bool:
        changed = kind is not self.kind
        self.kind = kind
        if self._last_t is None or t - self._last_t > OFFBOARD_STREAM_TIMEOUT_S:
            self._stream_start_t = t
        self._last_t = max(t, self._last_t) if self._last_t is not None else t
        return changed

    def set_attitude(
        self,
        t: float,
        q_wxyz: ArrayLike | None,
        body_rates_frd_rad_s: ArrayLike | None,
        thrust_norm: float | None,
        type_mask: int,
    ) -> bool:
        """Take a SET_ATTITUDE_TARGET (82) at ``t`` [s]; see ``Autopilot.set_attitude_target``."""
        try:
            mask = int(type_mask)
        except (TypeError, ValueError) as exc:
            raise InputError(f"type_mask: {type_mask!r} is not an integer") from exc
        if mask < 0 or mask & ~ATT_KNOWN_BITS & 0xFF:
            raise InputError(f"type_mask: {type_mask!r} has unknown bits")
        use_att = not mask & ATT_IGNORE_ATTITUDE
        rate_used = (not mask & 1, not mask & 2, not mask & 4)
        if not use_att and not any(rate_used):
            raise InputError(f"type_mask: {mask} ignores both attitude and every body rate")
        nan = math.nan
        q: Quat = (nan, nan, nan, nan)
        if use_att:
            qv = finite_vec("q_wxyz", q_wxyz, 4)
            if qv is None:
                raise InputError("q_wxyz: required unless type_mask ignores the attitude")
            n = math.sqrt(sum(c * c for c in qv))
            if not 0.5 < n < 1.5:
                raise InputError(f"q_wxyz: {qv} is not a unit quaternion (norm {n:.3g})")
            q = quat_normalize_f((qv[0], qv[1], qv[2], qv[3]))
        rates: Vec3 = (nan, nan, nan)
        if any(rate_used):
            rv = finite_vec("body_rates_frd_rad_s", body_rates_frd_rad_s, 3)
            if rv is None:
                raise InputError("body_rates_frd_rad_s: required unless type_mask ignores them")
            for i, name in enumerate(("roll", "pitch", "yaw")):
                if rate_used[i] and abs(rv[i]) > 50.0:
                    raise InputError(
                        f"body_rates_frd_rad_s: {name} rate {rv[i]} rad/s out of range"
                    )
            rates = (rv[0] if rate_used[0] else nan, rv[1] if rate_used[1] else nan,
                     rv[2] if rate_used[2] else nan)
        if mask & ATT_IGNORE_THRUST:
            thrust = self.thrust_norm
        else:
            if thrust_norm is None:
                raise InputError("thrust_norm: required unless type_mask ignores it")
            thrust = finite_scalar("thrust_norm", thrust_norm)
            if not 0.0 <= thrust <= 1.0:
                raise InputError(f"thrust_norm: {thrust} must be in [0, 1]")
        self.thrust_norm = thrust
        self.attitude = AttitudeTarget(t, q, rates, thrust, mask)
        return self._note(t, OffboardKind.ATTITUDE if use_att else OffboardKind.RATES)

    def set_position(
        self,
        t: float,
        pos_ned_m: ArrayLike | None,
        vel_ned_m_s: ArrayLike | None,
        acc_ned_m_s2: ArrayLike | None,
        yaw_rad: float | None,
        yaw_rate_rad_s: float | None,
        *,
        current_yaw_rad: float,
        in_offboard: bool,
    ) -> bool:
        """Take a SET_POSITION_TARGET_LOCAL_NED at ``t`` [s] (see the autopilot's setter).

        Unless position setpoints already fly OFFBOARD, the heading starts from
        ``current_yaw_rad``.
        """
        pos = finite_vec("pos_ned_m", pos_ned_m, 3)
        vel = finite_vec("vel_ned_m_s", vel_ned_m_s, 3)
        acc = finite_vec("acc_ned_m_s2", acc_ned_m_s2, 3)
        if pos is None and vel is None and acc is None:
            raise InputError("pos_ned_m, vel_ned_m_s, acc_ned_m_s2: all ignored")
        if pos is not None and max(abs(c) for c in pos) > 1e5:
            raise InputError(f"pos_ned_m: {pos} out of range (|value| <= 1e5 m)")
        if vel is not None and max(abs(c) for c in vel) > 100.0:
            raise InputError(f"vel_ned_m_s: {vel} out of range (|value| <= 100 m/s)")
        if acc is not None and max(abs(c) for c in acc) > 100.0:
            raise InputError(f"acc_ned_m_s2: {acc} out of range (|value| <= 100 m/s²)")
        yaw = None if yaw_rad is None else finite_scalar("yaw_rad", yaw_rad)
        yaw_rate = None if yaw_rate_rad_s is None else finite_scalar("yaw_rate_rad_s",
                                                                     yaw_rate_rad_s)
        if yaw_rate is not None and abs(yaw_rate) > 50.0:
            raise InputError(f"yaw_rate_rad_s: {yaw_rate} out of range")
        if self.kind is not OffboardKind.POSITION or not in_offboard:
            self.yaw_rad = current_yaw_rad
        if yaw is not None:
            self.yaw_rad = yaw
        self.position = PositionTarget(
            t,
            None if pos is None else (pos[0], pos[1], pos[2]),
            None if vel is None else (vel[0], vel[1], vel[2]),
            None if acc is None else (acc[0], acc[1], acc[2]),
            yaw,
            yaw_rate,
        )
        return self._note(t, OffboardKind.POSITION)

    def set_actuator(self, t: float, u_torque: ArrayLike, u1_max_n: float) -> bool:
        """Take U1 [N], U2 [N], U3 [N], U4 [N m] of eq. (1) at ``t`` [s].

        U1 must be in [0, ``u1_max_n``] and |U2..U4| at most ``u1_max_n``.
        """
        u = finite_vec("u_torque", u_torque, 4)
        assert u is not None
        if not 0.0 <= u[0] <= u1_max_n:
            raise InputError(f"u_torque: U1 = {u[0]} N must be in [0, {u1_max_n:.3g}]")
        lim = u1_max_n
        if max(abs(u[1]), abs(u[2])) > lim or abs(u[3]) > lim:
            raise InputError(f"u_torque: U2..U4 = {u[1:]} out of range (|value| <= {lim:.3g})")
        self.actuator = ActuatorTarget(t, (u[0], u[1], u[2], u[3]))
        return self._note(t, OffboardKind.ACTUATOR)
