"""The vehicle's input maps: rotor commands, rotor speeds, eq. (1)'s torque inputs, hover.

Rotor thrust ``T_i = k_f · e_i · ω_i²``; the allocation ``[U1, U2, U3, U4] = M T`` (U1 = Σ T_i,
roll torque L·U2, pitch torque L·U3, yaw torque U4) in PX4's quad-X order (``airframe``). Pure.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pmpc_offboard.errors import InputError
from sim_bridge.core.airframe import (
    ROTOR_SPIN_FRD_Z,
    ROTOR_XY_UNIT,
    Airframe,
    TrueParams,
    as_vec,
    omega_max_eff,
)

FloatArray = NDArray[np.float64]


def _clip(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else (hi if v > hi else v)


def rotor_commands_to_speeds(
    u01: ArrayLike, airframe: Airframe | None = None, params: TrueParams | None = None
) -> FloatArray:
    """Return rotor speed commands [rad/s] for normalised rotor commands u_i ∈ [0, 1].

    ω_cmd,i = sqrt(ω_min² + u_i (ω_max_eff² − ω_min²)), ω_max_eff = ω_max · battery_scale, so
    each rotor's thrust is affine in u_i (PX4 THR_MDL_FAC = 1): T_i = T_min + u_i (T_max − T_min).
    The battery scale is the *true* one (the ESC sees the real voltage), so hover u drifts.
    """
    af = airframe if airframe is not None else Airframe()
    pr = params if params is not None else TrueParams.nominal(af)
    u = as_vec("u01", u01, 4)
    w_min2 = af.omega_min_rad_s**2
    w_max2 = omega_max_eff(af, pr) ** 2
    out = np.empty(4)
    for i, v in enumerate(u):
        if not -1e-9 <= v <= 1.0 + 1e-9:
            raise InputError(f"u01[{i}] = {v!r} outside [0, 1]")
        out[i] = math.sqrt(w_min2 + _clip(v, 0.0, 1.0) * (w_max2 - w_min2))
    return out


def speeds_to_rotor_commands(
    omega_rad_s: ArrayLike, airframe: Airframe | None = None, params: TrueParams | None = None
) -> FloatArray:
    """Return normalised rotor commands u_i ∈ [0, 1] giving speeds [rad/s] (inverse, clipped)."""
    af = airframe if airframe is not None else Airframe()
    pr = params if params is not None else TrueParams.nominal(af)
    w = np.asarray(as_vec("omega_rad_s", omega_rad_s, 4))
    w_min2 = af.omega_min_rad_s**2
    w_max2 = omega_max_eff(af, pr) ** 2
    if w_max2 <= w_min2:
        return np.ones(4)
    return np.asarray(np.clip((w * w - w_min2) / (w_max2 - w_min2), 0.0, 1.0))


def allocation_matrix(
    airframe: Airframe | None = None, params: TrueParams | None = None
) -> FloatArray:
    """Return M (4x4) with [U1, U2, U3, U4] = M @ T, T the rotor thrusts [N] (PX4 order).

    U1 = Σ T_i, U2 = τ_x / L, U3 = τ_y / L, U4 = τ_z (drag torque κ T_i against each rotor's
    spin); with ``params`` the arms are measured from the true centre of gravity.
    """
    af = airframe if airframe is not None else Airframe()
    cx, cy = (params.cog_offset_frd_m[0], params.cog_offset_frd_m[1]) if params else (0.0, 0.0)
    d = af.arm_length_m / math.sqrt(2.0)
    L = af.arm_length_m
    m = np.empty((4, 4))
    for i, (ux, uy) in enumerate(ROTOR_XY_UNIT):
        m[0, i] = 1.0
        m[1, i] = -(d * uy - cy) / L
        m[2, i] = (d * ux - cx) / L
        m[3, i] = -ROTOR_SPIN_FRD_Z[i] * af.torque_thrust_ratio_m
    return m


def torque_inputs_from_rotor_speeds(
    omega_rad_s: ArrayLike, airframe: Airframe | None = None, params: TrueParams | None = None
) -> FloatArray:
    """Return [U1_N, U2_N, U3_N, U4_N_m] produced by rotor speeds [rad/s] (eq. (1) inputs, FRD)."""
    af = airframe if airframe is not None else Airframe()
    pr = params if params is not None else TrueParams.nominal(af)
    w = np.asarray(as_vec("omega_rad_s", omega_rad_s, 4))
    thrusts = af.k_thrust * np.asarray(pr.rotor_efficiency) * w * w
    return np.asarray(allocation_matrix(af, pr if params is not None else None) @ thrusts)


def torque_inputs_to_rotor_speeds(
    u_torque: ArrayLike, airframe: Airframe | None = None, params: TrueParams | None = None
) -> FloatArray:
    """Return rotor speed commands [rad/s] realising [U1_N, U2_N, U3_N, U4_N_m], clipped to limits.

    Solves [U1, U2, U3, U4] = M T for the rotor thrusts (``allocation_matrix``), then
    ω_i = sqrt(T_i / (k_f e_i)) saturated to [ω_min, ω_max · battery_scale]. ``params`` None
    allocates with the nominal vehicle (what a real controller knows); pass the true parameters
    for an oracle allocation (true efficiency, centre of gravity and battery).
    """
    af = airframe if airframe is not None else Airframe()
    u = np.asarray(as_vec("u_torque", u_torque, 4))
    pr = params if params is not None else TrueParams.nominal(af)
    thrusts = np.linalg.solve(allocation_matrix(af, params), u)
    w_max = omega_max_eff(af, pr)
    out = np.empty(4)
    for i in range(4):
        k = af.k_thrust * pr.rotor_efficiency[i]
        t = float(thrusts[i])
        # A dead rotor (e_i = 0) cannot deliver: ask it for everything or nothing.
        dead = w_max if t > 0.0 else af.omega_min_rad_s
        w = math.sqrt(max(t, 0.0) / k) if k > 0.0 else dead
        out[i] = _clip(w, af.omega_min_rad_s, w_max)
    return out


def hover_omega_rad_s(airframe: Airframe | None = None, params: TrueParams | None = None) -> float:
    """Return the equal rotor speed [rad/s] that balances the true weight (mean efficiency)."""
    af = airframe if airframe is not None else Airframe()
    pr = params if params is not None else TrueParams.nominal(af)
    e = sum(pr.rotor_efficiency) / 4.0
    if e <= 0.0:
        raise InputError("hover_omega_rad_s: every rotor has zero efficiency")
    return math.sqrt(pr.mass_kg * af.gravity_m_s2 / (4.0 * af.k_thrust * e))


def hover_thrust_norm(airframe: Airframe | None = None, params: TrueParams | None = None) -> float:
    """Return the collective normalised thrust (mean u_i) that hovers the true vehicle (≈ 0.327)."""
    af = airframe if airframe is not None else Airframe()
    pr = params if params is not None else TrueParams.nominal(af)
    w = hover_omega_rad_s(af, pr)
    w_min2 = af.omega_min_rad_s**2
    return (w * w - w_min2) / (omega_max_eff(af, pr) ** 2 - w_min2)
