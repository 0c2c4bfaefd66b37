"""Control allocation (PX4 control_allocator, quad-X): the mixer, its desaturation, the ESC map.

The mixer turns a collective thrust and three normalised differential commands into rotor
commands ``u_i = thrust_norm + roll/pitch/yaw mix`` (docs/INTERFACES.md "Normalised thrust"),
desaturated PX4 airmode-off style (reduce collective first, then roll/pitch, yaw last); the ESC
map turns them into rotor speeds. :class:`AllocationModel` is what the controllers know of the
airframe (its nominal constants).

Motor order and geometry (PX4 quad-X, INTERFACES.md): 1 front-right CCW, 2 rear-left CCW,
3 front-left CW, 4 rear-right CW; roll torque τ_x = L·U2, pitch τ_y = L·U3, yaw τ_z = U4 (eq. 1).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Final

import numpy as np
from numpy.typing import NDArray

from pmpc_offboard.constants import GRAVITY_M_S2
from pmpc_offboard.errors import ConfigError

if TYPE_CHECKING:
    from sim_bridge.core.airframe import Airframe, TrueParams

__all__ = ["AllocationModel", "EscMap", "Mixer"]

#: Most the mixer may lower the collective to make room for yaw (PX4 mixYaw: 15 %).
_MIX_YAW_THRUST_REDUCTION_MAX: Final = 0.15


@dataclass(frozen=True)
class AllocationModel:
    """What the controllers know of the airframe: nominal constants of the mixer and allocation.

    Rotor thrust is affine in the normalised command, ``T_i = thrust_min_n + u_i (thrust_max_n -
    thrust_min_n)`` (INTERFACES.md); the torque of a unit differential command follows from the
    quad-X geometry: ``τ_x = 4 · arm_roll_m · ΔT · m_roll`` and so on, with ΔT = T_max - T_min.
    """

    mass_kg: float  #: [kg] nominal mass
    inertia_kg_m2: tuple[float, float, float]  #: [kg m²] nominal principal inertia Ix, Iy, Iz
    arm_roll_m: float  #: [m] lateral distance of each rotor from the x axis (roll moment arm)
    arm_pitch_m: float  #: [m] longitudinal distance of each rotor from the y axis
    yaw_moment_per_thrust_m: float  #: [m] rotor drag torque per newton of its thrust (k_m / k_f)
    thrust_min_n: float  #: [N] one rotor's thrust at u = 0 (ω_min)
    thrust_max_n: float  #: [N] one rotor's thrust at u = 1 (ω_max, nominal battery)

    def __post_init__(self) -> None:
        for name in ("mass_kg", "arm_roll_m", "arm_pitch_m", "yaw_moment_per_thrust_m",
                     "thrust_max_n"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ConfigError(f"AllocationModel.{name}: {v!r} must be finite and > 0")
        if not (math.isfinite(self.thrust_min_n) and 0.0 <= self.thrust_min_n < self.thrust_max_n):
            raise ConfigError(f"AllocationModel.thrust_min_n: {self.thrust_min_n!r} must be in "
                              f"[0, thrust_max_n)")
        if len(self.inertia_kg_m2) != 3 or not all(
            math.isfinite(v) and v > 0.0 for v in self.inertia_kg_m2
        ):
            raise ConfigError(f"AllocationModel.inertia_kg_m2: {self.inertia_kg_m2!r} must be "
                              f"three finite values > 0")

    @property
    def hover_thrust_norm(self) -> float:
        """Return the normalised collective thrust that holds the nominal mass (0..1)."""
        t_rotor = self.mass_kg * GRAVITY_M_S2 / 4.0
        return (t_rotor - self.thrust_min_n) / (self.thrust_max_n - self.thrust_min_n)

    @property
    def torque_per_command_n_m(self) -> tuple[float, float, float]:
        """Return [N m] roll, pitch, yaw torque of a unit normalised differential command."""
        dt = 4.0 * (self.thrust_max_n - self.thrust_min_n)
        return (dt * self.arm_roll_m, dt * self.arm_pitch_m, dt * self.yaw_moment_per_thrust_m)

    @staticmethod
    def from_airframe(airframe: Airframe) -> AllocationModel:
        """Return the nominal allocation model of a ``sim_bridge.core.airframe.Airframe``.

        Rotors sit at (±L/√2, ±L/√2) in FRD (physics module docstring), so both moment arms are
        L/√2; the drag torque per newton is κ = ``torque_thrust_ratio_m``.
        """
        k_f = float(airframe.k_thrust)
        d = float(airframe.arm_length_m) / math.sqrt(2.0)
        ix, iy, iz = (float(v) for v in airframe.inertia_kg_m2)
        return AllocationModel(
            mass_kg=float(airframe.mass_kg),
            inertia_kg_m2=(ix, iy, iz),
            arm_roll_m=d,
            arm_pitch_m=d,
            yaw_moment_per_thrust_m=float(airframe.torque_thrust_ratio_m),
            thrust_min_n=k_f * float(airframe.omega_min_rad_s) ** 2,
            thrust_max_n=k_f * float(airframe.omega_max_rad_s) ** 2,
        )


class Mixer:
    """The quad-X mixer with PX4's airmode-off desaturation; flags saturated axes.

    ``sat_pos`` / ``sat_neg`` (roll, pitch, yaw) say which axes the last :meth:`mix` could not
    give in full, in which direction: the rate controller's anti-windup reads them.
    """

    def __init__(self) -> None:
        self.sat_pos = [False, False, False]
        self.sat_neg = [False, False, False]

    def reset(self) -> None:
        """Clear the saturation flags."""
        self.sat_pos = [False, False, False]
        self.sat_neg = [False, False, False]

    def mix(
        self, thrust: float, m_r: float, m_p: float, m_y: float
    ) -> tuple[float, float, float, float]:
        """Return the rotor commands u_1..u_4 (0..1) of the quad-X mix, desaturated.

        u_i = thrust + roll_i m_r + pitch_i m_p + yaw_i m_y (normalised, 0..1). Priority:
        1. the collective is lowered (never raised) to fit roll/pitch below 1;
        2. roll and pitch are scaled together (torque direction kept) to fit [0, 1];
        3. yaw last: the collective may drop by up to 15 % for room, then yaw is scaled.
        """
        # motor order 1 FR, 2 RL, 3 FL, 4 RR: roll (-,+,+,-), pitch (+,-,+,-), yaw (+,+,-,-)
        rp0 = -m_r + m_p
        rp1 = m_r - m_p
        rp2 = m_r + m_p
        rp3 = -m_r - m_p
        hi = max(rp0, rp1, rp2, rp3)
        lo = min(rp0, rp1, rp2, rp3)
        t = thrust
        # 1. collective, reduce only (PX4 desaturateActuators(thrust, increase_only)): to fit
        #    the upper side, or to the middle of the band when both sides saturate
        over = t + hi - 1.0
        if over > 0.0:
            t_new = 0.5 * (1.0 - hi - lo) if t + lo < 0.0 else t - over
            t = max(0.0, min(t, t_new))
        # 2. roll and pitch scaled together to fit [0, 1] around that collective
        scale = 1.0
        if t + lo < 0.0:
            scale = t / -lo
        if t + hi > 1.0:
            scale = min(scale, (1.0 - t) / hi)
        sat_p = self.sat_pos
        sat_n = self.sat_neg
        if scale < 1.0:
            scale = max(scale, 0.0)
            rp0 *= scale
            rp1 *= scale
            rp2 *= scale
            rp3 *= scale
            sat_p[0], sat_n[0] = m_r > 0.0, m_r < 0.0
            sat_p[1], sat_n[1] = m_p > 0.0, m_p < 0.0
        else:
            sat_p[0] = sat_n[0] = sat_p[1] = sat_n[1] = False
        u0, u1, u2, u3 = t + rp0, t + rp1, t + rp2, t + rp3
        sat_p[2] = sat_n[2] = False
        if m_y != 0.0:
            ay = abs(m_y)
            # motors 1, 2 get +m_y, motors 3, 4 get -m_y
            if m_y > 0.0:
                up_max, dn_min = max(u0, u1), min(u2, u3)
            else:
                up_max, dn_min = max(u2, u3), min(u0, u1)
            over = up_max + ay - 1.0
            if over > 0.0:
                red = min(over, _MIX_YAW_THRUST_REDUCTION_MAX, min(u0, u1, u2, u3))
                if red > 0.0:
                    u0 -= red
                    u1 -= red
                    u2 -= red
                    u3 -= red
                    up_max -= red
                    dn_min -= red
            ys = ay
            if up_max + ys > 1.0:
                ys = max(0.0, 1.0 - up_max)
            if dn_min - ys < 0.0:
                ys = max(0.0, dn_min)
            if ys < ay:
                if m_y > 0.0:
                    sat_p[2] = True
                else:
                    sat_n[2] = True
            y = ys if m_y > 0.0 else -ys
            u0 += y
            u1 += y
            u2 -= y
            u3 -= y
        u0 = 0.0 if u0 < 0.0 else 1.0 if u0 > 1.0 else u0
        u1 = 0.0 if u1 < 0.0 else 1.0 if u1 > 1.0 else u1
        u2 = 0.0 if u2 < 0.0 else 1.0 if u2 > 1.0 else u2
        u3 = 0.0 if u3 < 0.0 else 1.0 if u3 > 1.0 else u3
        return u0, u1, u2, u3


class EscMap:
    """The ESC map from normalised rotor commands to rotor speeds, cached per true-params object.

    Same map as ``rotor_maps.rotor_commands_to_speeds`` (ω_i = sqrt(ω_min² + u_i (ω_max_eff² −
    ω_min²)), ω_max_eff = max(ω_min, ω_max · battery_scale)), inlined because it runs at 1 kHz;
    tests check the two agree.
    """

    def __init__(self, airframe: Airframe) -> None:
        self._airframe = airframe
        self._key: TrueParams | None = None
        self._cache = (0.0, 0.0)

    def coefficients(self, esc: TrueParams) -> tuple[float, float]:
        """Return (ω_min², ω_max_eff² − ω_min²) [rad²/s²] for the battery state of ``esc``."""
        if esc is not self._key:
            af = self._airframe
            w_min = float(af.omega_min_rad_s)
            w_max = max(w_min, float(af.omega_max_rad_s) * float(esc.battery_scale))
            self._key = esc
            self._cache = (w_min * w_min, w_max * w_max - w_min * w_min)
        return self._cache

    def speeds(
        self, u0: float, u1: float, u2: float, u3: float, esc: TrueParams
    ) -> NDArray[np.float64]:
        """Return [rad/s] the rotor speeds of the commands u_1..u_4."""
        w_min2, w_span2 = self.coefficients(esc)
        sq = math.sqrt
        return np.array([sq(w_min2 + u0 * w_span2), sq(w_min2 + u1 * w_span2),
                         sq(w_min2 + u2 * w_span2), sq(w_min2 + u3 * w_span2)])

    def omega_max(self, esc: TrueParams) -> float:
        """Return [rad/s] the speed a full command reaches (battery included)."""
        w_min2, w_span2 = self.coefficients(esc)
        return math.sqrt(w_min2 + w_span2)
