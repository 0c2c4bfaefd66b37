"""Position control (PX4 mc_pos_control / PositionControl): position -> velocity -> thrust.

Position P -> velocity PID -> acceleration -> body-z direction and collective thrust, with PX4's
hover-thrust scaling, tilt limit, vertical priority and anti-windup; NaN in a setpoint leaves that
axis free. The autopilot runs it at ``pos_loop_rate_hz``.
"""

from __future__ import annotations

import math

from pmpc_offboard.constants import GRAVITY_M_S2
from pmpc_offboard.frames import Quat, Vec3, quat_from_body_z_yaw_f
from sim_bridge.core.autopilot.params import AutopilotParams
from sim_bridge.core.autopilot.scalars import DEG, clamp

__all__ = ["PositionControl"]


class PositionControl:
    """PX4's PositionControl stepped by :meth:`update`; state: velocity integrator, D filter."""

    def __init__(self, params: AutopilotParams) -> None:
        self.configure(params)
        self.reset()

    def configure(self, p: AutopilotParams) -> None:
        """Take the gains and limits of ``p`` (integrators are kept)."""
        self._p = p
        tilt = p.MPC_TILTMAX_AIR * DEG
        self._cos_tilt_max, self._sin_tilt_max, self._tan_tilt_max = (
            math.cos(tilt), math.sin(tilt), math.tan(tilt))

    def reset(self) -> None:
        """Zero the velocity integrator and forget the velocity history of the D term."""
        self._vel_int = [0.0, 0.0, 0.0]
        self._vel_prev: Vec3 | None = None
        self._vel_dot = [0.0, 0.0, 0.0]

    def forget_velocity(self) -> None:
        """Forget the last velocity (the D term restarts), e.g. while the loop does not run."""
        self._vel_prev = None

    def update(
        self,
        s: list[float],
        pos_sp: Vec3,
        vel_sp_ff: Vec3,
        acc_ff: Vec3,
        yaw_sp: float,
        dt: float,
        thrust_max: float,
        vel_xy_max: float = math.inf,
    ) -> tuple[Vec3, Quat, float]:
        """Return (velocity setpoint [m/s], attitude setpoint, collective thrust 0..1).

        ``s`` is the state (NED position, velocity, ...), ``pos_sp`` [m] / ``vel_sp_ff`` [m/s] /
        ``acc_ff`` [m/s²] NED setpoints and feed-forwards (NaN = free axis), ``yaw_sp`` [rad],
        ``dt`` [s] the loop period, ``thrust_max`` the collective limit and ``vel_xy_max``
        [m/s] a horizontal velocity limit below MPC_XY_VEL_MAX. The velocity setpoint is NaN on
        free axes.
        """
        p = self._p
        vx, vy, vz = s[3], s[4], s[5]
        # velocity setpoint
        vsp = [0.0, 0.0, 0.0]
        kp = (p.MPC_XY_P, p.MPC_XY_P, p.MPC_Z_P)
        vel_controlled = [True, True, True]
        for i in range(3):
            ff = vel_sp_ff[i]
            if not math.isnan(pos_sp[i]):
                vsp[i] = (pos_sp[i] - s[i]) * kp[i] + (0.0 if math.isnan(ff) else ff)
            elif not math.isnan(ff):
                vsp[i] = ff
            else:
                vel_controlled[i] = False
        # limit: horizontal norm, vertical up/down
        nxy = math.hypot(vsp[0], vsp[1])
        v_lim = min(p.MPC_XY_VEL_MAX, vel_xy_max)
        if nxy > v_lim:
            vsp[0] *= v_lim / nxy
            vsp[1] *= v_lim / nxy
        vsp[2] = clamp(vsp[2], -p.MPC_Z_VEL_MAX_UP, p.MPC_Z_VEL_MAX_DN)
        # velocity derivative (D term), low-passed
        if self._vel_prev is not None:
            a = dt / (dt + 0.02)
            for i in range(3):
                d = ((vx, vy, vz)[i] - self._vel_prev[i]) / dt
                self._vel_dot[i] += a * (d - self._vel_dot[i])
        self._vel_prev = (vx, vy, vz)
        # acceleration setpoint
        kv = (p.MPC_XY_VEL_P_ACC, p.MPC_XY_VEL_P_ACC, p.MPC_Z_VEL_P_ACC)
        ki = (p.MPC_XY_VEL_I_ACC, p.MPC_XY_VEL_I_ACC, p.MPC_Z_VEL_I_ACC)
        kd = (p.MPC_XY_VEL_D_ACC, p.MPC_XY_VEL_D_ACC, p.MPC_Z_VEL_D_ACC)
        verr = [0.0, 0.0, 0.0]
        acc = [0.0, 0.0, 0.0]
        for i in range(3):
            ff = acc_ff[i]
            ff = 0.0 if math.isnan(ff) else ff
            if vel_controlled[i]:
                verr[i] = vsp[i] - (vx, vy, vz)[i]
                acc[i] = kv[i] * verr[i] + self._vel_int[i] - kd[i] * self._vel_dot[i] + ff
            else:
                self._vel_int[i] = 0.0
                acc[i] = ff
        vel_sp = (vsp[0] if vel_controlled[0] else math.nan,
                  vsp[1] if vel_controlled[1] else math.nan,
                  vsp[2] if vel_controlled[2] else math.nan)
        # acceleration -> thrust vector (PX4 _accelerationControl): direction from the
        # horizontal acceleration and gravity, magnitude from the vertical acceleration
        hover = p.MPC_THR_HOVER
        bz = (-acc[0], -acc[1], GRAVITY_M_S2)
        n = math.sqrt(bz[0] * bz[0] + bz[1] * bz[1] + bz[2] * bz[2])
        bz = (bz[0] / n, bz[1] / n, bz[2] / n)
        if bz[2] < self._cos_tilt_max:  # tilt limit (PX4 limitTilt)
            h = math.hypot(bz[0], bz[1])
            st = self._sin_tilt_max
            bz = (bz[0] / h * st, bz[1] / h * st, self._cos_tilt_max)
        coll = (acc[2] * (hover / GRAVITY_M_S2) - hover) / bz[2]  # NED z: negative = up
        coll = min(coll, -p.MPC_THR_MIN)
        thr = [bz[0] * coll, bz[1] * coll, bz[2] * coll]  # thrust vector, normalised, NED
        # vertical priority, then what is left horizontally (PX4 _velocityControl)
        thr[2] = max(thr[2], -thrust_max)
        thr_z2 = thr[2] * thr[2]
        thr_max2 = thrust_max * thrust_max
        thr_max_xy = math.sqrt(thr_max2 - thr_z2) if thr_max2 > thr_z2 else 0.0
        thr_max_xy = min(thr_max_xy, abs(thr[2]) * self._tan_tilt_max)
        nxy = math.hypot(thr[0], thr[1])
        if nxy > thr_max_xy:
            k_xy = thr_max_xy / nxy
            thr[0] *= k_xy
            thr[1] *= k_xy
        # horizontal anti-windup (PX4 ARW): feed back the acceleration that was not produced
        acc_px = thr[0] * (GRAVITY_M_S2 / hover)
        acc_py = thr[1] * (GRAVITY_M_S2 / hover)
        if acc[0] * acc[0] + acc[1] * acc[1] > acc_px * acc_px + acc_py * acc_py:
            arw = 2.0 / max(kv[0], 1e-6)
            verr[0] -= arw * (acc[0] - acc_px)
            verr[1] -= arw * (acc[1] - acc_py)
        # vertical anti-windup: do not integrate into a saturated collective
        if (thr[2] >= -p.MPC_THR_MIN - 1e-9 and verr[2] >= 0.0) or (
            thr[2] <= -thrust_max + 1e-9 and verr[2] <= 0.0
        ):
            verr[2] = 0.0
        for i in range(3):
            if vel_controlled[i]:
                self._vel_int[i] += verr[i] * ki[i] * dt
        self._vel_int[2] = clamp(self._vel_int[2], -GRAVITY_M_S2, GRAVITY_M_S2)
        # thrust vector -> attitude + collective (PX4 thrustToAttitude)
        mag = math.sqrt(thr[0] * thr[0] + thr[1] * thr[1] + thr[2] * thr[2])
        if mag > 1e-6:
            bz = (-thr[0] / mag, -thr[1] / mag, -thr[2] / mag)
        return vel_sp, quat_from_body_z_yaw_f(bz, yaw_sp), mag
