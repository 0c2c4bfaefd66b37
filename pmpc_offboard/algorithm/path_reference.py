"""A path of waypoints as a smooth, time-parametrised reference within the MPC's limits.

The path (NED points, each with a hold time, the leg's speed cap and an optional heading) is flown
stop-and-go, as a multicopter flies a mission whose waypoints it must reach: at each point the
velocity and acceleration are zero. Per leg:

1. **turn** in place to the point's heading when it has one (otherwise the heading is kept: with
   the paper's yaw-rate bound a turn to each leg's bearing, as PX4 flies, would cost about 10 s a
   corner): a rest-to-rest quintic in yaw whose peak rate (1.875 Δψ/T) is ``yaw_rate_max_rad_s``;
2. **move** along the straight line with a smooth trapezoid in speed: the acceleration rises and
   falls as ``a sin²(π t/T_a)`` (continuous acceleration, bounded jerk a π/T_a), the cruise speed
   v held, then the mirror image; v is the leg's cap limited so every NED component stays within
   ``velocity_max_ned_m_s`` (the MPC's soft velocity bounds of eq. 24), a is ``acc_max_m_s2``
   lowered until the jerk is within ``jerk_max_m_s3`` (the attitude must follow the thrust
   direction within the Euler-rate bounds of eq. 25); a leg too short to reach v cruises slower;
3. **hold** at the point for its hold time.

Roll and pitch follow from the acceleration by the flatness map of ``references``. After the last
point the reference holds it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from pmpc_offboard.algorithm.references import AnalyticTrajectory
from pmpc_offboard.constants import GRAVITY_M_S2
from pmpc_offboard.errors import ConfigError

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class PathPoint:
    """A point to fly to: position [m NED], hold [s], leg speed cap [m/s], heading [rad]."""

    pos_ned_m: tuple[float, float, float]
    hold_s: float = 0.0
    speed_m_s: float = math.inf
    yaw_rad: float | None = None
    #: what it came from, for messages (``mission.items[3]``)
    origin: str = ""


@dataclass(frozen=True)
class PathLimits:
    """What the path may ask of the vehicle (SI units)."""

    velocity_max_ned_m_s: tuple[float, float, float] = (1.0, 1.0, 1.0)
    acc_max_m_s2: float = 1.0
    jerk_max_m_s3: float = 1.5
    yaw_rate_max_rad_s: float = 0.15

    def __post_init__(self) -> None:
        vals = [*self.velocity_max_ned_m_s, self.acc_max_m_s2, self.jerk_max_m_s3,
                self.yaw_rate_max_rad_s]
        if len(self.velocity_max_ned_m_s) != 3 or not all(
                math.isfinite(v) and v > 0.0 for v in vals):
            raise ConfigError(f"PathLimits: every limit must be finite and > 0, got {vals}")


def path_limits(velocity_min_m_s: Sequence[float], velocity_max_m_s: Sequence[float],
                euler_rate_max_rad_s: Sequence[float], tilt_max_rad: float,
                margin: float = 0.8) -> PathLimits:
    """Return limits inside the MPC's bounds, ``margin`` (0..1] of each.

    Velocity: the smaller of |min| and max per NED axis (eq. 24). Acceleration: what a tilt of
    ``tilt_max_rad`` gives, g tan(tilt). Jerk: g times the roll/pitch rate bound (eq. 25), the
    rate at which the thrust direction may turn. Heading rate: the yaw-rate bound.
    """
    if not 0.0 < margin <= 1.0:
        raise ConfigError(f"margin must be in (0, 1], got {margin}")
    v = tuple(margin * min(abs(lo), hi) for lo, hi in zip(velocity_min_m_s, velocity_max_m_s,
                                                          strict=True))
    return PathLimits(
        (v[0], v[1], v[2]),
        margin * GRAVITY_M_S2 * math.tan(tilt_max_rad),
        margin * GRAVITY_M_S2 * min(abs(r) for r in euler_rate_max_rad_s[:2]),
        margin * abs(euler_rate_max_rad_s[2]),
    )


@dataclass(frozen=True)
class _Segment:
    t0: float
    duration: float
    kind: str  # "turn" | "move" | "hold"
    p0: tuple[float, float, float]
    p1: tuple[float, float, float]
    yaw0: float
    yaw1: float
    v: float = 0.0
    a: float = 0.0
    t_ramp: float = 0.0


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def _ramp(t: FloatArray, a: float, tr: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Return s, v, acc of the sin² acceleration ramp from rest over [0, tr]."""
    w = 2.0 * math.pi / tr
    s = a * (t * t / 4.0 + (np.cos(w * t) - 1.0) / (2.0 * w * w))
    v = a * (t / 2.0 - np.sin(w * t) / (2.0 * w))
    acc = a * np.sin(math.pi * t / tr) ** 2
    return s, v, acc


