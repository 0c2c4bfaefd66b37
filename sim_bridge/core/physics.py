"""The plant: a 6-DOF rigid-body quadrotor containing eq. (1) of the paper, plus what eq. (1) omits.

Paper: Qi et al., *NN-Based Parallel MPC for a Quadrotor UAV*, Processes 2023, 11, 1706.

State ``x16`` (``PLANT_NX`` = 16) is the algorithm state S of ``pmpc_offboard.algorithm.layout``
(NED position in m, NED velocity in m/s, ZYX Euler angles of the FRD body in rad, *Euler-angle
rates* in rad/s) followed by the four rotor speeds ω_1..ω_4 in rad/s. Rotors use PX4's quad-X
numbering and spin: 1 front-right CCW, 2 rear-left CCW, 3 front-left CW, 4 rear-right CW
(CCW/CW seen from above), at (±L/√2, ±L/√2) in FRD.

Forces and torques (FRD body):

- rotor thrust ``T_i = k_f · e_i · ω_i²`` along −z_FRD, ``e_i`` the rotor efficiency
  (``TrueParams.rotor_efficiency``); drag torque ``Q_i = κ · T_i`` (κ = k_m/k_f,
  ``Airframe.torque_thrust_ratio_m``) reacting on the body against the rotor's spin, so CCW rotors
  (1, 2) yaw the body clockwise seen from above, i.e. positive FRD yaw;
- torque-interface inputs of eq. (1): ``U1 = Σ T_i``, roll torque ``τ_x = L·U2``, pitch torque
  ``τ_y = L·U3``, yaw torque ``τ_z = U4``;
- ``k_f`` is chosen from a design hover speed (``Airframe.hover_omega_design_rad_s`` = 500 rad/s at
  the nominal mass): k_f = m g / (4 · 500²) = 6.84e-7 N/(rad/s)², which puts hover well inside the
  paper's rotor-speed range [110, 860] rad/s (Sec. 4): thrust-to-weight ≈ 2.96 at 860 rad/s, hover
  ``thrust_norm`` ≈ 0.327.

Effects (``Effects``), each switchable. ``Effects.none()`` is eq. (1) exactly (its J_R·Ω_R
gyroscopic coupling included, because eq. (1) contains it); ``Effects.all()`` adds what eq. (1)
leaves out and Sec. 2.3 names:

- ``rotor_dynamics``: first-order motor lag ω̇_i = (ω_cmd,i − ω_i)/τ_m and the yaw reaction torque
  −J_R Σ s_i ω̇_i of accelerating rotors; off: ω_i = ω_cmd,i instantly;
- ``aero_drag``: body drag −(c_lin ⊙ v_b + c_quad ⊙ |v_b| ⊙ v_b) on the air-relative body velocity
  v_b = Rᵀ(v − wind);
- ``blade_flapping``: rotor drag −k_flap (Σ ω_i) (v_bx, v_by, 0) acting at the rotor plane
  (``Airframe.rotor_height_m`` above the centre of mass), so it also pitches the nose up when the
  vehicle moves forward;
- ``hub_force``: per-rotor H-force −k_hub ω_i (v_ix, v_iy, 0) on the rotor's local air velocity
  v_i = v_b + ω_b × r_i (damps translation and yaw);
- ``rotor_gyroscopic``: eq. (1)'s J_R·Ω_R terms; with ``full_rigid_body`` in their exact form
  −ω_b × (J_R Ω_R e_z);
- ``full_rigid_body``: Euler's equations I ω̇_b = τ − ω_b × I ω_b on body rates with the exact ZYX
  kinematic map between body rates and Euler-angle rates, which eq. (1) approximates;
- ``ground_contact``: a ground plane at ``Airframe.ground_z_ned_m``; the vehicle cannot sink below
  it, touching down zeroes velocity and levels the airframe, and it stays ``landed`` while the
  vertical thrust is below its weight.

Ω_R sign: here Ω_R = Σ s_i ω_i is the FRD-z component of the summed rotor angular velocity
(s = −1 for CCW rotors 1, 2; +1 for CW rotors 3, 4). The paper's Ω_R (z up) is its negative.

The paper's z-up frames map to NED/FRD in ``paper_frame`` (the one place); the input maps
(rotor commands, speeds, torque inputs, hover) are ``rotor_maps``; the vehicle's description is
``airframe``. The paper's nomenclature table swaps the words roll and pitch; we follow its
equations: φ about x, θ about y, ψ about z.

Integration: fixed-step classical RK4 (default 1 kHz). The derivative is written with ``math`` on
Python floats for speed; numpy arrays are the public face. Pure: no I/O, no clock.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Final

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pmpc_offboard.algorithm.layout import NX
from pmpc_offboard.errors import ConfigError, InputError
from sim_bridge.core.airframe import (
    NO_DISTURBANCE,
    PLANT_NX,
    Airframe,
    Disturbance,
    Effects,
    TrueParams,
    Vec3,
    Vec4,
    as_vec,
    omega_max_eff,
)

FloatArray = NDArray[np.float64]

# Divergence guards: a state beyond these is a blown-up simulation, never a flight.
_MAX_SPEED_M_S: Final = 1.0e3
_MAX_RATE_RAD_S: Final = 1.0e3
_MAX_POS_M: Final = 1.0e6
_MIN_COS_PITCH: Final = 1.0e-4


@dataclass(frozen=True, slots=True)
class _Model:
    """Flattened constants of (airframe, params, effects) for the float derivative."""

    m: float
    g: float
    ix: float
    iy: float
    iz: float
    jr: float
    kfe: Vec4  # k_f · e_i
    arm_x: Vec4  # rotor x minus cog x [m]
    arm_y: Vec4
    arm_z: Vec4  # rotor z (−h) minus cog z [m]
    kappa: float
    tau_m: float
    w_min: float
    w_max: float  # battery-limited
    dl: Vec3
    dq: Vec3
    k_flap: float
    k_hub: float
    rotor_dynamics: bool
    aero_drag: bool
    blade_flapping: bool
    hub_force: bool
    gyro: bool
    full_rb: bool
    kf: float = field(default=0.0)
    #: every constant above in the order ``_rhs`` unpacks them
    flat: tuple[Any, ...] = field(default=())


def _compile(airframe: Airframe, params: TrueParams, effects: Effects) -> _Model:
    d = airframe.arm_length_m / math.sqrt(2.0)
    cx, cy, cz = params.cog_offset_frd_m
    kf = airframe.k_thrust
    e = params.rotor_efficiency
    hz = -airframe.rotor_height_m - cz
    model = _Model(
        m=params.mass_kg,
        g=airframe.gravity_m_s2,
        ix=params.inertia_kg_m2[0],
        iy=params.inertia_kg_m2[1],
        iz=params.inertia_kg_m2[2],
        jr=airframe.rotor_inertia_kg_m2,
        kfe=(kf * e[0], kf * e[1], kf * e[2], kf * e[3]),
        arm_x=(d - cx, -d - cx, d - cx, -d - cx),
        arm_y=(d - cy, -d - cy, -d - cy, d - cy),
        arm_z=(hz, hz, hz, hz),
        kappa=airframe.torque_thrust_ratio_m,
        tau_m=airframe.motor_time_constant_s,
        w_min=airframe.omega_min_rad_s,
        w_max=omega_max_eff(airframe, params),
        dl=airframe.drag_linear_n_s_m,
        dq=airframe.drag_quadratic_n_s2_m2,
        k_flap=airframe.flapping_coeff,
        k_hub=airframe.hub_coeff,
        rotor_dynamics=effects.rotor_dynamics,
        aero_drag=effects.aero_drag,
        blade_flapping=effects.blade_flapping,
        hub_force=effects.hub_force,
        gyro=effects.rotor_gyroscopic,
        full_rb=effects.full_rigid_body,
        kf=kf,
    )
    flat = (
        1.0 / model.m, model.g, model.ix, model.iy, model.iz, model.jr, *model.kfe,
        *model.arm_x, *model.arm_y, hz, model.kappa, 1.0 / model.tau_m, *model.dl, *model.dq,
        model.k_flap, model.k_hub, model.rotor_dynamics, model.aero_drag, model.blade_flapping,
        model.hub_force, model.gyro, model.full_rb,
        *(x * x + y * y for x, y in zip(model.arm_x, model.arm_y, strict=True)),
    )
    object.__setattr__(model, "flat", flat)
    return model


def _clip(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else (hi if v > hi else v)


def _rhs(
    x: Sequence[float], wc: Sequence[float], f: tuple[Any, ...], dist: tuple[float, ...] | None
) -> list[float]:
    """Return dx/dt of the 16-state (floats) for clipped rotor commands ``wc`` [rad/s].

    ``f`` is ``_Model.flat``, ``dist`` a ``Disturbance``'s flat view (None: nothing acts).
    Hand-unrolled for speed (it runs four times per 1 kHz step); see the module docstring for
    the model. Ground contact is not in here (``QuadrotorPlant.step`` applies it).
    """
    (inv_m, g, ix, iy, iz, jr, k0, k1, k2, k3, ax0, ax1, ax2, ax3, ay0, ay1, ay2, ay3, hz,
     kappa, inv_tau, dl0, dl1, dl2, dq0, dq1, dq2, k_flap, k_hub,
     rotor_dyn, aero_drag, flapping, hub_force, gyro, full_rb, rr0, rr1, rr2, rr3) = f
    (_, _, _, vn, ve, vd, phi, th, psi, dphi, dth, dpsi, w0, w1, w2, w3) = x
    if rotor_dyn:
        c0, c1, c2, c3 = wc
        wd0 = (c0 - w0) * inv_tau
        wd1 = (c1 - w1) * inv_tau
        wd2 = (c2 - w2) * inv_tau
        wd3 = (c3 - w3) * inv_tau
    else:
        w0, w1, w2, w3 = wc
        wd0 = wd1 = wd2 = wd3 = 0.0
    t0 = k0 * w0 * w0
    t1 = k1 * w1 * w1
    t2 = k2 * w2 * w2
    t3 = k3 * w3 * w3
    u1 = t0 + t1 + t2 + t3
    # r × (0, 0, −T): τ_x = −Σ y_i T_i, τ_y = Σ x_i T_i; drag torque −s_i κ T_i (CCW: +).
    tx = -(ay0 * t0 + ay1 * t1 + ay2 * t2 + ay3 * t3)
    ty = ax0 * t0 + ax1 * t1 + ax2 * t2 + ax3 * t3
    tz = kappa * (t0 + t1 - t2 - t3)
    if rotor_dyn:
        # reaction of the motor torques that spin the rotors up: −J_R Ω̇_R along z
        tz -= jr * (wd2 + wd3 - wd0 - wd1)
    if dist is None:
        fxw = fyw = fzw = wn = we = wdn = 0.0
    else:
        fxw, fyw, fzw, tdx, tdy, tdz, wn, we, wdn = dist
        tx += tdx
        ty += tdy
        tz += tdz

    cr, sr = math.cos(phi), math.sin(phi)
    cp, sp = math.cos(th), math.sin(th)
    cy, sy = math.cos(psi), math.sin(psi)
    # R (FRD -> NED), ZYX; its third column is the body z axis in NED.
    crsp = cr * sp
    srcp = sr * cp
    r02 = crsp * cy + sr * sy
    r12 = crsp * sy - sr * cy
    r22 = cr * cp
    if hub_force or full_rb:
        # body rates ω_b = W(Θ) Θ̇ (ZYX)
        p = dphi - sp * dpsi
        q = cr * dth + srcp * dpsi
        r = r22 * dpsi - sr * dth
    if aero_drag or flapping or hub_force:
        srsp = sr * sp
        r00, r01 = cp * cy, srsp * cy - cr * sy
        r10, r11 = cp * sy, srsp * sy + cr * cy
        r20, r21 = -sp, srcp
        an, ae, ad = vn - wn, ve - we, vd - wdn
        vbx = r00 * an + r10 * ae + r20 * ad
        vby = r01 * an + r11 * ae + r21 * ad
        vbz = r02 * an + r12 * ae + r22 * ad
        if aero_drag:
            fx_b = -(dl0 + dq0 * abs(vbx)) * vbx
            fy_b = -(dl1 + dq1 * abs(vby)) * vby
            fz_b = -(dl2 + dq2 * abs(vbz)) * vbz
        else:
            fx_b = fy_b = fz_b = 0.0
        # in-plane rotor forces act at the rotor plane, z = hz from the cog
        if flapping:
            k = k_flap * (w0 + w1 + w2 + w3)
            ffx, ffy = -k * vbx, -k * vby
            fx_b += ffx
            fy_b += ffy
            tx -= hz * ffy  # (0, 0, hz) × (Fx, Fy, 0)
            ty += hz * ffx
        if hub_force:
            # Σ_i −k_hub ω_i (v_b + ω_b × r_i)_xy and Σ_i r_i × H_i, summed in closed form.
            wsum = w0 + w1 + w2 + w3
            sx = w0 * ax0 + w1 * ax1 + w2 * ax2 + w3 * ax3
            sy_ = w0 * ay0 + w1 * ay1 + w2 * ay2 + w3 * ay3
            srr = w0 * rr0 + w1 * rr1 + w2 * rr2 + w3 * rr3
            vqx = vbx + q * hz
            vpy = vby - p * hz
            hx = -k_hub * (wsum * vqx - r * sy_)
            hy = -k_hub * (wsum * vpy + r * sx)
            fx_b += hx
            fy_b += hy
            tx -= hz * hy
            ty += hz * hx
            tz -= k_hub * (sx * vpy - sy_ * vqx + r * srr)
        fxw += r00 * fx_b + r01 * fy_b + r02 * fz_b
        fyw += r10 * fx_b + r11 * fy_b + r12 * fz_b
        fzw += r20 * fx_b + r21 * fy_b + r22 * fz_b
    # eq. (1), translation, in NED: thrust U1 along −z_FRD.
    acc_n = (fxw - u1 * r02) * inv_m
    acc_e = (fyw - u1 * r12) * inv_m
    acc_d = g + (fzw - u1 * r22) * inv_m

    jr_om = jr * (w2 + w3 - w0 - w1) if gyro else 0.0  # J_R Ω_R, Ω_R along FRD z
    if full_rb:
        # Euler's equations with the rotor gyroscopic torque −ω_b × (J_R Ω_R e_z).
        pd = (tx - jr_om * q - (iz - iy) * q * r) / ix
        qd = (ty + jr_om * p - (ix - iz) * r * p) / iy
        rd = (tz - (iy - ix) * p * q) / iz
        # Invert d/dt(W(Θ) Θ̇) = ω̇_b: [a, b, cc] = W(Θ) Θ̈.
        dphth, dphps, dthps = dphi * dth, dphi * dpsi, dth * dpsi
        a = pd + cp * dthps
        b = qd + sr * dphth - r22 * dphps + sr * sp * dthps
        cc = rd + cr * dphth + srcp * dphps + crsp * dthps
        ddth = cr * b - sr * cc
        ddpsi = (sr * b + cr * cc) / cp
        ddphi = a + sp * ddpsi
    else:
        # eq. (1), rotation, NED form (τ_x = L U2, τ_y = L U3, τ_z = U4).
        ddphi = (dth * dpsi * (iy - iz) - jr_om * dth + tx) / ix
        ddth = (dphi * dpsi * (iz - ix) + jr_om * dphi + ty) / iy
        ddpsi = (dphi * dth * (ix - iy) + tz) / iz
    return [
        vn, ve, vd, acc_n, acc_e, acc_d,
        dphi, dth, dpsi, ddphi, ddth, ddpsi,
        wd0, wd1, wd2, wd3,
    ]


def _dist_flat(d: Disturbance) -> tuple[float, ...] | None:
    flat: tuple[float, ...] | None = d._flat  # type: ignore[attr-defined]
    return flat


def _as_state(name: str, x: ArrayLike) -> list[float]:
    return list(as_vec(name, x, PLANT_NX))


def derivative(
    x16: ArrayLike,
    omega_cmd_rad_s: ArrayLike,
    params: TrueParams | None = None,
    effects: Effects | None = None,
    disturbance: Disturbance | None = None,
    airframe: Airframe | None = None,
) -> FloatArray:
    """Return dx16/dt (units of the state per second): eq. (1) plus the enabled ``effects``.

    ``omega_cmd_rad_s`` are the commanded rotor speeds [rad/s], saturated to
    [ω_min, ω_max · battery_scale] as the motors would; with ``rotor_dynamics`` off they are the
    rotor speeds, otherwise the state's ω_i are and the commands drive their first-order lag.
    Ground contact is a constraint applied by ``QuadrotorPlant.step``, not part of this smooth
    derivative. Defaults: nominal ``TrueParams``, ``Effects.all()``, no disturbance, ``Airframe()``.
    """
    af = airframe if airframe is not None else Airframe()
    pr = params if params is not None else TrueParams.nominal(af)
    ef = effects if effects is not None else Effects.all()
    dist = disturbance if disturbance is not None else NO_DISTURBANCE
    x = _as_state("x16", x16)
    c = _compile(af, pr, ef)
    wc = _clip_commands(as_vec("omega_cmd_rad_s", omega_cmd_rad_s, 4), af, c)
    if ef.full_rigid_body and abs(math.cos(x[7])) < _MIN_COS_PITCH:
        raise InputError(f"x16 pitch {x[7]!r} rad is at ±90°: Euler-rate state is singular")
    return np.array(_rhs(x, wc, c.flat, _dist_flat(dist)))


def _clip_commands(w: Sequence[float], af: Airframe, c: _Model) -> list[float]:
    """Return commands saturated to [ω_min, ω_max_eff]; raise on non-finite or > ω_max."""
    hi = af.omega_max_rad_s * (1.0 + 1e-9)
    out = []
    for i, v in enumerate(w):
        if not math.isfinite(v) or v < 0.0 or v > hi:
            raise InputError(
                f"omega_cmd_rad_s[{i}] = {v!r} outside [0, {af.omega_max_rad_s}] rad/s"
            )
        out.append(_clip(v, c.w_min, c.w_max))
    return out


class QuadrotorPlant:
    """Fixed-step RK4 integrator of ``derivative`` with ground contact; the simulated vehicle."""

    def __init__(
        self,
        airframe: Airframe | None = None,
        effects: Effects | None = None,
        params: TrueParams | None = None,
        dt_s: float = 1e-3,
        x0: ArrayLike | None = None,
    ) -> None:
        self.airframe = airframe if airframe is not None else Airframe()
        self.effects = effects if effects is not None else Effects.all()
        if not (math.isfinite(dt_s) and 1e-5 <= dt_s <= 0.02):
            raise ConfigError(f"dt_s must be in [1e-5, 0.02] s, got {dt_s!r}")
        self.dt_s = float(dt_s)
        self._params = params if params is not None else TrueParams.nominal(self.airframe)
        self._model = _compile(self.airframe, self._params, self.effects)
        self._x: list[float] = []
        self._t_s = 0.0
        self._landed = False
        self._omega_now: Sequence[float] = (0.0, 0.0, 0.0, 0.0)
        af = self.airframe
        self._cmd_max = af.omega_max_rad_s * (1.0 + 1e-9)
        self._w_hi = af.omega_max_rad_s
        self._ground = self.effects.ground_contact
        self._ground_z = af.ground_z_ned_m
        self._full_rb = self.effects.full_rigid_body
        self.reset(x0)

    # -- state -----------------------------------------------------------------------------
    @property
    def t_s(self) -> float:
        """Return the plant time [s] since ``reset``."""
        return self._t_s

    @property
    def state(self) -> FloatArray:
        """Return a copy of the plant state x16 (S in NED/FRD, then ω_1..ω_4 in rad/s)."""
        return np.array(self._x)

    @property
    def landed(self) -> bool:
        """Return True while resting on the ground (ground contact on, thrust below weight)."""
        return self._landed

    @property
    def params(self) -> TrueParams:
        """Return the true parameters used by the last step."""
        return self._params

    @property
    def rotor_thrusts_n(self) -> FloatArray:
        """Return the four rotor thrusts [N] at the end of the last step."""
        return np.array(self._thrusts(self._omega_now))

    @property
    def total_thrust_n(self) -> float:
        """Return the collective thrust U1 [N] at the end of the last step (battery load)."""
        return float(sum(self._thrusts(self._omega_now)))

    def reset(self, x16: ArrayLike | None = None, t_s: float = 0.0) -> FloatArray:
        """Set the state (default: on the ground at the origin, level, rotors idle); return it."""
        af = self.airframe
        if x16 is None:
            x = [0.0] * NX + [af.omega_min_rad_s] * 4
            x[2] = af.ground_z_ned_m
        else:
            x = _as_state("x16", x16)
        for i in range(4):
            w = x[NX + i]
            if not af.omega_min_rad_s - 1e-9 <= w <= af.omega_max_rad_s + 1e-9:
                raise InputError(
                    f"x16 rotor speed omega_{i + 1} = {w!r} outside "
                    f"[{af.omega_min_rad_s}, {af.omega_max_rad_s}] rad/s"
                )
            x[NX + i] = _clip(w, af.omega_min_rad_s, af.omega_max_rad_s)
        if not math.isfinite(t_s):
            raise InputError(f"t_s = {t_s!r} is not finite")
        self._check_state(x)
        self._x = x
        self._t_s = float(t_s)
        self._landed = self.effects.ground_contact and x[2] >= af.ground_z_ned_m - 1e-9
        if self._landed:
            self._settle(x)
        self._omega_now = x[NX:]
        return self.state

    # -- stepping --------------------------------------------------------------------------
    def step(
        self,
        omega_cmd_rad_s: Sequence[float] | FloatArray,
        params: TrueParams | None = None,
        disturbance: Disturbance | None = None,
    ) -> FloatArray:
        """Advance one step ``dt_s`` under rotor commands [rad/s]; return the new state x16.

        ``params`` replaces the true parameters from this step on (None keeps them);
        ``disturbance`` holds over this step (None: none). Commands below ω_min saturate to
        ω_min (idle), above ω_max·battery_scale to that; non-finite, negative or above ω_max
        raise ``InputError``. The state is never updated with a non-finite value.
        """
        if params is not None and params is not self._params:
            if params != self._params:
                self._model = _compile(self.airframe, params, self.effects)
            self._params = params
        c = self._model
        dist = disturbance if disturbance is not None else NO_DISTURBANCE
        dflat = _dist_flat(dist)
        if len(omega_cmd_rad_s) != 4:
            raise InputError(f"omega_cmd_rad_s must have 4 elements, got {omega_cmd_rad_s!r}")
        w_min, w_max, hi = c.w_min, c.w_max, self._cmd_max
        wc = []
        try:
            for v in omega_cmd_rad_s:
                v = float(v)
                if not 0.0 <= v <= hi:  # also rejects NaN
                    _clip_commands([float(u) for u in omega_cmd_rad_s], self.airframe, c)
                wc.append(w_min if v < w_min else (w_max if v > w_max else v))
        except (TypeError, ValueError) as err:
            if isinstance(err, InputError):
                raise
            raise InputError(f"omega_cmd_rad_s must be 4 numbers, got {omega_cmd_rad_s!r}") from err
        x = self._x
        dt = self.dt_s
        if self._landed and not self._lifts_off(x, wc, c, dflat):
            xn = list(x)
            self._advance_rotors(xn, wc, c, dt)
            self._settle(xn)
        else:
            self._landed = False
            xn = _rk4(x, wc, c.flat, dflat, dt)
            if c.rotor_dynamics:  # RK4 of the stable lag stays in range; clip the last ulp
                for i in range(NX, PLANT_NX):
                    v = xn[i]
                    xn[i] = w_min if v < w_min else (self._w_hi if v > self._w_hi else v)
            else:
                xn[NX:] = wc
            if self._ground and xn[2] >= self._ground_z:
                self._touch_down(xn, wc, c, dflat)
        if not (-math.pi <= xn[6] < math.pi and -math.pi <= xn[8] < math.pi) or (
            self._full_rb and not -0.5 * math.pi <= xn[7] <= 0.5 * math.pi
        ):
            self._normalise_angles(xn)
        self._check_state(xn)
        self._x = xn
        self._t_s += dt
        self._omega_now = xn[NX:] if c.rotor_dynamics else wc
        return np.array(xn)

    def derivative(
        self, omega_cmd_rad_s: ArrayLike, disturbance: Disturbance | None = None
    ) -> FloatArray:
        """Return dx16/dt at the current state (see module-level ``derivative``)."""
        return derivative(
            self._x, omega_cmd_rad_s, self._params, self.effects, disturbance, self.airframe
        )

    # -- internals -------------------------------------------------------------------------
    def _thrusts(self, w: Sequence[float]) -> Vec4:
        k = self._model.kfe
        return (k[0] * w[0] ** 2, k[1] * w[1] ** 2, k[2] * w[2] ** 2, k[3] * w[3] ** 2)

    def _advance_rotors(self, x: list[float], wc: Sequence[float], c: _Model, dt: float) -> None:
        if c.rotor_dynamics:
            a = math.exp(-dt / c.tau_m)  # exact solution of the first-order lag
            for i in range(4):
                x[NX + i] = wc[i] + (x[NX + i] - wc[i]) * a
        self._advance_rotors_post(x, wc, c)

    def _advance_rotors_post(self, x: list[float], wc: Sequence[float], c: _Model) -> None:
        af = self.airframe
        for i in range(4):
            w = wc[i] if not c.rotor_dynamics else x[NX + i]
            x[NX + i] = _clip(w, af.omega_min_rad_s, af.omega_max_rad_s)

    def _lifts_off(
        self, x: Sequence[float], wc: Sequence[float], c: _Model, d: tuple[float, ...] | None
    ) -> bool:
        """Return True when the net vertical force at ground rest points up (NED: negative)."""
        level = list(x)
        level[6] = level[7] = 0.0
        level[3:6] = [0.0, 0.0, 0.0]
        level[9:12] = [0.0, 0.0, 0.0]
        return _rhs(level, wc, c.flat, d)[5] < 0.0

    def _settle(self, x: list[float]) -> None:
        """Hold the airframe resting on the ground: level, still, yaw kept."""
        x[2] = self.airframe.ground_z_ned_m
        for i in (3, 4, 5, 6, 7, 9, 10, 11):
            x[i] = 0.0

    def _touch_down(
        self, x: list[float], wc: Sequence[float], c: _Model, d: tuple[float, ...] | None
    ) -> None:
        x[2] = self.airframe.ground_z_ned_m
        x[3] = x[4] = 0.0  # friction stops the vehicle
        x[5] = min(x[5], 0.0)  # plastic impact: no downward velocity into the ground
        if not self._lifts_off(x, wc, c, d):
            self._settle(x)
            self._landed = True

    def _normalise_angles(self, x: list[float]) -> None:
        if self.effects.full_rigid_body and abs(x[7]) > 0.5 * math.pi:
            # Same attitude, pitch back in [−π/2, π/2]: (φ+π, π−θ, ψ+π), rates (φ̇, −θ̇, ψ̇).
            x[6] += math.pi
            x[7] = math.copysign(math.pi, x[7]) - x[7]
            x[8] += math.pi
            x[10] = -x[10]
        for i in (6, 8):
            x[i] = (x[i] + math.pi) % (2.0 * math.pi) - math.pi

    def _check_state(self, x: Sequence[float]) -> None:
        if not math.isfinite(math.fsum(x)):  # one test for NaN/inf; locate only on failure
            for i, v in enumerate(x):
                if not math.isfinite(v):
                    raise InputError(
                        f"plant state x16[{i}] became {v!r}: inputs drove it to diverge"
                    )
        pm, vm, rm = _MAX_POS_M, _MAX_SPEED_M_S, _MAX_RATE_RAD_S
        if not (
            -pm < x[0] < pm and -pm < x[1] < pm and -pm < x[2] < pm
            and -vm < x[3] < vm and -vm < x[4] < vm and -vm < x[5] < vm
            and -rm < x[9] < rm and -rm < x[10] < rm and -rm < x[11] < rm
        ):
            raise InputError(f"plant state diverged beyond physical bounds: {list(x)!r}")
        if self._full_rb and abs(math.cos(x[7])) < _MIN_COS_PITCH:
            raise InputError(f"pitch {x[7]!r} rad at ±90°: Euler-rate state is singular")


def _rk4(
    x: Sequence[float],
    wc: Sequence[float],
    f: tuple[Any, ...],
    d: tuple[float, ...] | None,
    dt: float,
) -> list[float]:
    """Return x(t + dt) by one classical Runge-Kutta (RK4) step of ``_rhs``."""
    h2 = 0.5 * dt
    k1 = _rhs(x, wc, f, d)
    # zip without strict=: every list here has PLANT_NX entries, and this is the hot loop.
    k2 = _rhs([a + h2 * b for a, b in zip(x, k1)], wc, f, d)  # noqa: B905
    k3 = _rhs([a + h2 * b for a, b in zip(x, k2)], wc, f, d)  # noqa: B905
    k4 = _rhs([a + dt * b for a, b in zip(x, k3)], wc, f, d)  # noqa: B905
    h6 = dt / 6.0
    return [
        a + h6 * (b1 + 2.0 * (b2 + b3) + b4)
        for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4)  # noqa: B905
    ]
