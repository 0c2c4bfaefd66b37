"""State assembly: the latest position, velocity, attitude and rates -> the algorithm's state S.

The link adapter feeds typed samples (vehicle time from the telemetry's ``time_boot_ms`` /
``time_usec``, wall receive time from a monotonic clock); :class:`StateAssembler` keeps the
newest of each, drops non-finite and out-of-order samples (counted by reason) and assembles the
12-vector S of eq. (1) (``layout``: NED position and velocity, ZYX Euler angles, Euler-angle
*rates* from the FRD body rates) with the age of each part.
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from pmpc_offboard.algorithm.layout import EULER, EULER_RATES, NX, POS, VEL
from pmpc_offboard.frames import euler_from_quat, euler_rates_from_body_rates

FloatArray = NDArray[np.float64]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PositionSample:
    """LOCAL_POSITION_NED (or ODOMETRY) as received."""

    #: [s] vehicle time (time_boot_ms / 1000).
    t_s: float
    #: [m] NED position relative to the local origin.
    pos_ned_m: FloatArray
    #: [m/s] NED velocity.
    vel_ned_m_s: FloatArray
    #: [s] monotonic wall time of reception.
    rx_s: float


@dataclass(frozen=True)
class AttitudeSample:
    """ATTITUDE / ATTITUDE_QUATERNION as received."""

    #: [s] vehicle time.
    t_s: float
    #: [rad] ZYX Euler angles [roll, pitch, yaw] (from the quaternion if one was sent).
    euler_rad: FloatArray
    #: [rad/s] FRD body rates [p, q, r].
    rates_frd_rad_s: FloatArray
    #: [s] monotonic wall time of reception.
    rx_s: float

    @classmethod
    def from_quaternion(
        cls, t_s: float, q_wxyz: FloatArray, rates_frd_rad_s: FloatArray, rx_s: float
    ) -> AttitudeSample:
        """Return a sample from a quaternion [w, x, y, z] (FRD -> NED)."""
        return cls(t_s, euler_from_quat(q_wxyz), np.asarray(rates_frd_rad_s, float), rx_s)


@dataclass(frozen=True)
class AssembledState:
    """The algorithm's state S with provenance."""

    #: S (12) in ``layout`` order.
    x: FloatArray
    #: [s] vehicle time of the state: the older of the position and attitude samples.
    t_s: float
    #: [s] vehicle time of the newest part (what crosses the tick boundary).
    t_newest_s: float
    #: [s] vehicle-time age of the position part relative to the newest sample.
    pos_age_s: float
    #: [s] vehicle-time age of the attitude part relative to the newest sample.
    att_age_s: float
    #: [s] monotonic wall time at which the newer part was received (latency origin).
    rx_s: float


class StateAssembler:
    """Keep the newest telemetry samples and assemble S from them (no I/O, no clock)."""

    def __init__(self) -> None:
        self._pos: PositionSample | None = None
        self._att: AttitudeSample | None = None
        #: dropped samples by reason (``non_finite``, ``out_of_order``).
        self.dropped: Counter[str] = Counter()
        #: accepted samples by kind.
        self.accepted: Counter[str] = Counter()

    @property
    def position(self) -> PositionSample | None:
        """Return the newest accepted position sample."""
        return self._pos

    @property
    def attitude(self) -> AttitudeSample | None:
        """Return the newest accepted attitude sample."""
        return self._att

    @property
    def last_rx_s(self) -> float:
        """Return the wall receive time of the newest sample of either kind (−inf if none)."""
        times = [s.rx_s for s in (self._pos, self._att) if s is not None]
        return max(times) if times else -math.inf

    @property
    def vehicle_time_s(self) -> float:
        """Return the newest vehicle time seen (−inf if none)."""
        times = [s.t_s for s in (self._pos, self._att) if s is not None]
        return max(times) if times else -math.inf

    def _check(self, kind: str, t_s: float, arrays: tuple[FloatArray, ...], prev: float) -> bool:
        if not math.isfinite(t_s) or not all(np.all(np.isfinite(a)) for a in arrays):
            self.dropped["non_finite"] += 1
            return False
        if t_s < prev:
            self.dropped["out_of_order"] += 1
            return False
        self.accepted[kind] += 1
        return True

    def on_position(self, s: PositionSample) -> bool:
        """Accept a position sample; return False (and count) if it is dropped."""
        prev = self._pos.t_s if self._pos is not None else -math.inf
        if not self._check("position", s.t_s, (s.pos_ned_m, s.vel_ned_m_s), prev):
            return False
        self._pos = s
        return True

    def on_attitude(self, s: AttitudeSample) -> bool:
        """Accept an attitude sample; return False (and count) if it is dropped."""
        prev = self._att.t_s if self._att is not None else -math.inf
        if not self._check("attitude", s.t_s, (s.euler_rad, s.rates_frd_rad_s), prev):
            return False
        self._att = s
        return True

    def assemble(self) -> AssembledState | None:
        """Return S from the newest samples, or None until both kinds have arrived."""
        p, a = self._pos, self._att
        if p is None or a is None:
            return None
        x = np.zeros(NX)
        x[POS] = p.pos_ned_m
        x[VEL] = p.vel_ned_m_s
        x[EULER] = a.euler_rad
        x[EULER_RATES] = euler_rates_from_body_rates(a.euler_rad, a.rates_frd_rad_s)
        newest = max(p.t_s, a.t_s)
        return AssembledState(
            x=x,
            t_s=min(p.t_s, a.t_s),
            t_newest_s=newest,
            pos_age_s=newest - p.t_s,
            att_age_s=newest - a.t_s,
            rx_s=max(p.rx_s, a.rx_s),
        )
