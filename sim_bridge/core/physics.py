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

The one z-up -> NED map (``paper_to_ned_state`` / ``paper_to_frd_inputs``): the paper's world and
body frames (z up, body FLU) are turned 180° about x into NED / FRD: x = x_p, y = −y_p, z = −z_p,
φ = φ_p, θ = −θ_p, ψ = −ψ_p, and U1 = U1_p, U2 = U2_p, U3 = −U3_p, U4 = −U4_p, Ω_R = −Ω_R,p.
Eq. (1) keeps its form under this map (the tests check it literally). The paper's nomenclature
table swaps the words roll and pitch; we follow its equations: φ about x, θ about y, ψ about z.

Integration: fixed-step classical RK4 (default 1 kHz). The derivative is written with ``math`` on
Python floats for speed; numpy arrays are the public face. Pure: no I/O, no clock.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, fields, replace
from typing import Any, Final

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pmpc_offboard.algorithm.layout import NX
from pmpc_offboard.constants import GRAVITY_M_S2
from pmpc_offboard.errors import ConfigError, InputError

FloatArray = NDArray[np.float64]
Vec3 = tuple[float, float, float]
Vec4 = tuple[float, float, float, float]

#: Length of the plant state: S (12) + rotor speeds ω_1..ω_4.
PLANT_NX: Final = NX + 4
#: Slice of the rotor speeds [rad/s] in the plant state.
OMEGA: Final = slice(NX, NX + 4)
N_ROTORS: Final = 4
#: Sign of each rotor's spin along FRD z (PX4 quad-X: 1, 2 CCW -> −1; 3, 4 CW -> +1).
ROTOR_SPIN_FRD_Z: Final = (-1.0, -1.0, 1.0, 1.0)
#: Unit rotor positions in FRD (multiplied by L/√2): 1 FR, 2 RL, 3 FL, 4 RR.
_ROTOR_XY_UNIT: Final = ((1.0, 1.0), (-1.0, -1.0), (1.0, -1.0), (-1.0, 1.0))

#: Paper-frame (z up, FLU) <-> NED/FRD sign map of S (it is its own inverse).
_STATE_SIGN_PAPER: Final = np.array([1.0, -1.0, -1.0] * 4)
_INPUT_SIGN_PAPER: Final = np.array([1.0, 1.0, -1.0, -1.0])

# Divergence guards: a state beyond these is a blown-up simulation, never a flight.
_MAX_SPEED_M_S: Final = 1.0e3
_MAX_RATE_RAD_S: Final = 1.0e3
_MAX_POS_M: Final = 1.0e6
_MIN_COS_PITCH: Final = 1.0e-4
_ZERO9: Final = (0.0,) * 9


def _check_finite(name: str, values: Sequence[float], exc: type[Exception] = InputError) -> None:
    for i, v in enumerate(values):
        if not math.isfinite(v):
            raise exc(f"{name}[{i}] = {v!r} is not finite")


def _vec(
    name: str, value: ArrayLike, n: int, exc: type[Exception] = InputError
) -> tuple[float, ...]:
    if type(value) is tuple and len(value) == n and all(type(v) is float for v in value):
        _check_finite(name, value, exc)  # fast path: the common case in a 1 kHz loop
        return value
    try:
        arr = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError) as err:
        raise exc(f"{name} must be {n} numbers, got {value!r}") from err
    if arr.size != n:
        raise exc(f"{name} must have {n} elements, got {arr.size}")
    out = tuple(float(v) for v in arr)
    _check_finite(name, out, exc)
    return out


