"""Typed setpoints and commands -> MAVLink, and the wire limits.

Everything outside this module and ``pmpc_offboard.link.decoding`` (what is received) is SI,
NED world, FRD body, quaternions [w, x, y, z] (docs/design.md, "Conventions"). Here, and only
there: milliseconds, millivolts, centiamps, percent, PX4's packed ``custom_mode`` (its numbers in
:mod:`pmpc_offboard.px4_modes`), MAVLink ``type_mask`` bits, the ODOMETRY body-frame velocity
rotation.

Encoders refuse non-finite or out-of-limit values with :class:`~pmpc_offboard.errors.InputError`
naming the field, so no such setpoint ever reaches the wire.

Inputs of the control interfaces (docs/INTERFACES.md, "Inputs"): ``attitude`` and ``rates``
travel in SET_ATTITUDE_TARGET (q + normalised thrust, or body rates + thrust with type_mask 128);
``torque`` carries the paper's U1..U4 of eq. (1) in SET_ACTUATOR_CONTROL_TARGET, normalised by a
:class:`TorqueScale` both ends agree on.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Final

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from pmpc_offboard.errors import InputError
from pmpc_offboard.mavlink_enums import (
    ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE,
    MavAutopilot,
    MavFrame,
    MavState,
    MavType,
)

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]

# -- limits: physically impossible values are wire corruption, not telemetry ------------------
#: [m] |position| beyond this is out of range (local frames are at most a few hundred km wide).
MAX_POSITION_M: Final = 1.0e6
#: [m/s] |velocity| bound.
MAX_SPEED_M_S: Final = 300.0
#: [rad/s] |body rate| bound (PX4 gyros saturate at 2000 deg/s ≈ 35 rad/s).
MAX_RATE_RAD_S: Final = 100.0
#: Accepted |‖q‖ − 1| of a received attitude quaternion (it is renormalised).
QUAT_NORM_TOL: Final = 0.05
#: [rad/s] |body rate setpoint| the encoder accepts.
MAX_RATE_SETPOINT_RAD_S: Final = 20.0




# -- the paper's U on the wire --------------------------------------------------------------
@dataclass(frozen=True)
class TorqueScale:
    """Full-scale values mapping the paper's U (eq. 1) to SET_ACTUATOR_CONTROL_TARGET controls.

    ``controls[0..3] = [U2/u2_max_n, U3/u3_max_n, U4/u4_max_n_m, U1/u1_max_n]`` (PX4 actuator
    group 0 order roll, pitch, yaw, thrust), each within [-1, 1] (thrust within [0, 1]).
    """

    u1_max_n: float = 40.0  #: [N] collective thrust at control 1.0
    u2_max_n: float = 10.0  #: [N] roll differential force at control ±1.0
    u3_max_n: float = 10.0  #: [N] pitch differential force at control ±1.0
    u4_max_n_m: float = 1.0  #: [N·m] yaw torque at control ±1.0

    def __post_init__(self) -> None:
        for name in ("u1_max_n", "u2_max_n", "u3_max_n", "u4_max_n_m"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0.0):
                raise InputError(f"TorqueScale.{name} must be finite and > 0, got {v!r}")



# -- encoders ---------------------------------------------------------------------------------
def _in(value: Any, name: str, lo: float, hi: float) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name} must be a number, got {value!r}") from exc
    if not math.isfinite(v):
        raise InputError(f"{name} must be finite, got {v}")
    if not lo <= v <= hi:
        raise InputError(f"{name} = {v} out of range [{lo}, {hi}]")
    return v


def _in_vec(values: Any, name: str, n: int, bound: float) -> list[float]:
    try:
        seq = [float(v) for v in np.asarray(values, dtype=float).reshape(-1)]
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name} must be {n} numbers, got {values!r}") from exc
    if len(seq) != n:
        raise InputError(f"{name} must have {n} components, got {len(seq)}")
    return [_in(v, f"{name}[{i}]", -bound, bound) for i, v in enumerate(seq)]


def _target(target_system: int, target_component: int) -> tuple[int, int]:
    if not 0 <= int(target_system) <= 255 or not 0 <= int(target_component) <= 255:
        raise InputError(f"target ({target_system}, {target_component}) out of range 0..255")
    return int(target_system), int(target_component)


def _boot_ms(time_boot_ms: int) -> int:
    if not 0 <= int(time_boot_ms) <= 0xFFFFFFFF:
        raise InputError(f"time_boot_ms {time_boot_ms} out of range 0..2^32-1")
    return int(time_boot_ms)


def _unit_quat(q_wxyz: Any) -> list[float]:
    q = _in_vec(q_wxyz, "q_wxyz", 4, 2.0)
    n = math.sqrt(sum(v * v for v in q))
    if abs(n - 1.0) > 1e-3:
        raise InputError(f"q_wxyz must be a unit quaternion, norm is {n:.6g}")
    return [v / n for v in q]


def attitude_target_msg(
    q_wxyz: Any,
    thrust_norm: float,
    body_rates_frd_rad_s: Any | None = None,
    *,
    time_boot_ms: int = 0,
    target_system: int = 1,
    target_component: int = 1,
) -> Any:
    """Return SET_ATTITUDE_TARGET (82) for the ``attitude`` interface: q (FRD -> NED) + thrust.

    ``thrust_norm`` is the normalised collective thrust 0..1 (docs/INTERFACES.md "Inputs");
    ``body_rates_frd_rad_s`` are feed-forward rates, or None to ignore them (type_mask 7).
    """
    q = _unit_quat(q_wxyz)
    thrust = _in(thrust_norm, "thrust_norm", 0.0, 1.0)
    if body_rates_frd_rad_s is None:
        rates, mask = [0.0, 0.0, 0.0], 0b111
    else:
        rates, mask = _in_vec(body_rates_frd_rad_s, "body_rates_frd_rad_s", 3,
                              MAX_RATE_SETPOINT_RAD_S), 0
    ts, tc = _target(target_system, target_component)
    return mavlink.MAVLink_set_attitude_target_message(
        _boot_ms(time_boot_ms), ts, tc, mask, q, rates[0], rates[1], rates[2], thrust)


def rates_target_msg(
    rates_frd_rad_s: Any,
    thrust_norm: float,
    *,
    time_boot_ms: int = 0,
    target_system: int = 1,
    target_component: int = 1,
) -> Any:
    """Return SET_ATTITUDE_TARGET (82) for the ``rates`` interface: type_mask 128 (no attitude).

    ``rates_frd_rad_s`` = [p, q, r] FRD body-rate setpoints; q is sent as identity (ignored).
    """
    rates = _in_vec(rates_frd_rad_s, "rates_frd_rad_s", 3, MAX_RATE_SETPOINT_RAD_S)
    thrust = _in(thrust_norm, "thrust_norm", 0.0, 1.0)
    ts, tc = _target(target_system, target_component)
    return mavlink.MAVLink_set_attitude_target_message(
        _boot_ms(time_boot_ms), ts, tc, ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE,
        [1.0, 0.0, 0.0, 0.0], rates[0], rates[1], rates[2], thrust)


def position_target_msg(
    pos_ned_m: Any | None = None,
    vel_ned_m_s: Any | None = None,
    acc_ned_m_s2: Any | None = None,
    yaw_rad: float | None = None,
    yaw_rate_rad_s: float | None = None,
    *,
    time_boot_ms: int = 0,
    target_system: int = 1,
    target_component: int = 1,
) -> Any:
    """Return SET_POSITION_TARGET_LOCAL_NED (84), frame LOCAL_NED; ``None`` parts are ignored.

    The type_mask is built from what is given (position + yaw only = 0x9F8 like MAVSDK);
    ignored fields are sent as 0, never NaN.
    """
    if all(v is None for v in (pos_ned_m, vel_ned_m_s, acc_ned_m_s2, yaw_rad, yaw_rate_rad_s)):
        raise InputError("position_target_msg needs at least one of pos/vel/acc/yaw/yaw_rate")
    mask = 0
    parts: list[list[float]] = []
    for value, name, bits, bound in ((pos_ned_m, "pos_ned_m", 0x7, MAX_POSITION_M),
                                     (vel_ned_m_s, "vel_ned_m_s", 0x38, MAX_SPEED_M_S),
                                     (acc_ned_m_s2, "acc_ned_m_s2", 0x1C0, 100.0)):
        if value is None:
            mask |= bits
            parts.append([0.0, 0.0, 0.0])
        else:
            parts.append(_in_vec(value, name, 3, bound))
    yaw = 0.0
    if yaw_rad is None:
        mask |= 1024
    else:
        yaw = _in(yaw_rad, "yaw_rad", -4 * math.pi, 4 * math.pi)
    yaw_rate = 0.0
    if yaw_rate_rad_s is None:
        mask |= 2048
    else:
        yaw_rate = _in(yaw_rate_rad_s, "yaw_rate_rad_s", -MAX_RATE_SETPOINT_RAD_S,
                       MAX_RATE_SETPOINT_RAD_S)
    ts, tc = _target(target_system, target_component)
    (x, y, z), (vx, vy, vz), (ax, ay, az) = parts
    return mavlink.MAVLink_set_position_target_local_ned_message(
        _boot_ms(time_boot_ms), ts, tc, int(MavFrame.LOCAL_NED), mask, x, y, z, vx, vy, vz,
        ax, ay, az, yaw, yaw_rate)


def actuator_target_msg(
    u_torque: Any,
    scale: TorqueScale,
    *,
    time_usec: int = 0,
    target_system: int = 1,
    target_component: int = 1,
) -> Any:
    """Return SET_ACTUATOR_CONTROL_TARGET (139) carrying the paper's U = [U1, U2, U3, U4] (eq. 1).

    U1 in [0, u1_max_n] N, U2/U3 within ±u2/u3_max_n N, U4 within ±u4_max_n_m N·m (see
    :class:`TorqueScale` for the control layout); anything outside raises InputError.
    """
    u = _in_vec(u_torque, "u_torque", 4, math.inf)
    u1 = _in(u[0], "u_torque[0] (U1_N)", 0.0, scale.u1_max_n)
    u2 = _in(u[1], "u_torque[1] (U2_N)", -scale.u2_max_n, scale.u2_max_n)
    u3 = _in(u[2], "u_torque[2] (U3_N)", -scale.u3_max_n, scale.u3_max_n)
    u4 = _in(u[3], "u_torque[3] (U4_N_m)", -scale.u4_max_n_m, scale.u4_max_n_m)
    if not 0 <= int(time_usec) < 2**64:
        raise InputError(f"time_usec {time_usec} out of range")
    ts, tc = _target(target_system, target_component)
    controls = [u2 / scale.u2_max_n, u3 / scale.u3_max_n, u4 / scale.u4_max_n_m,
                u1 / scale.u1_max_n, 0.0, 0.0, 0.0, 0.0]
    return mavlink.MAVLink_set_actuator_control_target_message(int(time_usec), 0, ts, tc, controls)


def command_long(
    command: int,
    params: Sequence[float] = (),
    *,
    target_system: int = 1,
    target_component: int = 1,
    confirmation: int = 0,
) -> Any:
    """Return COMMAND_LONG (76); missing params are 0; NaN is allowed (MAVLink's "unused").

    Infinite params raise InputError (NaN has a documented meaning, ±inf has none).
    """
    if not 0 <= int(command) <= 0xFFFF:
        raise InputError(f"command id {command} out of range 0..65535")
    if len(params) > 7:
        raise InputError(f"command {command}: at most 7 params, got {len(params)}")
    p = [float(v) for v in params] + [0.0] * (7 - len(params))
    for i, v in enumerate(p):
        if math.isinf(v):
            raise InputError(f"command {command}: param{i + 1} is infinite")
    if not 0 <= int(confirmation) <= 255:
        raise InputError(f"confirmation {confirmation} out of range 0..255")
    ts, tc = _target(target_system, target_component)
    return mavlink.MAVLink_command_long_message(ts, tc, int(command), int(confirmation), *p)


def heartbeat_msg(
    mav_type: int = MavType.ONBOARD_CONTROLLER,
    autopilot: int = MavAutopilot.INVALID,
    system_status: int = MavState.ACTIVE,
) -> Any:
    """Return the companion computer's HEARTBEAT (0): onboard controller, no autopilot."""
    return mavlink.MAVLink_heartbeat_message(int(mav_type), int(autopilot), 0, 0,
                                             int(system_status), 3)
