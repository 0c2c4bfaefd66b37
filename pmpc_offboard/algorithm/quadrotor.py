"""Nominal quadrotor models: eq. (1) of Qi et al. (2023) and the "vehicle + PX4 inner loop" models.

Every model here implements :class:`DiscreteModel`: it maps the 12-state S (``layout.py``: NED
position, NED velocity, ZYX Euler angles, Euler-angle rates) and a 4-input U one control period
``dt_s`` ahead, ``S_{k+1} = F(S_k, U_k)`` (paper eq. 3), and gives the Jacobians of that map for
the linear time-varying MPC (eq. 19–25).

The continuous-time right-hand side is integrated with classical RK4 under zero-order hold of the
input; the Jacobians are exact derivatives of that RK4 map (analytic continuous-time Jacobians
chained through the RK4 stages), so they agree with finite differences to rounding error.

Eq. (1) written in NED / FRD
----------------------------
The paper writes eq. (1) z-up; with x_ned = x_p, y_ned = −y_p, z_ned = −z_p, φ = φ_p, θ = −θ_p,
ψ = −ψ_p and the FRD inputs τ_x = L·U2, τ_y = L·U3, τ_z = U4, U1 = Σ T_i (INTERFACES.md):

    ẍ = −(cφ sθ cψ + sφ sψ) U1/m
    ÿ = −(cφ sθ sψ − sφ cψ) U1/m
    z̈ = g − cφ cθ U1/m
    φ̈ = θ̇ ψ̇ (I_y − I_z)/I_x + J_R θ̇ Ω_R / I_x + L U2 / I_x
    θ̈ = φ̇ ψ̇ (I_z − I_x)/I_y − J_R φ̇ Ω_R / I_y + L U3 / I_y
    ψ̈ = φ̇ θ̇ (I_x − I_y)/I_z + U4 / I_z

(the translational rows are the third column of the FRD->NED rotation times −U1/m, plus gravity).
Ω_R, the signed sum of rotor speeds, is not part of S or U; the nominal model takes Ω_R = 0 (its
term is below 1e-3 rad/s² at the paper's angular-rate limit π/15 rad/s with J_R/I = 3.8e-4).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Final, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pmpc_offboard.algorithm.layout import NU, NX, YAW, Interface
from pmpc_offboard.constants import GRAVITY_M_S2
from pmpc_offboard.errors import ConfigError, InputError

FloatArray = NDArray[np.float64]

#: [kg] paper Sec. 4.
PAPER_MASS_KG: Final = 6.98e-2
#: [m/s²] paper Sec. 4.
PAPER_GRAVITY_M_S2: Final = GRAVITY_M_S2
#: [rad/s] rotor speed bounds, paper Sec. 4 ("[110, 860] r/s").
ROTOR_SPEED_MIN_RAD_S: Final = 110.0
ROTOR_SPEED_MAX_RAD_S: Final = 860.0
#: [rad/s] design hover rotor speed: fixes the thrust coefficient (the paper gives none).
ROTOR_SPEED_HOVER_RAD_S: Final = 500.0
#: [N/(rad/s)²] per-rotor thrust coefficient k_f = m g / (4 ω_hover²), so T_i = k_f ω_i².
THRUST_COEFF_N_S2: Final = PAPER_MASS_KG * PAPER_GRAVITY_M_S2 / (4.0 * ROTOR_SPEED_HOVER_RAD_S**2)
#: [N] collective thrust at the rotor speed bounds (4 rotors).
THRUST_MIN_N: Final = 4.0 * THRUST_COEFF_N_S2 * ROTOR_SPEED_MIN_RAD_S**2
THRUST_MAX_N: Final = 4.0 * THRUST_COEFF_N_S2 * ROTOR_SPEED_MAX_RAD_S**2

#: [s] default control period: the controller runs at 50 Hz.
DEFAULT_DT_S: Final = 0.02


@runtime_checkable
class DiscreteModel(Protocol):
    """A model one control period ``dt_s`` ahead: S_{k+1} = F(S_k, U_k) (paper eq. 3, 5, 19).

    Implemented by the nominal models here and by ``learned_model.LearnedModel``. Batched:
    ``x`` is (B, 12) in the ``layout.py`` order, ``u`` is (B, 4) in the interface's input order.
    """

    interface: Interface
    dt_s: float

    def predict(self, x: FloatArray, u: FloatArray) -> FloatArray:
        """Return the next states (B, 12)."""
        ...

    def linearize(self, x: FloatArray, u: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Return (f (B, 12), A = ∂f/∂x (B, 12, 12), B = ∂f/∂u (B, 12, 4)) at (x, u)."""
        ...

    def trim_input(self, x: FloatArray) -> FloatArray:
        """Return the hover (trim) input (4,) at state x (12,)."""
        ...


