"""Flight tasks (PX4 FlightTaskManager and the navigator's RTL): each mode's position setpoints.

Hold (POSCTL, AUTO.LOITER, a stale OFFBOARD), take-off climb, landing descent, return to
launch, the navigator's mission setpoint and offboard position setpoints become one
:class:`TrajectorySetpoint` for the position controller, at the position-loop rate.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Final

from pmpc_offboard.frames import Vec3
from pmpc_offboard.mavlink_enums import MavLandedState
from sim_bridge.core.autopilot.land_detector import LandDetector
from sim_bridge.core.autopilot.modes import FlightMode
from sim_bridge.core.autopilot.navigator_hooks import NavSetpoint, SetpointKind
from sim_bridge.core.autopilot.offboard import OffboardKind, OffboardSetpoints
from sim_bridge.core.autopilot.params import AutopilotParams

__all__ = ["FlightTasks", "TrajectorySetpoint"]

_LOG = logging.getLogger(__name__)

#: [m/s²] deceleration of the take-off climb profile before the take-off height.
_TKO_DECEL_M_S2: Final = 1.0
#: [m/s²] braking deceleration assumed when a hold starts (where the vehicle will stop).
_BRAKE_M_S2: Final = 2.0


@dataclass(frozen=True)
class TrajectorySetpoint:
    """What the position controller tracks this step (NED, SI; NaN = axis free)."""

    pos_ned_m: Vec3
    vel_ned_m_s: Vec3
    acc_ned_m_s2: Vec3
    yaw_rad: float
    yaw_rate_rad_s: float
    #: [0..1] collective limit (lowered while a landing spools down)
    thrust_max: float
    #: [m/s] horizontal velocity limit (a mission's cruise speed)
    vel_xy_max_m_s: float = math.inf
    #: the take-off height was reached this step (the commander switches to AUTO.LOITER)
    takeoff_done: bool = False


class FlightTasks:
    """The state of the flight tasks (hold point, climb ramp, RTL phase, landing spool-down)."""

    def __init__(self, land: LandDetector) -> None:
        self._land = land
        self.reset()

    def reset(self) -> None:
        """Forget every task's progress."""
        #: [m] NED point and [rad] heading of a hold (also where a landing descends).
        self.hold_pos: Vec3 = (0.0, 0.0, 0.0)
        self.hold_yaw = 0.0
        #: [m] NED take-off target of AUTO.TAKEOFF (None: no take-off under way).
        self.takeoff_target: Vec3 | None = None
        #: [m] NED z of the climb's moving setpoint.
        self.z_sp_ramp = 0.0
        #: RTL phase: 0 climb, 1 return, 2 land.
        self.rtl_phase = 0
        self.rtl_sp: Vec3 = (0.0, 0.0, 0.0)
        self.rtl_z = 0.0
        #: [0..1] thrust limit scale that ramps down on ground contact.
        self.land_thrust_scale = 1.0
        #: the navigator's setpoint in AUTO.MISSION (None outside it).
        self.nav_sp: NavSetpoint | None = None

    def nav_kind(self, kind: SetpointKind) -> bool:
        """Return True if the navigator's setpoint is of ``kind``."""
        return self.nav_sp is not None and self.nav_sp.kind is kind

    # ------------------------------------------------------------------ task starts
    def braking_point(self, s: list[float]) -> Vec3:
        """Return [m] where the vehicle in state ``s`` stops (PX4 brakes to a halt)."""
        vx, vy, vz = s[3], s[4], s[5]
        if not self._land.in_air:
            return (s[0], s[1], s[2])
        a_brake = _BRAKE_M_S2
        return (s[0] + vx * abs(vx) / (2 * a_brake), s[1] + vy * abs(vy) / (2 * a_brake),
                s[2] + vz * abs(vz) / (2 * a_brake))

    def hold_here(self, s: list[float] | None) -> None:
        """Hold where the vehicle will stop, with its heading (nothing known: keep the hold)."""
        if s is not None:
            self.hold_pos = self.braking_point(s)
            self.hold_yaw = s[8]

    def start_takeoff(self, s: list[float], home: Vec3, alt_m: float) -> None:
        """Start a climb to ``alt_m`` [m] above ``home`` from state ``s``."""
        target_z = home[2] - alt_m
        self.takeoff_target = (s[0], s[1], min(target_z, s[2]) if self._land.in_air else target_z)
        self.z_sp_ramp = s[2]
        self.hold_yaw = s[8]

    def start_land(self, s: list[float] | None) -> None:
        """Start a landing where the vehicle will stop."""
        self.hold_here(s)
        self._land.reset_ground_contact()
        self.land_thrust_scale = 1.0

    def start_rtl(self, s: list[float], home: Vec3, p: AutopilotParams) -> None:
        """Start a return: climb to RTL_RETURN_ALT above ``home`` (if lower), fly home, land."""
        self.rtl_phase = 0
        climb_z = min(s[2], home[2] - p.RTL_RETURN_ALT)
        self.rtl_sp = (s[0], s[1], s[2])
        self.rtl_z = climb_z
        self.hold_yaw = s[8]

    # ------------------------------------------------------------------ the step
    def update(
        self,
        t: float,
        s: list[float],
        dt: float,
        mode: FlightMode,
        p: AutopilotParams,
        offboard: OffboardSetpoints,
        armed: bool,
        home: Vec3 | None,
    ) -> TrajectorySetpoint:
        """Return the setpoint of ``mode``'s task at ``t`` [s] for state ``s``, ``dt`` [s] on."""
        nan = math.nan
        yaw_rate_ff = 0.0
        thrust_limit = p.MPC_THR_MAX
        vel_xy_max = math.inf
        done = False
        if mode is FlightMode.OFFBOARD and offboard.kind is OffboardKind.POSITION:
            tgt_p = offboard.position
            assert tgt_p is not None
            pos_sp = tgt_p.pos_ned_m if tgt_p.pos_ned_m is not None else (nan, nan, nan)
            vel_sp = tgt_p.vel_ned_m_s if tgt_p.vel_ned_m_s is not None else (
                (0.0, 0.0, 0.0) if tgt_p.acc_ned_m_s2 is None or tgt_p.pos_ned_m is not None
                else (nan, nan, nan))
            acc_sp = tgt_p.acc_ned_m_s2 if tgt_p.acc_ned_m_s2 is not None else (0.0, 0.0, 0.0)
            if tgt_p.yaw_rad is None and tgt_p.yaw_rate_rad_s is not None:
                offboard.yaw_rad = offboard.yaw_rad + tgt_p.yaw_rate_rad_s * dt
                yaw_rate_ff = tgt_p.yaw_rate_rad_s
            yaw_sp = offboard.yaw_rad
        elif mode is FlightMode.OFFBOARD:
            # OFFBOARD selected but the setpoint of the kind in use vanished: hold
            pos_sp, vel_sp, acc_sp, yaw_sp = self.hold_pos, (0.0, 0.0, 0.0), (0.0,) * 3, \
                self.hold_yaw
        elif mode is FlightMode.AUTO_TAKEOFF and self.takeoff_target is not None:
            tx, ty, tz = self.takeoff_target
            pos_sp, vel_sp = self.climb(s, tx, ty, tz, dt, p)
            acc_sp = (0.0, 0.0, 0.0)
            yaw_sp = self.hold_yaw
            if abs(s[2] - tz) < 0.1 and abs(s[5]) < 0.3:
                self.hold_pos = (tx, ty, tz)
                self.takeoff_target = None
                done = True
        elif mode is FlightMode.AUTO_LAND or (mode is FlightMode.AUTO_RTL and self.rtl_phase == 2):
            hx, hy, _ = self.hold_pos
            pos_sp, vel_sp, thrust_limit = self.descend(t, hx, hy, dt, p, armed)
            acc_sp = (0.0, 0.0, 0.0)
            yaw_sp = self.hold_yaw
        elif mode is FlightMode.AUTO_MISSION:
            pos_sp, vel_sp, yaw_sp, thrust_limit = self.mission(t, s, dt, p, armed)
            acc_sp = (0.0, 0.0, 0.0)
            if self.nav_sp is not None:
                vel_xy_max = self.nav_sp.speed_xy_m_s
        elif mode is FlightMode.AUTO_RTL:
            assert home is not None
            pos_sp, vel_sp, yaw_sp = self.rtl(t, s, dt, p, home)
            acc_sp = (0.0, 0.0, 0.0)
        else:  # POSCTL, AUTO_LOITER
            pos_sp, vel_sp, acc_sp, yaw_sp = self.hold_pos, (0.0, 0.0, 0.0), (0.0,) * 3, \
                self.hold_yaw
        return TrajectorySetpoint(pos_sp, vel_sp, acc_sp, yaw_sp, yaw_rate_ff, thrust_limit,
                                  vel_xy_max, done)

    def climb(
        self, s: list[float], tx: float, ty: float, tz: float, dt: float, p: AutopilotParams
    ) -> tuple[Vec3, Vec3]:
        """Return the take-off climb's (pos_sp, vel_sp) towards height ``tz`` (NED z, m).

        The z setpoint climbs at MPC_TKO_SPEED and slows down before the target (at
        _TKO_DECEL_M_S2), so the vehicle does not overshoot the take-off height.
        """
        remaining = max(0.0, min(self.z_sp_ramp, s[2] + 0.5) - tz)
        v_ramp = min(p.MPC_TKO_SPEED, math.sqrt(2.0 * _TKO_DECEL_M_S2 * remaining))
        self.z_sp_ramp = max(tz, tz + remaining - v_ramp * dt)
        return (tx, ty, self.z_sp_ramp), (0.0, 0.0, -v_ramp)

    def descend(
        self, t: float, x: float, y: float, dt: float, p: AutopilotParams, armed: bool
    ) -> tuple[Vec3, Vec3, float]:
        """Return the landing descent's (pos_sp, vel_sp, thrust limit) above (x, y) [m]."""
        since = self._land.ground_contact_since
        if since is not None and t - since > 0.2:
            # on the ground: ramp the thrust down so the land detector can trigger
            self.land_thrust_scale = max(0.0, self.land_thrust_scale - dt / 1.0)
        elif since is None:
            self.land_thrust_scale = 1.0
        thrust_limit = max(p.MPC_THR_MIN * self.land_thrust_scale,
                           p.MPC_THR_MAX * self.land_thrust_scale)
        if armed and self._land.in_air:
            self._land.landed_state = MavLandedState.LANDING
        return (x, y, math.nan), (0.0, 0.0, p.MPC_LAND_SPEED), thrust_limit

    def rtl(
        self, t: float, s: list[float], dt: float, p: AutopilotParams, home: Vec3
    ) -> tuple[Vec3, Vec3, float]:
        """Return the return-to-launch's (pos_sp, vel_sp, yaw_sp): climb, then return."""
        x, y, z = self.rtl_sp
        if self.rtl_phase == 0:  # climb
            z = max(self.rtl_z, z - p.MPC_Z_VEL_MAX_UP * dt)
            self.rtl_sp = (x, y, z)
            if abs(s[2] - self.rtl_z) < 0.2:
                self.rtl_phase = 1
            return (x, y, z), (0.0, 0.0, -p.MPC_Z_VEL_MAX_UP if z > self.rtl_z else 0.0), \
                self.hold_yaw
        if self.rtl_phase == 1:  # return at cruise speed
            dx, dy = home[0] - x, home[1] - y
            d = math.hypot(dx, dy)
            step = p.MPC_XY_CRUISE * dt
            v: Vec3
            if d > step:
                x, y = x + dx / d * step, y + dy / d * step
                v = (dx / d * p.MPC_XY_CRUISE, dy / d * p.MPC_XY_CRUISE, 0.0)
            else:
                x, y, v = home[0], home[1], (0.0, 0.0, 0.0)
            self.rtl_sp = (x, y, self.rtl_z)
            if math.hypot(s[0] - home[0], s[1] - home[1]) < p.NAV_ACC_RAD and d <= step and \
                    math.hypot(s[3], s[4]) < 0.3:
                self.rtl_phase = 2
                self.hold_pos = (home[0], home[1], s[2])
                self._land.reset_ground_contact()
                self.land_thrust_scale = 1.0
                _LOG.info("RTL: home reached at t=%.3f s, landing", t)
            return (x, y, self.rtl_z), v, self.hold_yaw
        return self.hold_pos, (0.0, 0.0, p.MPC_LAND_SPEED), self.hold_yaw

    def mission(
        self, t: float, s: list[float], dt: float, p: AutopilotParams, armed: bool
    ) -> tuple[Vec3, Vec3, float, float]:
        """Return (pos_sp, vel_sp, yaw_sp, thrust limit) of the navigator's setpoint."""
        sp = self.nav_sp
        if sp is None or sp.kind is SetpointKind.IDLE:
            return self.hold_pos, (0.0, 0.0, 0.0), self.hold_yaw, p.MPC_THR_MAX
        if sp.kind is SetpointKind.TAKEOFF:
            pos, vel = self.climb(s, sp.pos_ned_m[0], sp.pos_ned_m[1], sp.pos_ned_m[2], dt, p)
            return pos, vel, sp.yaw_rad, p.MPC_THR_MAX
        if sp.kind is SetpointKind.LAND:
            pos, vel, limit = self.descend(t, sp.pos_ned_m[0], sp.pos_ned_m[1], dt, p, armed)
            return pos, vel, sp.yaw_rad, limit
        self.hold_pos, self.hold_yaw = sp.pos_ned_m, sp.yaw_rad
        return sp.pos_ned_m, sp.vel_ned_m_s, sp.yaw_rad, p.MPC_THR_MAX
