"""Attitude control (PX4 mc_att_control / AttitudeControl): quaternion error -> body rates."""

from __future__ import annotations

import math

from pmpc_offboard.frames import (
    Quat,
    Vec3,
    body_z_in_world_f,
    quat_between_f,
    quat_conj_f,
    quat_mul_f,
    world_z_in_body_f,
)
from sim_bridge.core.autopilot.params import AutopilotParams
from sim_bridge.core.autopilot.scalars import DEG, clamp

__all__ = ["AttitudeControl"]


class AttitudeControl:
    """P control on the attitude error with reduced yaw priority; no state but its gains."""

    def __init__(self, params: AutopilotParams) -> None:
        self.configure(params)

    def configure(self, p: AutopilotParams) -> None:
        """Take the gains and rate limits of ``p``."""
        rp = 0.5 * (p.MC_ROLL_P + p.MC_PITCH_P)
        self._gain = (p.MC_ROLL_P, p.MC_PITCH_P, rp)
        self._yaw_w = clamp(p.MC_YAW_P / rp, 0.0, 1.0)
        self._rate_max = (p.MC_ROLLRATE_MAX * DEG, p.MC_PITCHRATE_MAX * DEG,
                          p.MC_YAWRATE_MAX * DEG)

    def update(self, q: Quat, qd: Quat, yaw_rate_ff: float) -> Vec3:
        """Return [rad/s] FRD body-rate setpoints to turn attitude ``q`` into ``qd``.

        Reduced-attitude priority: the tilt error is corrected first, the yaw error weighted by
        MC_YAW_P / MC_ROLL_P; rates = 2 · sign(q_e,w) · q_e,xyz · P, plus the yaw-rate
        feed-forward ``yaw_rate_ff`` [rad/s] rotated into the body, limited to MC_*RATE_MAX.
        """
        e_z = body_z_in_world_f(q)
        e_z_d = body_z_in_world_f(qd)
        qd_red = quat_between_f(e_z, e_z_d)
        if abs(qd_red[1]) > 1.0 - 1e-5 or abs(qd_red[2]) > 1.0 - 1e-5:
            qd_red = qd  # roll or pitch error of 180°: no yaw priority
        else:
            qd_red = quat_mul_f(qd_red, q)
        q_mix = quat_mul_f(quat_conj_f(qd_red), qd)
        if q_mix[0] < 0.0:
            q_mix = (-q_mix[0], -q_mix[1], -q_mix[2], -q_mix[3])
        w = self._yaw_w
        a0 = math.acos(clamp(q_mix[0], -1.0, 1.0))
        a3 = math.asin(clamp(q_mix[3], -1.0, 1.0))
        qd2 = quat_mul_f(qd_red, (math.cos(w * a0), 0.0, 0.0, math.sin(w * a3)))
        qe = quat_mul_f(quat_conj_f(q), qd2)
        sgn = 2.0 if qe[0] >= 0.0 else -2.0
        g = self._gain
        r = [sgn * qe[1] * g[0], sgn * qe[2] * g[1], sgn * qe[3] * g[2]]
        if yaw_rate_ff != 0.0:
            zb = world_z_in_body_f(q)
            r[0] += zb[0] * yaw_rate_ff
            r[1] += zb[1] * yaw_rate_ff
            r[2] += zb[2] * yaw_rate_ff
        m = self._rate_max
        return (clamp(r[0], -m[0], m[0]), clamp(r[1], -m[1], m[1]), clamp(r[2], -m[2], m[2]))