def _positive(name: str, value: float) -> None:
    if not (math.isfinite(value) and value > 0.0):
        raise ConfigError(f"{name} must be finite and > 0, got {value!r}")


@dataclass(frozen=True)
class QuadrotorParams:
    """Nominal vehicle parameters (paper Sec. 4) plus the PX4-like inner-loop approximation.

    The inner-loop constants describe what a PX4-like attitude/rate controller approximately
    gives in closed loop: roll/pitch (and, slower, yaw) angles follow their setpoints as a
    2nd-order system ``η̈ = ω_n² (η_sp − η) − 2 ζ ω_n η̇``; body rates follow rate setpoints as a
    1st-order lag with time constant τ. They are a prior, not a truth: the learner corrects them.
    The defaults were identified (least squares on the one-step Euler-rate error, 50 Hz) from
    set-point steps flown in offboard on ``sim_bridge``'s PX4-like autopilot with its default
    MC_* gains (MC_ROLL_P 7, MC_ROLLRATE_P 28, MC_YAW_P 3, MC_YAWRATE_P 12).
    """

    #: [kg] vehicle mass m (paper Sec. 4).
    mass_kg: float = PAPER_MASS_KG
    #: [kg·m²] (I_x, I_y, I_z) about the FRD body axes (paper Sec. 4).
    inertia_kg_m2: tuple[float, float, float] = (3.4e-3, 3.4e-3, 3.4e-3)
    #: [kg·m²] rotor inertia J_R (paper Sec. 4).
    rotor_inertia_kg_m2: float = 1.302e-6
    #: [m] rotor-to-centre length L (paper Sec. 4).
    arm_length_m: float = 0.117
    #: [m/s²] gravity g (paper Sec. 4).
    gravity_m_s2: float = PAPER_GRAVITY_M_S2
    #: [N] collective thrust at the minimum rotor speed 110 rad/s (4 k_f ω_min²).
    thrust_min_n: float = THRUST_MIN_N
    #: [N] collective thrust at the maximum rotor speed 860 rad/s (4 k_f ω_max²).
    thrust_max_n: float = THRUST_MAX_N
    #: [N] conservative box on U2, U3 (torque interface): half the per-rotor thrust margin above
    #: T_min at hover, so the mixer can realise it at any collective thrust near hover.
    diff_force_max_n: float = 0.5 * (0.25 * PAPER_MASS_KG * PAPER_GRAVITY_M_S2 - THRUST_MIN_N / 4)
    #: [N·m] conservative box on the yaw torque U4 (torque interface).
    yaw_torque_max_n_m: float = 1.0e-3
    #: [rad/s] roll/pitch closed-loop natural frequency ω_n (attitude interface).
    attitude_natural_freq_rad_s: float = 11.0
    #: [-] roll/pitch closed-loop damping ratio ζ (attitude interface).
    attitude_damping: float = 0.7
    #: [rad/s] yaw closed-loop natural frequency (attitude interface).
    yaw_natural_freq_rad_s: float = 9.5
    #: [-] yaw closed-loop damping ratio (attitude interface; > 1: the yaw loop is overdamped).
    yaw_damping: float = 1.75
    #: [s] roll/pitch body-rate first-order time constant τ (rates interface).
    rate_time_constant_s: float = 0.055
    #: [s] yaw body-rate first-order time constant (rates interface).
    yaw_rate_time_constant_s: float = 0.03

    def __post_init__(self) -> None:
        if len(self.inertia_kg_m2) != 3:
            raise ConfigError(f"inertia_kg_m2 must have 3 entries, got {self.inertia_kg_m2!r}")
        object.__setattr__(self, "inertia_kg_m2", tuple(float(v) for v in self.inertia_kg_m2))
        for i, v in enumerate(self.inertia_kg_m2):
            _positive(f"inertia_kg_m2[{i}]", v)
        for f in fields(self):
            if f.name == "inertia_kg_m2":
                continue
            value = getattr(self, f.name)
            if f.name in ("rotor_inertia_kg_m2", "thrust_min_n"):
                if not (math.isfinite(value) and value >= 0.0):
                    raise ConfigError(f"{f.name} must be finite and >= 0, got {value!r}")
            else:
                _positive(f.name, value)
        if self.thrust_max_n <= self.thrust_min_n:
            raise ConfigError(
                f"thrust_max_n ({self.thrust_max_n}) must exceed thrust_min_n ({self.thrust_min_n})"
            )
        if not self.thrust_min_n < self.hover_thrust_n < self.thrust_max_n:
            raise ConfigError(
                f"hover thrust m·g = {self.hover_thrust_n:.4g} N lies outside "
                f"[thrust_min_n, thrust_max_n] = [{self.thrust_min_n:.4g}, {self.thrust_max_n:.4g}]"
            )

    @property
    def hover_thrust_n(self) -> float:
        """Return the collective thrust m·g in N that balances gravity."""
        return self.mass_kg * self.gravity_m_s2

    @property
    def hover_thrust_norm(self) -> float:
        """Return the normalised collective thrust (0..1) that balances gravity."""
        return (self.hover_thrust_n - self.thrust_min_n) / (self.thrust_max_n - self.thrust_min_n)

    def thrust_n(self, thrust_norm: ArrayLike) -> FloatArray:
        """Return collective thrust in N of normalised thrust: T_min + t (T_max − T_min)."""
        t = np.asarray(thrust_norm, dtype=float)
        return np.asarray(self.thrust_min_n + t * (self.thrust_max_n - self.thrust_min_n))

    def perturbed(self, rng: np.random.Generator, fraction: float = 0.05) -> QuadrotorParams:
        """Return a copy with each physical parameter off by ±fraction (random sign).

        This is the paper's "5 % parameter inaccuracies" (Sec. 4): mass, each inertia, J_R, L and
        the thrust coefficient (T_min and T_max scale together) are each multiplied by
        ``1 ± fraction``. Gravity and the inner-loop constants are left unchanged.
        """
        if not (math.isfinite(fraction) and 0.0 <= fraction < 1.0):
            raise ConfigError(f"fraction must be in [0, 1), got {fraction!r}")
        signs = rng.choice(np.array([-1.0, 1.0]), size=7)
        k = 1.0 + fraction * signs
        return replace(
            self,
            mass_kg=self.mass_kg * k[0],
            inertia_kg_m2=(
                self.inertia_kg_m2[0] * k[1],
                self.inertia_kg_m2[1] * k[2],
                self.inertia_kg_m2[2] * k[3],
            ),
            rotor_inertia_kg_m2=self.rotor_inertia_kg_m2 * k[4],
            arm_length_m=self.arm_length_m * k[5],
            thrust_min_n=self.thrust_min_n * k[6],
            thrust_max_n=self.thrust_max_n * k[6],
        )