@dataclass(frozen=True)
class Airframe:
    """Fixed vehicle description; defaults are the paper's (Sec. 4) plus documented extras."""

    #: [kg] nominal mass m (Sec. 4).
    mass_kg: float = 6.98e-2
    #: [kg m²] principal moments (I_x, I_y, I_z) about FRD axes (Sec. 4).
    inertia_kg_m2: Vec3 = (3.4e-3, 3.4e-3, 3.4e-3)
    #: [m] rotor-to-centre distance L (Sec. 4).
    arm_length_m: float = 0.117
    #: [kg m²] rotor (propeller + motor bell) inertia J_R (Sec. 4).
    rotor_inertia_kg_m2: float = 1.302e-6
    #: [m/s²] gravity g (Sec. 4).
    gravity_m_s2: float = GRAVITY_M_S2
    #: [rad/s] rotor-speed limits (Sec. 4: [110, 860]).
    omega_min_rad_s: float = 110.0
    omega_max_rad_s: float = 860.0
    #: [rad/s] design hover speed at the nominal mass; fixes k_f (see ``k_thrust``).
    hover_omega_design_rad_s: float = 500.0
    #: [m] κ = k_m / k_f, rotor drag torque per newton of thrust.
    torque_thrust_ratio_m: float = 0.016
    #: [s] first-order motor time constant τ_m.
    motor_time_constant_s: float = 0.02
    # Extra-effect coefficients (small, as on a ~70 g airframe): at 1 m/s air speed and hover
    # rotor speeds, body drag ≈ 0.016 N, blade flapping ≈ 0.008 N and hub force ≈ 0.004 N, i.e.
    # together ≈ 4 % of the weight.
    #: [N/(m/s)] linear body drag per FRD axis.
    drag_linear_n_s_m: Vec3 = (0.010, 0.010, 0.015)
    #: [N/(m/s)²] quadratic body drag per FRD axis (½ ρ C_d A).
    drag_quadratic_n_s2_m2: Vec3 = (0.006, 0.006, 0.018)
    #: [N/((m/s)(rad/s))] blade-flapping (rotor drag) coefficient k_flap, times Σω_i.
    flapping_coeff: float = 4.0e-6
    #: [N/((m/s)(rad/s))] hub (H-) force coefficient k_hub per rotor, times ω_i.
    hub_coeff: float = 2.0e-6
    #: [m] height of the rotor plane above the centre of mass (lever of in-plane rotor forces).
    rotor_height_m: float = 0.02
    #: [m] NED down coordinate of the ground plane.
    ground_z_ned_m: float = 0.0

    def __post_init__(self) -> None:
        for name in ("inertia_kg_m2", "drag_linear_n_s_m", "drag_quadratic_n_s2_m2"):
            object.__setattr__(self, name, _vec(name, getattr(self, name), 3, ConfigError))
        positive = (
            "mass_kg", "arm_length_m", "gravity_m_s2", "omega_min_rad_s", "omega_max_rad_s",
            "hover_omega_design_rad_s", "torque_thrust_ratio_m", "motor_time_constant_s",
        )
        for name in positive:
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v > 0.0):
                raise ConfigError(f"Airframe.{name} must be finite and > 0, got {v!r}")
            object.__setattr__(self, name, v)
        nonneg = ("rotor_inertia_kg_m2", "flapping_coeff", "hub_coeff", "rotor_height_m")
        for name in nonneg:
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v >= 0.0):
                raise ConfigError(f"Airframe.{name} must be finite and >= 0, got {v!r}")
            object.__setattr__(self, name, v)
        if not math.isfinite(self.ground_z_ned_m):
            raise ConfigError(
                f"Airframe.ground_z_ned_m must be finite, got {self.ground_z_ned_m!r}"
            )
        if any(v <= 0.0 for v in self.inertia_kg_m2):
            raise ConfigError(f"Airframe.inertia_kg_m2 must be > 0, got {self.inertia_kg_m2}")
        if any(v < 0.0 for v in self.drag_linear_n_s_m + self.drag_quadratic_n_s2_m2):
            raise ConfigError("Airframe drag coefficients must be >= 0")
        if not self.omega_min_rad_s < self.hover_omega_design_rad_s < self.omega_max_rad_s:
            raise ConfigError(
                "Airframe.hover_omega_design_rad_s must lie inside (omega_min_rad_s, "
                f"omega_max_rad_s), got {self.hover_omega_design_rad_s}"
            )

    @property
    def k_thrust(self) -> float:
        """Return k_f [N/(rad/s)²] = m g / (4 ω_hover²): hover at the design speed."""
        return self.mass_kg * self.gravity_m_s2 / (4.0 * self.hover_omega_design_rad_s**2)

    @property
    def k_torque(self) -> float:
        """Return k_m [N m/(rad/s)²] = κ k_f, the rotor drag-torque coefficient."""
        return self.torque_thrust_ratio_m * self.k_thrust

    @property
    def thrust_min_n(self) -> float:
        """Return the collective thrust [N] of four rotors at ω_min."""
        return 4.0 * self.k_thrust * self.omega_min_rad_s**2

    @property
    def thrust_max_n(self) -> float:
        """Return the collective thrust [N] of four rotors at ω_max (full battery)."""
        return 4.0 * self.k_thrust * self.omega_max_rad_s**2

    @property
    def thrust_to_weight(self) -> float:
        """Return the maximum thrust-to-weight ratio at the nominal mass (≈ 2.96)."""
        return self.thrust_max_n / (self.mass_kg * self.gravity_m_s2)

    @property
    def rotor_positions_frd_m(self) -> FloatArray:
        """Return the (4, 3) rotor hub positions [m] in FRD, PX4 order, rotor plane included."""
        d = self.arm_length_m / math.sqrt(2.0)
        return np.array([[d * ux, d * uy, -self.rotor_height_m] for ux, uy in _ROTOR_XY_UNIT])


