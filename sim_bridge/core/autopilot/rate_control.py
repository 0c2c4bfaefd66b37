"""Body-rate control (PX4 mc_rate_control / RateControl): PID with anti-windup, in rad/s².

The controller works in angular-acceleration units (rad/s² per rad/s), not PX4's normalised
torque: the gains then do not depend on the airframe, and the autopilot turns the acceleration
into torque with the nominal inertia and into normalised differential commands with the torque
per unit command of the nominal airframe (``control_allocation.AllocationModel``). This is the
one deliberate deviation from PX4's parameter units.
"""

from __future__ import annotations

import math
from typing import Final

from pmpc_offboard.frames import Vec3
from sim_bridge.core.autopilot.params import AutopilotParams
from sim_bridge.core.autopilot.scalars import DEG

__all__ = ["RateControl"]

_INV_400_DEG: Final = 1.0 / (400.0 * DEG)


class RateControl:
    """Rate PID stepped by :meth:`update` every physics step; state: integrators, D filter."""

    def __init__(self, params: AutopilotParams) -> None:
        self.configure(params)
        self.reset()

    def configure(self, p: AutopilotParams) -> None:
        """Take the gains of ``p`` (integrators are kept)."""
        self._kp = (p.MC_ROLLRATE_P, p.MC_PITCHRATE_P, p.MC_YAWRATE_P)
        self._ki = (p.MC_ROLLRATE_I, p.MC_PITCHRATE_I, p.MC_YAWRATE_I)
        self._kd = (p.MC_ROLLRATE_D, p.MC_PITCHRATE_D, p.MC_YAWRATE_D)
        self._int_lim = (p.MC_RR_INT_LIM, p.MC_PR_INT_LIM, p.MC_YR_INT_LIM)
        self._dterm_tau_s = 1.0 / (2.0 * math.pi * p.MC_DTERM_CUTOFF)

    def reset(self) -> None:
        """Zero the integrators and forget the rate history of the D term."""
        self._integral = [0.0, 0.0, 0.0]
        self._rates_prev: Vec3 | None = None
        self._ang_acc_f = [0.0, 0.0, 0.0]

    @property
    def has_history(self) -> bool:
        """Return True once :meth:`update` ran since the last :meth:`reset`."""
        return self._rates_prev is not None

    def update(
        self,
        rates_sp: Vec3,
        p: float,
        q: float,
        r: float,
        dt: float,
        integrate: bool,
        sat_pos: list[bool],
        sat_neg: list[bool],
    ) -> Vec3:
        """Return [rad/s²] angular acceleration setpoints for body rates (p, q, r) [rad/s].

        P on the rate error, I with PX4's i-factor and anti-windup (no integration into an axis
        the mixer saturated in that direction, per ``sat_pos`` / ``sat_neg``, and none unless
        ``integrate``: PX4 does not integrate on the ground), D on the low-passed rate
        derivative.
        """
        prev = self._rates_prev
        self._rates_prev = (p, q, r)
        if prev is None:
            prev = (p, q, r)
        a = dt / (dt + self._dterm_tau_s)
        f = self._ang_acc_f
        f[0] += a * ((p - prev[0]) / dt - f[0])
        f[1] += a * ((q - prev[1]) / dt - f[1])
        f[2] += a * ((r - prev[2]) / dt - f[2])
        sp = rates_sp
        e0, e1, e2 = sp[0] - p, sp[1] - q, sp[2] - r
        kp, kd, ri = self._kp, self._kd, self._integral
        out = (kp[0] * e0 + ri[0] - kd[0] * f[0],
               kp[1] * e1 + ri[1] - kd[1] * f[1],
               kp[2] * e2 + ri[2] - kd[2] * f[2])
        if integrate:
            ki, lim, sat_p, sat_n = self._ki, self._int_lim, sat_pos, sat_neg
            # unrolled per axis (1 kHz): PX4's i_factor = max(0, 1 - (e / 400°/s)²)
            if not ((sat_p[0] and e0 > 0.0) or (sat_n[0] and e0 < 0.0)):
                fe = e0 * _INV_400_DEG
                v = ri[0] + max(0.0, 1.0 - fe * fe) * ki[0] * e0 * dt
                ri[0] = lim[0] if v > lim[0] else -lim[0] if v < -lim[0] else v
            if not ((sat_p[1] and e1 > 0.0) or (sat_n[1] and e1 < 0.0)):
                fe = e1 * _INV_400_DEG
                v = ri[1] + max(0.0, 1.0 - fe * fe) * ki[1] * e1 * dt
                ri[1] = lim[1] if v > lim[1] else -lim[1] if v < -lim[1] else v
            if not ((sat_p[2] and e2 > 0.0) or (sat_n[2] and e2 < 0.0)):
                fe = e2 * _INV_400_DEG
                v = ri[2] + max(0.0, 1.0 - fe * fe) * ki[2] * e2 * dt
                ri[2] = lim[2] if v > lim[2] else -lim[2] if v < -lim[2] else v
        return out