def input_bounds(
    interface: Interface | str,
    params: QuadrotorParams | None = None,
    *,
    tilt_max_rad: float = 0.35,
    body_rate_max_rad_s: float = 1.0,
) -> tuple[FloatArray, FloatArray]:
    """Return the hard input bounds (U_min (4,), U_max (4,)) of eq. (23) for an interface.

    - ``torque``: U1 ∈ [T_min, T_max] N from the rotor speeds [110, 860] rad/s; U2, U3 within
      ±``diff_force_max_n``; U4 within ±``yaw_torque_max_n_m`` (conservative boxes: the exact
      set the mixer can realise is a polytope that depends on U1).
    - ``attitude``: thrust_norm ∈ [0, 1] (the rotor-speed bounds), roll/pitch setpoints within
      ±``tilt_max_rad``; the yaw setpoint is free (±inf: it is an angle, the MPC adds no row).
    - ``rates``: thrust_norm ∈ [0, 1], body-rate setpoints within ±``body_rate_max_rad_s``.
    """
    p = params if params is not None else QuadrotorParams()
    iface = Interface(interface)
    _positive("tilt_max_rad", tilt_max_rad)
    _positive("body_rate_max_rad_s", body_rate_max_rad_s)
    if iface is Interface.TORQUE:
        d = p.diff_force_max_n
        hi = np.array([p.thrust_max_n, d, d, p.yaw_torque_max_n_m])
        lo = np.array([p.thrust_min_n, -hi[1], -hi[2], -hi[3]])
    elif iface is Interface.ATTITUDE:
        hi = np.array([1.0, tilt_max_rad, tilt_max_rad, math.inf])
        lo = np.array([0.0, -tilt_max_rad, -tilt_max_rad, -math.inf])
    else:
        r = body_rate_max_rad_s
        hi = np.array([1.0, r, r, r])
        lo = np.array([0.0, -r, -r, -r])
    return lo, hi