#: Names of ``Effects.named``: the full plant and the paper's eq. (1).
PLANTS: Final = ("full", "paper")


@dataclass(frozen=True)
class Effects:
    """Which effects beyond eq. (1) the plant simulates (see the module docstring)."""

    rotor_dynamics: bool = True
    aero_drag: bool = True
    blade_flapping: bool = True
    hub_force: bool = True
    #: eq. (1)'s own J_R·Ω_R coupling: on in ``none()`` too, because eq. (1) contains it.
    rotor_gyroscopic: bool = True
    full_rigid_body: bool = True
    ground_contact: bool = True

    def __post_init__(self) -> None:
        for f in fields(self):
            if not isinstance(getattr(self, f.name), bool):
                raise ConfigError(f"Effects.{f.name} must be a bool, got {getattr(self, f.name)!r}")

    @classmethod
    def none(cls) -> Effects:
        """Return the effects set that makes the plant eq. (1) exactly."""
        return cls(
            rotor_dynamics=False, aero_drag=False, blade_flapping=False, hub_force=False,
            rotor_gyroscopic=True, full_rigid_body=False, ground_contact=False,
        )

    @classmethod
    def paper(cls) -> Effects:
        """Return eq. (1) in the air on the ground plane: the paper's plant, flyable end to end.

        ``none()`` plus ``ground_contact``: the ground is a constraint (the vehicle rests on it
        disarmed, take-off and landing work), not dynamics; in the air the derivative is eq. (1)
        exactly. With the default ``Airframe`` the rotor speeds stay in the paper's
        [110, 860] rad/s.
        """
        return replace(cls.none(), ground_contact=True)

    @classmethod
    def all(cls) -> Effects:
        """Return every effect on (the realistic plant)."""
        return cls()

    @classmethod
    def named(cls, name: str) -> Effects:
        """Return the plant called ``name`` (``PLANTS``): 'full' = all(), 'paper' = paper()."""
        if name == "full":
            return cls.all()
        if name == "paper":
            return cls.paper()
        raise ConfigError(f"plant: unknown {name!r}; choose from {', '.join(PLANTS)}")


@dataclass(frozen=True)
class TrueParams:
    """What a scenario may change in flight: the true dynamics the controller does not know."""

    #: [kg] true mass (payload included).
    mass_kg: float = 6.98e-2
    #: [kg m²] true principal moments (I_x, I_y, I_z).
    inertia_kg_m2: Vec3 = (3.4e-3, 3.4e-3, 3.4e-3)
    #: [m] centre-of-gravity offset from the geometric centre, FRD.
    cog_offset_frd_m: Vec3 = (0.0, 0.0, 0.0)
    #: [-] thrust (and drag-torque) efficiency of rotors 1..4, in [0, 1].
    rotor_efficiency: Vec4 = (1.0, 1.0, 1.0, 1.0)
    #: [-] battery voltage / full voltage, in (0, 1]: scales the reachable rotor speed.
    battery_scale: float = 1.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "inertia_kg_m2", _vec("inertia_kg_m2", self.inertia_kg_m2, 3))
        object.__setattr__(
            self, "cog_offset_frd_m", _vec("cog_offset_frd_m", self.cog_offset_frd_m, 3)
        )
        object.__setattr__(
            self, "rotor_efficiency", _vec("rotor_efficiency", self.rotor_efficiency, 4)
        )
        m = float(self.mass_kg)
        if not (math.isfinite(m) and m > 0.0):
            raise InputError(f"TrueParams.mass_kg must be finite and > 0, got {m!r}")
        object.__setattr__(self, "mass_kg", m)
        if any(v <= 0.0 for v in self.inertia_kg_m2):
            raise InputError(f"TrueParams.inertia_kg_m2 must be > 0, got {self.inertia_kg_m2}")
        if any(abs(v) > 0.5 for v in self.cog_offset_frd_m):
            raise InputError(f"TrueParams.cog_offset_frd_m beyond 0.5 m: {self.cog_offset_frd_m}")
        if any(not 0.0 <= v <= 1.0 for v in self.rotor_efficiency):
            raise InputError(
                f"TrueParams.rotor_efficiency must be in [0, 1], got {self.rotor_efficiency}"
            )
        b = float(self.battery_scale)
        if not (math.isfinite(b) and 0.0 < b <= 1.0):
            raise InputError(f"TrueParams.battery_scale must be in (0, 1], got {b!r}")
        object.__setattr__(self, "battery_scale", b)

    @classmethod
    def nominal(cls, airframe: Airframe | None = None) -> TrueParams:
        """Return the true parameters equal to the airframe's nominal ones."""
        af = airframe if airframe is not None else Airframe()
        return cls(mass_kg=af.mass_kg, inertia_kg_m2=af.inertia_kg_m2)


