"""Rotation maths shared by every layer: NED world, FRD body, quaternions [w, x, y, z], ZYX Euler.

These are frame *relations*, not unit or encoding conversions (those live in the codec modules).
A quaternion ``q_wxyz`` rotates vectors from the FRD body frame to the NED world frame, which is
PX4's convention (SET_ATTITUDE_TARGET.q, ATTITUDE_QUATERNION.q); Euler angles are ZYX
(yaw ψ about z, then pitch θ about y, then roll φ about x).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


def wrap_angle(angle_rad: ArrayLike) -> FloatArray:
    """Return angle(s) wrapped to [-π, π) in rad."""
    a = np.asarray(angle_rad, dtype=float)
    return np.asarray((a + math.pi) % (2.0 * math.pi) - math.pi)


def quat_from_euler(roll_rad: float, pitch_rad: float, yaw_rad: float) -> FloatArray:
    """Return the unit quaternion [w, x, y, z] (FRD -> NED) of ZYX Euler angles in rad."""
    cr, sr = math.cos(0.5 * roll_rad), math.sin(0.5 * roll_rad)
    cp, sp = math.cos(0.5 * pitch_rad), math.sin(0.5 * pitch_rad)
    cy, sy = math.cos(0.5 * yaw_rad), math.sin(0.5 * yaw_rad)
    return np.array(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ]
    )


def euler_from_quat(q_wxyz: ArrayLike) -> FloatArray:
    """Return ZYX Euler angles [roll, pitch, yaw] in rad of a quaternion [w, x, y, z].

    The quaternion need not be normalised; pitch is clipped to ±π/2 at the gimbal-lock boundary.
    """
    w, x, y, z = (float(v) for v in np.asarray(q_wxyz, dtype=float))
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not n > 0.0 or not math.isfinite(n):
        raise ValueError(f"quaternion {q_wxyz!r} has no finite non-zero norm")
    w, x, y, z = w / n, x / n, y / n, z / n
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    sinp = max(-1.0, min(1.0, 2.0 * (w * y - z * x)))
    pitch = math.asin(sinp)
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return np.array([roll, pitch, yaw])


def rotation_from_euler(roll_rad: float, pitch_rad: float, yaw_rad: float) -> FloatArray:
    """Return the 3x3 rotation matrix R (FRD body -> NED world) of ZYX Euler angles in rad."""
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array(
        [
            [cp * cy, sr * sp * cy - cr * sy, cr * sp * cy + sr * sy],
            [cp * sy, sr * sp * sy + cr * cy, cr * sp * sy - sr * cy],
            [-sp, sr * cp, cr * cp],
        ]
    )


def rotation_from_quat(q_wxyz: ArrayLike) -> FloatArray:
    """Return the 3x3 rotation matrix R (FRD body -> NED world) of a quaternion [w, x, y, z]."""
    w, x, y, z = (float(v) for v in np.asarray(q_wxyz, dtype=float))
    n = w * w + x * x + y * y + z * z
    s = 2.0 / n
    return np.array(
        [
            [1 - s * (y * y + z * z), s * (x * y - w * z), s * (x * z + w * y)],
            [s * (x * y + w * z), 1 - s * (x * x + z * z), s * (y * z - w * x)],
            [s * (x * z - w * y), s * (y * z + w * x), 1 - s * (x * x + y * y)],
        ]
    )


def euler_rates_from_body_rates(euler_rad: ArrayLike, rates_frd_rad_s: ArrayLike) -> FloatArray:
    """Return ZYX Euler-angle rates [φ̇, θ̇, ψ̇] in rad/s from FRD body rates [p, q, r] in rad/s."""
    roll, pitch, _ = (float(v) for v in np.asarray(euler_rad, dtype=float))
    p, q, r = (float(v) for v in np.asarray(rates_frd_rad_s, dtype=float))
    cr, sr = math.cos(roll), math.sin(roll)
    cp = math.cos(pitch)
    tp = math.tan(pitch)
    cp = cp if abs(cp) > 1e-6 else math.copysign(1e-6, cp)
    return np.array([p + (q * sr + r * cr) * tp, q * cr - r * sr, (q * sr + r * cr) / cp])


def body_rates_from_euler_rates(euler_rad: ArrayLike, euler_rates_rad_s: ArrayLike) -> FloatArray:
    """Return FRD body rates [p, q, r] in rad/s from ZYX Euler-angle rates [φ̇, θ̇, ψ̇] in rad/s."""
    roll, pitch, _ = (float(v) for v in np.asarray(euler_rad, dtype=float))
    dphi, dtheta, dpsi = (float(v) for v in np.asarray(euler_rates_rad_s, dtype=float))
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    return np.array([dphi - sp * dpsi, cr * dtheta + sr * cp * dpsi, -sr * dtheta + cr * cp * dpsi])
