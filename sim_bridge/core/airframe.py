"""The simulated vehicle's description: airframe, true parameters, switchable effects, disturbance.

``Airframe`` is what the vehicle is built as (mass, inertia, arm, rotor constants; ``k_f`` from a
design hover speed), ``TrueParams`` what it is now (mass, inertia, centre of gravity, rotor
efficiencies, battery: what scenarios change), ``Effects`` which effects beyond the paper's
eq. (1) the plant simulates (``physics``'s module docstring), ``Disturbance`` the external force,
torque and wind. Rotors use PX4's quad-X numbering and spin (1 front-right CCW, 2 rear-left CCW,
3 front-left CW, 4 rear-right CW). Pure: no I/O, no clock.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, fields, replace
from typing import Final

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pmpc_offboard.algorithm.layout import NX
from pmpc_offboard.constants import GRAVITY_M_S2
from pmpc_offboard.errors import ConfigError, InputError

FloatArray = NDArray[np.float64]
Vec3 = tuple[float, float, float]
Vec4 = tuple[float, float, float, float]

PLANT_NX: Final = NX + 4
#: Slice of the rotor speeds [rad/s] in the plant state.
OMEGA: Final = slice(NX, NX + 4)
N_ROTORS: Final = 4
#: Sign of each rotor's spin along FRD z (PX4 quad-X: 1, 2 CCW -> −1; 3, 4 CW -> +1).
ROTOR_SPIN_FRD_Z: Final = (-1.0, -1.0, 1.0, 1.0)
#: Unit rotor positions in FRD (multiplied by L/√2): 1 FR, 2 RL, 3 FL, 4 RR.
ROTOR_XY_UNIT: Final = ((1.0, 1.0), (-1.0, -1.0), (1.0, -1.0), (-1.0, 1.0))
ZERO9: Final = (0.0,) * 9


def check_finite(name: str, values: Sequence[float], exc: type[Exception] = InputError) -> None:
    """Raise ``exc`` naming the first non-finite entry of ``values``."""
    for i, v in enumerate(values):
        if not math.isfinite(v):
            raise exc(f"{name}[{i}] = {v!r} is not finite")


def as_vec(
    name: str, value: ArrayLike, n: int, exc: type[Exception] = InputError
) -> tuple[float, ...]:
    """Return ``value`` as ``n`` finite floats; ``exc`` names ``name`` otherwise."""
    if type(value) is tuple and len(value) == n and all(type(v) is float for v in value):
        check_finite(name, value, exc)  # fast path: the common case in a 1 kHz loop
        return value
    try:
        arr = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError) as err:
        raise exc(f"{name} must be {n} numbers, got {value!r}") from err
    if arr.size != n:
        raise exc(f"{name} must have {n} elements, got {arr.size}")
    out = tuple(float(v) for v in arr)
    check_finite(name, out, exc)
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
            object.__setattr__(self, name, as_vec(name, getattr(self, name), 3, ConfigError))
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
        return np.array([[d * ux, d * uy, -self.rotor_height_m] for ux, uy in ROTOR_XY_UNIT])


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
        object.__setattr__(self, "inertia_kg_m2", as_vec("inertia_kg_m2", self.inertia_kg_m2, 3))
        object.__setattr__(
            self, "cog_offset_frd_m", as_vec("cog_offset_frd_m", self.cog_offset_frd_m, 3)
        )
        object.__setattr__(
            self, "rotor_efficiency", as_vec("rotor_efficiency", self.rotor_efficiency, 4)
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
            object.__setattr__(self, name, as_vec(name, getattr(self, name), 3))
        self._set_flat()

    def _set_flat(self) -> None:
        flat = self.force_ned_n + self.torque_frd_n_m + self.wind_ned_m_s
        # the derivative's view: None when nothing acts (skips the work)
        object.__setattr__(self, "_flat", None if flat == ZERO9 else flat)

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


def omega_max_eff(airframe: Airframe, params: TrueParams) -> float:
    """Return the highest rotor speed [rad/s] the battery allows now (at least ω_min)."""
    return max(airframe.omega_min_rad_s, airframe.omega_max_rad_s * params.battery_scale)