@dataclass(frozen=True)
class Disturbance:
    """External disturbances acting on the plant at one instant."""

    #: [N] external force in NED (e.g. a push or a tether), at the centre of mass.
    force_ned_n: Vec3 = (0.0, 0.0, 0.0)
    #: [N m] external torque in FRD.
    torque_frd_n_m: Vec3 = (0.0, 0.0, 0.0)
    #: [m/s] wind (air velocity over ground) in NED; acts through the drag effects only.
    wind_ned_m_s: Vec3 = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        for name in ("force_ned_n", "torque_frd_n_m", "wind_ned_m_s"):
            object.__setattr__(self, name, _vec(name, getattr(self, name), 3))
        self._set_flat()

    def _set_flat(self) -> None:
        flat = self.force_ned_n + self.torque_frd_n_m + self.wind_ned_m_s
        # the derivative's view: None when nothing acts (skips the work)
        object.__setattr__(self, "_flat", None if flat == _ZERO9 else flat)

    @classmethod
    def unchecked(cls, force_ned_n: Vec3, torque_frd_n_m: Vec3, wind_ned_m_s: Vec3) -> Disturbance:
        """Return a disturbance without validation, for values finite by construction (fast)."""
        d = object.__new__(cls)
        object.__setattr__(d, "force_ned_n", force_ned_n)
        object.__setattr__(d, "torque_frd_n_m", torque_frd_n_m)
        object.__setattr__(d, "wind_ned_m_s", wind_ned_m_s)
        d._set_flat()
        return d


NO_DISTURBANCE: Final = Disturbance()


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


def _omega_max_eff(airframe: Airframe, params: TrueParams) -> float:
    return max(airframe.omega_min_rad_s, airframe.omega_max_rad_s * params.battery_scale)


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
        w_max=_omega_max_eff(airframe, params),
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
    return list(_vec(name, x, PLANT_NX))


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
    wc = _clip_commands(_vec("omega_cmd_rad_s", omega_cmd_rad_s, 4), af, c)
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


# -- input maps ----------------------------------------------------------------------------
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
    u = _vec("u01", u01, 4)
    w_min2 = af.omega_min_rad_s**2
    w_max2 = _omega_max_eff(af, pr) ** 2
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
    w = np.asarray(_vec("omega_rad_s", omega_rad_s, 4))
    w_min2 = af.omega_min_rad_s**2
    w_max2 = _omega_max_eff(af, pr) ** 2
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
    for i, (ux, uy) in enumerate(_ROTOR_XY_UNIT):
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
    w = np.asarray(_vec("omega_rad_s", omega_rad_s, 4))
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
    u = np.asarray(_vec("u_torque", u_torque, 4))
    pr = params if params is not None else TrueParams.nominal(af)
    thrusts = np.linalg.solve(allocation_matrix(af, params), u)
    w_max = _omega_max_eff(af, pr)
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
    return (w * w - w_min2) / (_omega_max_eff(af, pr) ** 2 - w_min2)


# -- the one z-up (paper) <-> NED map ------------------------------------------------------
def paper_to_ned_state(s_paper: ArrayLike) -> FloatArray:
    """Return S (…, 12) in NED/FRD from the paper's z-up state of eq. (1).

    The paper's frames are turned 180° about x: x = x_p, y = −y_p, z = −z_p, φ = φ_p,
    θ = −θ_p, ψ = −ψ_p (and likewise for the rates). The map is its own inverse.
    """
    s = np.asarray(s_paper, dtype=float)
    if s.shape[-1] != NX:
        raise InputError(f"s_paper must end in {NX} components, got shape {s.shape}")
    return np.asarray(s * _STATE_SIGN_PAPER)


def ned_to_paper_state(s_ned: ArrayLike) -> FloatArray:
    """Return the paper's z-up state (…, 12) from S in NED/FRD (self-inverse map)."""
    return paper_to_ned_state(s_ned)


def paper_to_frd_inputs(u_paper: ArrayLike) -> FloatArray:
    """Return [U1, U2, U3, U4] (FRD) from the paper's z-up inputs: U3 = −U3_p, U4 = −U4_p.

    Also maps back (self-inverse). The rotor momentum maps as Ω_R = −Ω_R,p.
    """
    u = np.asarray(u_paper, dtype=float)
    if u.shape[-1] != 4:
        raise InputError(f"u_paper must end in 4 components, got shape {u.shape}")
    return np.asarray(u * _INPUT_SIGN_PAPER)


def frd_to_paper_inputs(u_frd: ArrayLike) -> FloatArray:
    """Return the paper's z-up inputs from FRD [U1, U2, U3, U4] (self-inverse map)."""
    return paper_to_frd_inputs(u_frd)
