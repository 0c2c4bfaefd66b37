"""The flight plan: the reference the Parallel MPC tracks, switched between segments in flight.

:class:`FlightPlan` implements the ``references.Reference`` protocol (``sample(t_s)``,
``target_states(times)``) over *vehicle* time, so ``ParallelMPC`` is built once with it and the
supervisor only switches segments: hold a point, a straight approach at constant speed to the
trajectory's start, then the trajectory itself with ``t_traj = t_vehicle − t0``. Every position
it hands out is clamped into the geofence (shrunk by a margin), so no reference crosses the fence.
A segment is an immutable object replaced in one assignment, so a step running in another thread
sees either the old or the new segment, never a mix.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pmpc_offboard.algorithm.layout import EULER, NX, POS, VEL, YAW
from pmpc_offboard.frames import wrap_angle
from pmpc_offboard.service.safety import SafetyLimits, clamp_to_geofence

FloatArray = NDArray[np.float64]


class Trajectory(Protocol):
    """What the plan needs of ``references.Reference``."""

    def sample(self, t_s: float) -> Any:
        """Return a ReferenceSample at trajectory time ``t_s``."""
        ...

    def target_states(self, t_s: ArrayLike) -> FloatArray:
        """Return (N, 12) target states at trajectory times ``t_s``."""
        ...


@dataclass(frozen=True)
class Hold:
    """Hold a point (m, NED) at a yaw (rad)."""

    pos_ned_m: tuple[float, float, float]
    yaw_rad: float


@dataclass(frozen=True)
class Approach:
    """Straight line at constant speed from ``start`` to ``end`` beginning at ``t_start_s``."""

    t_start_s: float
    start_ned_m: tuple[float, float, float]
    end_ned_m: tuple[float, float, float]
    duration_s: float
    yaw_start_rad: float
    yaw_end_rad: float


@dataclass(frozen=True)
class Track:
    """The trajectory with ``t_traj = t_vehicle − t0_s``."""

    t0_s: float


Segment = Hold | Approach | Track


def _make_sample(
    pos: FloatArray, vel: FloatArray, acc: FloatArray, yaw: float, yaw_rate: float
) -> Any:
    from pmpc_offboard.algorithm.references import ReferenceSample

    return ReferenceSample(
        pos_ned_m=pos, vel_ned_m_s=vel, acc_ned_m_s2=acc, yaw_rad=yaw, yaw_rate_rad_s=yaw_rate
    )


class FlightPlan:
    """A Reference over vehicle time: Hold, Approach or Track, clamped into the geofence."""

    def __init__(self, trajectory: Trajectory, limits: SafetyLimits, margin_m: float = 0.5) -> None:
        self.trajectory = trajectory
        self.limits = limits
        self.margin_m = margin_m
        self._segment: Segment = Hold((0.0, 0.0, 0.0), 0.0)

    @property
    def segment(self) -> Segment:
        """Return the current segment."""
        return self._segment

    def set_segment(self, segment: Segment) -> None:
        """Adopt a segment decided elsewhere (the controller process mirrors the daemon's plan)."""
        self._segment = segment

    def hold(self, pos_ned_m: ArrayLike, yaw_rad: float) -> None:
        """Switch to holding ``pos_ned_m`` (clamped into the fence) at ``yaw_rad``."""
        p = clamp_to_geofence(pos_ned_m, self.limits, self.margin_m)
        self._segment = Hold((float(p[0]), float(p[1]), float(p[2])), float(yaw_rad))

    def approach(
        self, t_s: float, from_ned_m: ArrayLike, yaw_rad: float, speed_m_s: float
    ) -> float:
        """Switch to a straight approach to the trajectory's start; return its duration in s."""
        start = clamp_to_geofence(from_ned_m, self.limits, self.margin_m)
        s0 = self.trajectory.sample(0.0)
        end = clamp_to_geofence(np.asarray(s0.pos_ned_m, float), self.limits, self.margin_m)
        dist = float(np.linalg.norm(end - start))
        duration = max(dist / speed_m_s, 1e-3)
        self._segment = Approach(
            t_s,
            (float(start[0]), float(start[1]), float(start[2])),
            (float(end[0]), float(end[1]), float(end[2])),
            duration,
            float(yaw_rad),
            float(s0.yaw_rad),
        )
        return duration

    def track(self, t0_s: float) -> None:
        """Switch to the trajectory, with trajectory time ``t_vehicle − t0_s``."""
        self._segment = Track(float(t0_s))

    def trajectory_time_s(self, t_s: float) -> float | None:
        """Return the trajectory time at vehicle time ``t_s`` while tracking, else None."""
        seg = self._segment
        return t_s - seg.t0_s if isinstance(seg, Track) else None

    def target_states(self, t_s: ArrayLike) -> FloatArray:
        """Return (N, 12) target states at vehicle times ``t_s`` (positions inside the fence)."""
        times = np.atleast_1d(np.asarray(t_s, dtype=float))
        seg = self._segment
        out = np.zeros((times.size, NX))
        if isinstance(seg, Track):
            out = np.array(self.trajectory.target_states(times - seg.t0_s), dtype=float)
        elif isinstance(seg, Hold):
            out[:, POS] = seg.pos_ned_m
            out[:, YAW] = seg.yaw_rad
        else:
            out = self._approach_states(seg, times)
        out[:, POS] = clamp_to_geofence(out[:, POS], self.limits, self.margin_m)
        return out

    @staticmethod
    def _approach_states(seg: Approach, times: FloatArray) -> FloatArray:
        out = np.zeros((times.size, NX))
        a = np.clip((times - seg.t_start_s) / seg.duration_s, 0.0, 1.0)
        p0, p1 = np.asarray(seg.start_ned_m), np.asarray(seg.end_ned_m)
        out[:, POS] = p0 + a[:, None] * (p1 - p0)
        moving = (times >= seg.t_start_s) & (times < seg.t_start_s + seg.duration_s)
        out[moving, VEL.start : VEL.stop] = (p1 - p0) / seg.duration_s
        dyaw = float(wrap_angle(seg.yaw_end_rad - seg.yaw_start_rad))
        out[:, EULER.start + 2] = wrap_angle(seg.yaw_start_rad + a * dyaw)
        return out

    def sample(self, t_s: float) -> Any:
        """Return a ReferenceSample at vehicle time ``t_s`` (position inside the fence)."""
        seg = self._segment
        if isinstance(seg, Track):
            s = self.trajectory.sample(t_s - seg.t0_s)
            pos = clamp_to_geofence(np.asarray(s.pos_ned_m, float), self.limits, self.margin_m)
            return _make_sample(
                pos,
                np.asarray(s.vel_ned_m_s, float),
                np.asarray(s.acc_ned_m_s2, float),
                float(s.yaw_rad),
                float(getattr(s, "yaw_rate_rad_s", 0.0)),
            )
        x = self.target_states([t_s])[0]
        zero = np.zeros(3)
        return _make_sample(x[POS].copy(), x[VEL].copy(), zero, float(x[YAW]), 0.0)

    def ref_position(self, t_s: float) -> FloatArray:
        """Return the reference position in m, NED, at vehicle time ``t_s``."""
        return np.asarray(self.target_states([t_s])[0, POS])

