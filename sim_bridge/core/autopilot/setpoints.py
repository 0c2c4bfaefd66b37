"""Setpoint types the autopilot takes and reports (SET_ATTITUDE_TARGET, LOCAL_NED, torques)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

__all__ = [
    "ATT_IGNORE_ATTITUDE",
    "ATT_IGNORE_PITCH_RATE",
    "ATT_IGNORE_ROLL_RATE",
    "ATT_IGNORE_THRUST",
    "ATT_IGNORE_YAW_RATE",
    "ATT_KNOWN_BITS",
    "ActuatorTarget",
    "AttitudeTarget",
    "PositionTarget",
]

#: SET_ATTITUDE_TARGET type_mask bits (MAVLink ATTITUDE_TARGET_TYPEMASK).
ATT_IGNORE_ROLL_RATE: Final = 1
ATT_IGNORE_PITCH_RATE: Final = 2
ATT_IGNORE_YAW_RATE: Final = 4
ATT_IGNORE_THRUST: Final = 64
ATT_IGNORE_ATTITUDE: Final = 128
#: Every bit a type_mask may carry (32 = THRUST_BODY_SET, accepted and unused).
ATT_KNOWN_BITS: Final = 1 | 2 | 4 | 32 | 64 | 128


@dataclass(frozen=True)
class AttitudeTarget:
    """An attitude / body-rate / thrust target with SET_ATTITUDE_TARGET semantics."""

    t_s: float  #: [s] simulation time it was set
    q_wxyz: tuple[float, float, float, float]  #: attitude FRD->NED; NaN when ignored
    body_rates_frd_rad_s: tuple[float, float, float]  #: [rad/s] FRD; NaN per ignored axis
    thrust_norm: float  #: [0..1] collective normalised thrust
    type_mask: int  #: SET_ATTITUDE_TARGET type_mask (1/2/4 rates, 64 thrust, 128 attitude ignored)


@dataclass(frozen=True)
class PositionTarget:
    """A local NED position / velocity / acceleration target; None = not controlled."""

    t_s: float  #: [s] simulation time it was set
    pos_ned_m: tuple[float, float, float] | None  #: [m] NED position
    vel_ned_m_s: tuple[float, float, float] | None  #: [m/s] NED velocity (feed-forward with pos)
    acc_ned_m_s2: tuple[float, float, float] | None  #: [m/s²] NED acceleration feed-forward
    yaw_rad: float | None  #: [rad] heading; None holds the current heading
    yaw_rate_rad_s: float | None  #: [rad/s] heading rate (used when yaw_rad is None)


@dataclass(frozen=True)
class ActuatorTarget:
    """Direct forces and torques of eq. (1) for the paper-faithful torque interface."""

    t_s: float  #: [s] simulation time it was set
    u_torque: tuple[float, float, float, float]  #: [U1 N, U2 N, U3 N, U4 N m]
