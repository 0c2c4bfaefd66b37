"""Rotation maths shared by every layer: NED world, FRD body, quaternions [w, x, y, z], ZYX Euler.

These are frame *relations*, not unit or encoding conversions (those live in the codec modules).
A quaternion ``q_wxyz`` rotates vectors from the FRD body frame to the NED world frame, which is
PX4's convention (SET_ATTITUDE_TARGET.q, ATTITUDE_QUATERNION.q); Euler angles are ZYX
(yaw ψ about z, then pitch θ about y, then roll φ about x).

Each relation is written once, in up to three forms that give the same numbers:

- on plain float tuples (``Quat``, ``Vec3``), for the simulator's autopilot, which runs them at
  1 kHz where building NumPy arrays would cost more than the maths;
- on one NumPy vector (most callers); where both exist the NumPy form calls the tuple form;
- on ``(n, k)`` arrays (``*_array``), for log replay; ``tests/test_frames.py`` checks them against
  the one-vector forms.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]
#: A quaternion [w, x, y, z] as floats.
Quat = tuple[float, float, float, float]
#: A 3-vector as floats.
Vec3 = tuple[float, float, float]

__all__ = [
    "Quat",
    "Vec3",
    "body_rates_from_euler_rates",
    "body_rates_from_euler_rates_f",
    "body_z_in_world_f",
    "euler_from_quat",
    "euler_from_quat_array",
    "euler_rates_from_body_rates",
    "euler_rates_from_body_rates_array",
    "quat_between_f",
    "quat_conj_f",
    "quat_from_body_z_yaw_f",
    "quat_from_euler",
    "quat_from_euler_f",
    "quat_mul_f",
    "quat_normalize_f",
    "rotation_from_euler",
    "rotation_from_quat",
    "world_z_in_body_f",
    "wrap_angle",
]


# -- float-tuple forms ------------------------------------------------------------------------


def quat_mul_f(a: Quat, b: Quat) -> Quat:
    """Return the Hamilton product a ⊗ b (rotate by b, then by a)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def quat_conj_f(q: Quat) -> Quat:
    """Return the conjugate (the inverse rotation of a unit quaternion)."""
    return (q[0], -q[1], -q[2], -q[3])


def quat_normalize_f(q: Quat) -> Quat:
    """Return ``q`` scaled to unit norm (``q`` must not be zero)."""
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


def quat_from_euler_f(roll_rad: float, pitch_rad: float, yaw_rad: float) -> Quat:
    """Return the unit quaternion (FRD -> NED) of ZYX Euler angles in rad."""
    cr, sr = math.cos(0.5 * roll_rad), math.sin(0.5 * roll_rad)
    cp, sp = math.cos(0.5 * pitch_rad), math.sin(0.5 * pitch_rad)
    cy, sy = math.cos(0.5 * yaw_rad), math.sin(0.5 * yaw_rad)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def body_z_in_world_f(q: Quat) -> Vec3:
    """Return the FRD body z axis in NED (third column of R(q)) of a unit quaternion."""
    w, x, y, z = q
    return (2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y))


def world_z_in_body_f(q: Quat) -> Vec3:
    """Return the NED z axis in the FRD body frame (third row of R(q)) of a unit quaternion."""
    w, x, y, z = q
    return (2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y))


def quat_between_f(src: Vec3, dst: Vec3) -> Quat:
    """Return the shortest rotation taking unit ``src`` to unit ``dst`` (PX4 Quaternion(v1, v2))."""
    cx = src[1] * dst[2] - src[2] * dst[1]
    cy = src[2] * dst[0] - src[0] * dst[2]
    cz = src[0] * dst[1] - src[1] * dst[0]
    dot = src[0] * dst[0] + src[1] * dst[1] + src[2] * dst[2]
    if cx * cx + cy * cy + cz * cz < 1e-10 and dot < 0.0:
        # 180°: rotate about the axis most orthogonal to src
        ax, ay, az = abs(src[0]), abs(src[1]), abs(src[2])
        if ax < ay:
            o = (1.0, 0.0, 0.0) if ax < az else (0.0, 0.0, 1.0)
        else:
            o = (0.0, 1.0, 0.0) if ay < az else (0.0, 0.0, 1.0)
        cx = src[1] * o[2] - src[2] * o[1]
        cy = src[2] * o[0] - src[0] * o[2]
        cz = src[0] * o[1] - src[1] * o[0]
        return quat_normalize_f((0.0, cx, cy, cz))
    return quat_normalize_f((dot + 1.0, cx, cy, cz))