def _as_batch(x: ArrayLike, u: ArrayLike) -> tuple[FloatArray, FloatArray, bool]:
    xa = np.asarray(x, dtype=float)
    ua = np.asarray(u, dtype=float)
    single = xa.ndim == 1
    if single:
        xa = xa[None, :]
    if ua.ndim == 1:
        ua = ua[None, :]
    if xa.ndim != 2 or xa.shape[1] != NX:
        raise InputError(f"x must have shape (B, {NX}), got {np.shape(x)}")
    if ua.ndim != 2 or ua.shape[1] != NU or ua.shape[0] != xa.shape[0]:
        raise InputError(f"u must have shape ({xa.shape[0]}, {NU}), got {np.shape(u)}")
    return xa, ua, single


class _RK4Model:
    """Shared RK4 discretisation (zero-order hold) with exact Jacobians of the RK4 map."""

    interface: Interface

    def __init__(self, params: QuadrotorParams, dt_s: float, substeps: int) -> None:
        if not isinstance(params, QuadrotorParams):
            raise ConfigError(f"params must be QuadrotorParams, got {type(params).__name__}")
        _positive("dt_s", dt_s)
        if not (isinstance(substeps, int) and substeps >= 1):
            raise ConfigError(f"substeps must be an integer >= 1, got {substeps!r}")
        self.params = params
        self.dt_s = float(dt_s)
        self.substeps = substeps

    # -- continuous time ---------------------------------------------------------------------
    def _thrust(self, u: FloatArray) -> tuple[FloatArray, float]:
        """Return collective thrust (B,) in N and its derivative w.r.t. u[:, 0]."""
        raise NotImplementedError

    def _rot_accel(
        self, x: FloatArray, u: FloatArray, jac: bool
    ) -> tuple[FloatArray, FloatArray | None, FloatArray | None]:
        """Return Euler-angle accelerations (B, 3) and, if jac, ∂/∂x (B,3,12), ∂/∂u (B,3,4)."""
        raise NotImplementedError

    def derivative(
        self, x: FloatArray, u: FloatArray, jac: bool = False
    ) -> tuple[FloatArray, FloatArray | None, FloatArray | None]:
        """Return dS/dt (B, 12) and, if jac, ∂(dS/dt)/∂S (B,12,12), ∂(dS/dt)/∂U (B,12,4)."""
        p = self.params
        b = x.shape[0]
        phi, th, psi = x[:, 6], x[:, 7], x[:, 8]
        cf, sf = np.cos(phi), np.sin(phi)
        ct, st = np.cos(th), np.sin(th)
        cp, sp = np.cos(psi), np.sin(psi)
        r3 = np.stack([cf * st * cp + sf * sp, cf * st * sp - sf * cp, cf * ct], axis=1)
        thrust, dthrust = self._thrust(u)
        a_over_m = thrust / p.mass_kg
        xdot = np.empty((b, NX))
        xdot[:, 0:3] = x[:, 3:6]
        xdot[:, 3:6] = -a_over_m[:, None] * r3
        xdot[:, 5] += p.gravity_m_s2
        xdot[:, 6:9] = x[:, 9:12]
        rot, drot_dx, drot_du = self._rot_accel(x, u, jac)
        xdot[:, 9:12] = rot
        if not jac:
            return xdot, None, None
        fx = np.zeros((b, NX, NX))
        fu = np.zeros((b, NX, NU))
        idx = np.arange(3)
        fx[:, idx, idx + 3] = 1.0
        fx[:, idx + 6, idx + 9] = 1.0
        # ∂r3/∂(φ, θ, ψ), columns = angle
        dr3 = np.empty((b, 3, 3))
        dr3[:, 0, 0] = -sf * st * cp + cf * sp
        dr3[:, 0, 1] = cf * ct * cp
        dr3[:, 0, 2] = -cf * st * sp + sf * cp
        dr3[:, 1, 0] = -sf * st * sp - cf * cp
        dr3[:, 1, 1] = cf * ct * sp
        dr3[:, 1, 2] = cf * st * cp + sf * sp
        dr3[:, 2, 0] = -sf * ct
        dr3[:, 2, 1] = -cf * st
        dr3[:, 2, 2] = 0.0
        fx[:, 3:6, 6:9] = -a_over_m[:, None, None] * dr3
        fu[:, 3:6, 0] = -(dthrust / p.mass_kg) * r3
        assert drot_dx is not None and drot_du is not None
        fx[:, 9:12, :] = drot_dx
        fu[:, 9:12, :] = drot_du
        return xdot, fx, fu

    # -- discrete time -----------------------------------------------------------------------
    def _rk4(
        self, x: FloatArray, u: FloatArray, jac: bool
    ) -> tuple[FloatArray, FloatArray | None, FloatArray | None]:
        h = self.dt_s / self.substeps
        b = x.shape[0]
        eye = np.broadcast_to(np.eye(NX), (b, NX, NX))
        a_tot: FloatArray | None = None
        b_tot: FloatArray | None = None
        for _ in range(self.substeps):
            if not jac:
                k1 = self.derivative(x, u)[0]
                k2 = self.derivative(x + 0.5 * h * k1, u)[0]
                k3 = self.derivative(x + 0.5 * h * k2, u)[0]
                k4 = self.derivative(x + h * k3, u)[0]
                x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
                continue
            k1, f1x, f1u = self.derivative(x, u, True)
            assert f1x is not None and f1u is not None
            k2, f2x, f2u = self.derivative(x + 0.5 * h * k1, u, True)
            assert f2x is not None and f2u is not None
            j2x = f2x + 0.5 * h * (f2x @ f1x)
            j2u = f2u + 0.5 * h * (f2x @ f1u)
            k3, f3x, f3u = self.derivative(x + 0.5 * h * k2, u, True)
            assert f3x is not None and f3u is not None
            j3x = f3x + 0.5 * h * (f3x @ j2x)
            j3u = f3u + 0.5 * h * (f3x @ j2u)
            k4, f4x, f4u = self.derivative(x + h * k3, u, True)
            assert f4x is not None and f4u is not None
            j4x = f4x + h * (f4x @ j3x)
            j4u = f4u + h * (f4x @ j3u)
            x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
            a_sub = eye + (h / 6.0) * (f1x + 2.0 * j2x + 2.0 * j3x + j4x)
            b_sub = (h / 6.0) * (f1u + 2.0 * j2u + 2.0 * j3u + j4u)
            if a_tot is None or b_tot is None:
                a_tot, b_tot = a_sub, b_sub
            else:
                a_tot, b_tot = a_sub @ a_tot, a_sub @ b_tot + b_sub
        return x, a_tot, b_tot

    def predict(self, x: FloatArray, u: FloatArray) -> FloatArray:
        """Return S_{k+1} (B, 12) one period dt_s ahead (RK4, zero-order hold on u)."""
        xa, ua, single = _as_batch(x, u)
        nxt = self._rk4(xa, ua, False)[0]
        return nxt[0] if single else nxt

    def linearize(self, x: FloatArray, u: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Return (S_{k+1} (B,12), ∂S_{k+1}/∂S (B,12,12), ∂S_{k+1}/∂U (B,12,4)) of the RK4 map."""
        xa, ua, single = _as_batch(x, u)
        nxt, a, b = self._rk4(xa, ua, True)
        assert a is not None and b is not None
        if single:
            return nxt[0], a[0], b[0]
        return nxt, a, b

    def trim_input(self, x: FloatArray) -> FloatArray:
        """Return the level-hover input (4,) at state x: thrust m·g, zero torque/rates/tilt."""
        raise NotImplementedError


class TorqueModel(_RK4Model):
    """Eq. (1) in NED/FRD with U = [U1_N, U2_N, U3_N, U4_N_m] (the ``torque`` interface)."""

    interface = Interface.TORQUE

    def __init__(
        self, params: QuadrotorParams | None = None, dt_s: float = DEFAULT_DT_S, substeps: int = 1
    ) -> None:
        super().__init__(params if params is not None else QuadrotorParams(), dt_s, substeps)

    def _thrust(self, u: FloatArray) -> tuple[FloatArray, float]:
        return u[:, 0], 1.0

    def _rot_accel(
        self, x: FloatArray, u: FloatArray, jac: bool
    ) -> tuple[FloatArray, FloatArray | None, FloatArray | None]:
        p = self.params
        ix, iy, iz = p.inertia_kg_m2
        ax, ay, az = (iy - iz) / ix, (iz - ix) / iy, (ix - iy) / iz
        dphi, dth, dpsi = x[:, 9], x[:, 10], x[:, 11]
        lever = p.arm_length_m
        acc = np.stack(
            [
                dth * dpsi * ax + lever * u[:, 1] / ix,
                dphi * dpsi * ay + lever * u[:, 2] / iy,
                dphi * dth * az + u[:, 3] / iz,
            ],
            axis=1,
        )
        if not jac:
            return acc, None, None
        b = x.shape[0]
        dx = np.zeros((b, 3, NX))
        dx[:, 0, 10] = dpsi * ax
        dx[:, 0, 11] = dth * ax
        dx[:, 1, 9] = dpsi * ay
        dx[:, 1, 11] = dphi * ay
        dx[:, 2, 9] = dth * az
        dx[:, 2, 10] = dphi * az
        du = np.zeros((b, 3, NU))
        du[:, 0, 1] = lever / ix
        du[:, 1, 2] = lever / iy
        du[:, 2, 3] = 1.0 / iz
        return acc, dx, du

    def trim_input(self, x: FloatArray) -> FloatArray:
        """Return [m·g, 0, 0, 0]: level hover with no torque (U1 in N, U2/U3 in N, U4 in N·m)."""
        return np.array([self.params.hover_thrust_n, 0.0, 0.0, 0.0])


class AttitudeLoopModel(_RK4Model):
    """Vehicle + PX4-like attitude loop; U = [thrust_norm, roll_sp, pitch_sp, yaw_sp] (rad).

    Translation is eq. (1) with U1 = T(thrust_norm); each Euler angle follows its setpoint as
    ``η̈ = ω_n² (η_sp − η) − 2 ζ ω_n η̇`` (yaw error wrapped to [−π, π)).
    """

    interface = Interface.ATTITUDE

    def __init__(
        self, params: QuadrotorParams | None = None, dt_s: float = DEFAULT_DT_S, substeps: int = 1
    ) -> None:
        super().__init__(params if params is not None else QuadrotorParams(), dt_s, substeps)
        p = self.params
        wn = np.array([p.attitude_natural_freq_rad_s] * 2 + [p.yaw_natural_freq_rad_s])
        zeta = np.array([p.attitude_damping] * 2 + [p.yaw_damping])
        self._k_angle = wn**2
        self._k_rate = 2.0 * zeta * wn

    def _thrust(self, u: FloatArray) -> tuple[FloatArray, float]:
        p = self.params
        span = p.thrust_max_n - p.thrust_min_n
        return p.thrust_min_n + u[:, 0] * span, span

    def _rot_accel(
        self, x: FloatArray, u: FloatArray, jac: bool
    ) -> tuple[FloatArray, FloatArray | None, FloatArray | None]:
        err = u[:, 1:4] - x[:, 6:9]
        err[:, 2] = (err[:, 2] + math.pi) % (2.0 * math.pi) - math.pi
        acc = self._k_angle * err - self._k_rate * x[:, 9:12]
        if not jac:
            return acc, None, None
        b = x.shape[0]
        idx = np.arange(3)
        dx = np.zeros((b, 3, NX))
        dx[:, idx, idx + 6] = -self._k_angle
        dx[:, idx, idx + 9] = -self._k_rate
        du = np.zeros((b, 3, NU))
        du[:, idx, idx + 1] = self._k_angle
        return acc, dx, du

    def trim_input(self, x: FloatArray) -> FloatArray:
        """Return [hover thrust_norm, 0, 0, yaw of x]: level hover holding the current yaw."""
        xa = np.asarray(x, dtype=float).reshape(-1)
        return np.array([self.params.hover_thrust_norm, 0.0, 0.0, float(xa[YAW])])


class RatesLoopModel(_RK4Model):
    """Vehicle + PX4-like rate loop; U = [thrust_norm, p_sp, q_sp, r_sp] (rad/s, FRD).

    Translation is eq. (1) with U1 = T(thrust_norm). The body rates ω follow ω_sp as a 1st-order
    lag ω̇ = (ω_sp − ω)/τ; with Euler rates η̇ = W(φ, θ) ω the model uses
    ``η̈ = (W(φ, θ) ω_sp − η̇)/τ`` (the Ẇ ω term is second order in the small rates; dropped).
    """

    interface = Interface.RATES

    def __init__(
        self, params: QuadrotorParams | None = None, dt_s: float = DEFAULT_DT_S, substeps: int = 1
    ) -> None:
        super().__init__(params if params is not None else QuadrotorParams(), dt_s, substeps)
        p = self.params
        self._inv_tau = 1.0 / np.array([p.rate_time_constant_s] * 2 + [p.yaw_rate_time_constant_s])

    def _thrust(self, u: FloatArray) -> tuple[FloatArray, float]:
        p = self.params
        span = p.thrust_max_n - p.thrust_min_n
        return p.thrust_min_n + u[:, 0] * span, span

    def _rot_accel(
        self, x: FloatArray, u: FloatArray, jac: bool
    ) -> tuple[FloatArray, FloatArray | None, FloatArray | None]:
        phi, th = x[:, 6], x[:, 7]
        cf, sf = np.cos(phi), np.sin(phi)
        ct = np.cos(th)
        ct = np.where(np.abs(ct) > 1e-6, ct, np.copysign(1e-6, ct))
        tt = np.sin(th) / ct
        b = x.shape[0]
        w = np.zeros((b, 3, 3))
        w[:, 0, 0] = 1.0
        w[:, 0, 1] = sf * tt
        w[:, 0, 2] = cf * tt
        w[:, 1, 1] = cf
        w[:, 1, 2] = -sf
        w[:, 2, 1] = sf / ct
        w[:, 2, 2] = cf / ct
        rates_sp = u[:, 1:4]
        inv_tau = self._inv_tau
        acc = inv_tau * (np.einsum("bij,bj->bi", w, rates_sp) - x[:, 9:12])
        if not jac:
            return acc, None, None
        dw_dphi = np.zeros((b, 3, 3))
        dw_dphi[:, 0, 1] = cf * tt
        dw_dphi[:, 0, 2] = -sf * tt
        dw_dphi[:, 1, 1] = -sf
        dw_dphi[:, 1, 2] = -cf
        dw_dphi[:, 2, 1] = cf / ct
        dw_dphi[:, 2, 2] = -sf / ct
        sec2 = 1.0 / ct**2
        dw_dth = np.zeros((b, 3, 3))
        dw_dth[:, 0, 1] = sf * sec2
        dw_dth[:, 0, 2] = cf * sec2
        dw_dth[:, 2, 1] = sf * tt / ct
        dw_dth[:, 2, 2] = cf * tt / ct
        dx = np.zeros((b, 3, NX))
        dx[:, :, 6] = inv_tau * np.einsum("bij,bj->bi", dw_dphi, rates_sp)
        dx[:, :, 7] = inv_tau * np.einsum("bij,bj->bi", dw_dth, rates_sp)
        idx = np.arange(3)
        dx[:, idx, idx + 9] = -inv_tau
        du = np.zeros((b, 3, NU))
        du[:, :, 1:4] = inv_tau[None, :, None] * w
        return acc, dx, du

    def trim_input(self, x: FloatArray) -> FloatArray:
        """Return [hover thrust_norm, 0, 0, 0]: level hover, zero body-rate setpoints."""
        return np.array([self.params.hover_thrust_norm, 0.0, 0.0, 0.0])


NominalModel = TorqueModel | AttitudeLoopModel | RatesLoopModel


def nominal_model(
    interface: Interface | str,
    params: QuadrotorParams | None = None,
    dt_s: float = DEFAULT_DT_S,
    substeps: int = 1,
) -> NominalModel:
    """Return the nominal DiscreteModel of an interface (torque: eq. 1, else inner loop)."""
    try:
        iface = Interface(interface)
    except ValueError as exc:
        raise ConfigError(
            f"interface must be one of {[i.value for i in Interface]}, got {interface!r}"
        ) from exc
    if iface is Interface.TORQUE:
        return TorqueModel(params, dt_s, substeps)
    if iface is Interface.ATTITUDE:
        return AttitudeLoopModel(params, dt_s, substeps)
    return RatesLoopModel(params, dt_s, substeps)