@dataclass(frozen=True)
class PathReference(AnalyticTrajectory):
    """The path of ``points`` from ``start_ned_m`` (module docstring); ``end_t_s`` its length."""

    points: tuple[PathPoint, ...] = ()
    start_ned_m: tuple[float, float, float] = (0.0, 0.0, -1.0)
    start_yaw_rad: float = 0.0
    limits: PathLimits = field(default_factory=PathLimits)
    _segments: tuple[_Segment, ...] = field(default=(), init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not self.points:
            raise ConfigError("PathReference.points: a path needs at least one point")
        for p in self.points:
            if len(p.pos_ned_m) != 3 or not all(math.isfinite(c) for c in p.pos_ned_m):
                raise ConfigError(f"{p.origin or 'path point'}: position {p.pos_ned_m} is not "
                                  f"finite")
            if not (math.isfinite(p.hold_s) and p.hold_s >= 0.0) or not p.speed_m_s > 0.0:
                raise ConfigError(f"{p.origin or 'path point'}: hold {p.hold_s} s / speed "
                                  f"{p.speed_m_s} m/s out of range")
        object.__setattr__(self, "_segments", tuple(self._plan()))

    # ------------------------------------------------------------------ planning
    def _plan(self) -> list[_Segment]:
        lim = self.limits
        segs: list[_Segment] = []
        t = 0.0
        sx, sy, sz = self.start_ned_m
        pos = (float(sx), float(sy), float(sz))
        yaw = float(self.start_yaw_rad)
        for pt in self.points:
            target = (float(pt.pos_ned_m[0]), float(pt.pos_ned_m[1]), float(pt.pos_ned_m[2]))
            d = np.subtract(target, pos)
            length = float(np.linalg.norm(d))
            want = pt.yaw_rad if pt.yaw_rad is not None else yaw
            dyaw = _wrap(want - yaw)
            if abs(dyaw) > 1e-6:
                dur = 1.875 * abs(dyaw) / lim.yaw_rate_max_rad_s
                segs.append(_Segment(t, dur, "turn", pos, pos, yaw, yaw + dyaw))
                t += dur
                yaw = _wrap(yaw + dyaw)
            if length > 1e-6:
                u = d / length
                v = pt.speed_m_s
                for i in range(3):
                    if abs(u[i]) > 1e-9:
                        v = min(v, lim.velocity_max_ned_m_s[i] / abs(u[i]))
                a = lim.acc_max_m_s2
                for _ in range(4):  # speed, acceleration and jerk limits together
                    a = min(lim.acc_max_m_s2, math.sqrt(2.0 * v * lim.jerk_max_m_s3 / math.pi))
                    v = min(v, math.sqrt(length * a / 2.0))
                t_ramp = 2.0 * v / a
                t_cruise = (length - v * t_ramp) / v
                dur = 2.0 * t_ramp + max(0.0, t_cruise)
                segs.append(_Segment(t, dur, "move", pos, target, yaw, yaw, v, a, t_ramp))
                t += dur
            pos = target
            if pt.hold_s > 0.0:
                segs.append(_Segment(t, pt.hold_s, "hold", pos, pos, yaw, yaw))
                t += pt.hold_s
        if not segs:
            segs.append(_Segment(0.0, 0.0, "hold", pos, pos, yaw, yaw))
        return segs

    @property
    def end_t_s(self) -> float:
        """Return [s] the path's duration (it holds its last point after it)."""
        last = self._segments[-1]
        return last.t0 + last.duration

    # ------------------------------------------------------------------ evaluation
    def _locate(self, t: FloatArray) -> tuple[NDArray[np.intp], FloatArray]:
        segs = self._segments
        starts = np.array([s.t0 for s in segs])
        k = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(segs) - 1)
        durations = np.array([s.duration for s in segs])
        tau = np.clip(t - starts[k], 0.0, durations[k])
        return k, tau

    def _pva(self, t: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        segs = self._segments
        k, tau = self._locate(t)
        n = t.shape[0]
        p, v, a = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3))
        for idx in np.unique(k):
            m = k == idx
            seg = segs[int(idx)]
            p0, p1 = np.asarray(seg.p0), np.asarray(seg.p1)
            if seg.kind != "move":
                p[m] = p1 if seg.kind == "hold" else p0
                continue
            length = float(np.linalg.norm(p1 - p0))
            u = (p1 - p0) / length
            s, sv, sa = self._move_profile(tau[m], seg, length)
            p[m] = p0 + s[:, None] * u
            v[m] = sv[:, None] * u
            a[m] = sa[:, None] * u
        after = t >= self.end_t_s
        if np.any(after):
            p[after] = np.asarray(segs[-1].p1)
            v[after] = 0.0
            a[after] = 0.0
        return p, v, a

    @staticmethod
    def _move_profile(tau: FloatArray, seg: _Segment, length: float
                      ) -> tuple[FloatArray, FloatArray, FloatArray]:
        tr, vmax, amax = seg.t_ramp, seg.v, seg.a
        t_dec = seg.duration - tr
        s = np.empty_like(tau)
        v = np.empty_like(tau)
        acc = np.empty_like(tau)
        up = tau < tr
        s[up], v[up], acc[up] = _ramp(tau[up], amax, tr)
        cruise = (tau >= tr) & (tau < t_dec)
        d_ramp = vmax * tr / 2.0
        s[cruise] = d_ramp + vmax * (tau[cruise] - tr)
        v[cruise] = vmax
        acc[cruise] = 0.0
        down = tau >= t_dec
        r = seg.duration - tau[down]
        sr, vr, ar = _ramp(r, amax, tr)
        s[down] = length - sr
        v[down] = vr
        acc[down] = -ar
        return s, v, acc

    def _yaw(self, t: FloatArray, v: FloatArray, a: FloatArray) -> tuple[FloatArray, FloatArray]:
        segs = self._segments
        k, tau = self._locate(t)
        yaw = np.empty_like(t)
        rate = np.zeros_like(t)
        for idx in np.unique(k):
            m = k == idx
            seg = segs[int(idx)]
            if seg.kind != "turn" or seg.duration <= 0.0:
                yaw[m] = seg.yaw1
                continue
            x = np.clip(tau[m] / seg.duration, 0.0, 1.0)
            x2 = x * x
            s = x2 * x * (10.0 - 15.0 * x + 6.0 * x2)
            ds = 30.0 * x2 * (1.0 - 2.0 * x + x2) / seg.duration
            yaw[m] = seg.yaw0 + s * (seg.yaw1 - seg.yaw0)
            rate[m] = ds * (seg.yaw1 - seg.yaw0)
        after = t >= self.end_t_s
        yaw[after] = segs[-1].yaw1
        rate[after] = 0.0
        return np.asarray((yaw + math.pi) % (2.0 * math.pi) - math.pi), rate


__all__ = ["PathLimits", "PathPoint", "PathReference", "path_limits"]