def quat_from_body_z_yaw_f(bz: Vec3, yaw_rad: float) -> Quat:
    """Return the attitude whose body z axis is ``bz`` (unit, NED) with heading ``yaw_rad``.

    PX4 ``ControlMath::bodyzToAttitude``; the result has w >= 0.
    """
    # y_C: the horizontal axis perpendicular to the heading
    ycx, ycy = -math.sin(yaw_rad), math.cos(yaw_rad)
    # body_x = y_C x body_z
    bx = (ycy * bz[2], -ycx * bz[2], ycx * bz[1] - ycy * bz[0])
    if bz[2] < 0.0:
        bx = (-bx[0], -bx[1], -bx[2])
    n = math.sqrt(bx[0] * bx[0] + bx[1] * bx[1] + bx[2] * bx[2])
    if n < 1e-8:  # thrust horizontal: any x axis in the vertical plane
        bx = (0.0, 0.0, 1.0)
        n = 1.0
    bx = (bx[0] / n, bx[1] / n, bx[2] / n)
    # body_y = body_z x body_x
    by = (
        bz[1] * bx[2] - bz[2] * bx[1],
        bz[2] * bx[0] - bz[0] * bx[2],
        bz[0] * bx[1] - bz[1] * bx[0],
    )
    # R = [bx by bz] (columns) -> quaternion (Shepperd)
    r00, r10, r20 = bx
    r01, r11, r21 = by
    r02, r12, r22 = bz
    tr = r00 + r11 + r22
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = (0.25 * s, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s)
    elif r00 > r11 and r00 > r22:
        s = 2.0 * math.sqrt(1.0 + r00 - r11 - r22)
        q = ((r21 - r12) / s, 0.25 * s, (r01 + r10) / s, (r02 + r20) / s)
    elif r11 > r22:
        s = 2.0 * math.sqrt(1.0 + r11 - r00 - r22)
        q = ((r02 - r20) / s, (r01 + r10) / s, 0.25 * s, (r12 + r21) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + r22 - r00 - r11)
        q = ((r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, 0.25 * s)
    q = quat_normalize_f(q)
    return q if q[0] >= 0.0 else (-q[0], -q[1], -q[2], -q[3])


def body_rates_from_euler_rates_f(
    roll_rad: float, pitch_rad: float, droll_rad_s: float, dpitch_rad_s: float, dyaw_rad_s: float
) -> Vec3:
    """Return FRD body rates (p, q, r) in rad/s from ZYX Euler angles and their rates."""
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    return (
        droll_rad_s - sp * dyaw_rad_s,
        cr * dpitch_rad_s + sr * cp * dyaw_rad_s,
        -sr * dpitch_rad_s + cr * cp * dyaw_rad_s,
    )


# -- one-vector NumPy forms -------------------------------------------------------------------


def wrap_angle(angle_rad: ArrayLike) -> FloatArray:
    """Return angle(s) wrapped to [-π, π) in rad (any shape)."""
    a = np.asarray(angle_rad, dtype=float)
    return np.asarray((a + math.pi) % (2.0 * math.pi) - math.pi)


def quat_from_euler(roll_rad: float, pitch_rad: float, yaw_rad: float) -> FloatArray:
    """Return the unit quaternion [w, x, y, z] (FRD -> NED) of ZYX Euler angles in rad."""
    return np.array(quat_from_euler_f(roll_rad, pitch_rad, yaw_rad))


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
    return np.array(body_rates_from_euler_rates_f(roll, pitch, dphi, dtheta, dpsi))


# -- (n, k) array forms -----------------------------------------------------------------------


def euler_from_quat_array(q_wxyz: FloatArray) -> FloatArray:
    """Return (n, 3) ZYX Euler angles [roll, pitch, yaw] in rad of (n, 4) quaternions [w,x,y,z].

    Array form of :func:`euler_from_quat`; a zero or non-finite quaternion gives NaN angles.
    """
    q = np.asarray(q_wxyz, dtype=float)
    norm = np.linalg.norm(q, axis=1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        q = q / norm
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    roll = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2.0 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return np.stack([roll, pitch, yaw], axis=1)


def euler_rates_from_body_rates_array(
    euler_rad: FloatArray, rates_frd_rad_s: FloatArray
) -> FloatArray:
    """Return (n, 3) ZYX Euler-angle rates in rad/s from (n, 3) angles and FRD body rates [p,q,r].

    Array form of :func:`euler_rates_from_body_rates` (the kinematics behind V_a of eq. (1)).
    """
    roll, pitch = euler_rad[:, 0], euler_rad[:, 1]
    p, q, r = rates_frd_rad_s[:, 0], rates_frd_rad_s[:, 1], rates_frd_rad_s[:, 2]
    cr, sr = np.cos(roll), np.sin(roll)
    cp = np.cos(pitch)
    tp = np.tan(pitch)
    cp = np.where(np.abs(cp) > 1e-6, cp, np.copysign(1e-6, cp))
    return np.stack([p + (q * sr + r * cr) * tp, q * cr - r * sr, (q * sr + r * cr) / cp], axis=1)
