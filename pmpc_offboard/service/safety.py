"""The safety filter applied to EVERY outgoing setpoint: NaN guard, geofence, tilt, rate, thrust.

Pure functions (numpy only). The filter never raises on flight data: a non-finite setpoint or
state becomes a level hover setpoint and a flag, so no NaN ever reaches the wire.

Geometry (attitude interface). The collective thrust acts along the body's −z axis, so the unit
thrust direction in NED is ``n = −R(φ, θ, ψ)·e3`` (R: FRD body -> NED world, ``frames``). The
horizontal acceleration the setpoint asks for points along ``n_xy``; the tilt is
``atan2(|n_xy|, n_z_up)``. Limits are applied to ``n``:

- geofence (horizontal): if the vehicle is outside the box, or its stopping point
  ``p + v·|v| / (2·a_brake)`` is, on an axis where it moves (or sits) outwards, the component of
  ``n`` on that axis is replaced by an inward braking component ``a_brake / g``;
- geofence (vertical): too high and climbing -> thrust capped below hover; too low and sinking ->
  thrust raised above hover;
- altitude floor (``altitude_floor_m`` above the NED origin, the take-off ground): at or below
  it, or sinking towards it with a stopping point ``h − v_d·|v_d| / (2·a_brake)`` below it, the
  setpoint never lets the vehicle descend: the vertical thrust ``T·cos(tilt)`` is raised to
  ``(1 + vertical_thrust_factor)`` × hover (a climb), and the tilt is cut so that the thrust
  limit can still deliver it (level at the thrust limit if even that cannot);
- tilt: ``|n_xy|`` is scaled so the tilt is at most ``tilt_max_rad``; this keeps the horizontal
  direction of the request exactly (so a geofence brake stays a brake);
- the limited ``n`` and the setpoint's yaw give roll and pitch back exactly (ZYX Euler).

Rates interface: the same NaN guard and thrust limits; body rates are scaled (not clipped per
axis, which would turn the vector) to ``rate_max_rad_s``; beyond the tilt limit, or outside the
geofence, roll/pitch rates are replaced by a proportional law towards level / the braking attitude.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntFlag

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pmpc_offboard.algorithm.layout import EULER, POS, VEL, Interface
from pmpc_offboard.constants import GRAVITY_M_S2
from pmpc_offboard.errors import ConfigError, InputError
from pmpc_offboard.frames import body_rates_from_euler_rates, rotation_from_euler, wrap_angle

FloatArray = NDArray[np.float64]


class SafetyFlag(IntFlag):
    """What the filter changed in a setpoint (bit set = limited)."""

    NONE = 0
    NON_FINITE = 1
    THRUST = 2
    TILT = 4
    RATE = 8
    GEOFENCE_XY = 16
    GEOFENCE_Z = 32
    ALTITUDE_FLOOR = 64


@dataclass(frozen=True)
class SafetyLimits:
    """Limits no outgoing setpoint crosses: ``FlightConfig.safety``, TOML table ``[fly.safety]``."""

    #: [rad] maximum tilt of the thrust axis from vertical.
    tilt_max_rad: float = math.radians(35.0)
    #: [-] normalised collective thrust range.
    thrust_min_norm: float = 0.05
    thrust_max_norm: float = 0.9
    #: [rad/s] norm limit of body-rate setpoints.
    rate_max_rad_s: float = 2.0
    #: [m] geofence box corners, NED.
    geofence_min_ned_m: tuple[float, float, float] = (-10.0, -10.0, -12.0)
    geofence_max_ned_m: tuple[float, float, float] = (10.0, 10.0, 0.5)
    #: [m/s²] braking acceleration used for stopping distances and the brake command.
    brake_m_s2: float = 2.0
    #: [1/s] gain of the proportional attitude law of the rates interface.
    attitude_gain_1_s: float = 3.0
    #: [-] vertical geofence: thrust factor relative to hover (cap when high, floor when low).
    vertical_thrust_factor: float = 0.25
    #: [m] altitude floor above the NED origin (the take-off ground): near it no setpoint lets
    #: the vehicle descend (module docstring); the MPC plans above it and the ground watch
    #: stops a flight that breaches it (``FlightConfig``). None: no floor (Python API only).
    altitude_floor_m: float | None = 0.3
    #: [m/s] the floor stops acting once the vehicle climbs back at least this fast.
    floor_climb_m_s: float = 0.2

    def __post_init__(self) -> None:
        """Validate ranges; ConfigError names the field."""
        vals = {
            "tilt_max_rad": self.tilt_max_rad,
            "thrust_min_norm": self.thrust_min_norm,
            "thrust_max_norm": self.thrust_max_norm,
            "rate_max_rad_s": self.rate_max_rad_s,
            "brake_m_s2": self.brake_m_s2,
            "attitude_gain_1_s": self.attitude_gain_1_s,
            "vertical_thrust_factor": self.vertical_thrust_factor,
        }
        for k, v in vals.items():
            if not math.isfinite(v):
                raise ConfigError(f"{k} must be finite, got {v!r}")
        if not 0.0 < self.tilt_max_rad < math.radians(80.0):
            raise ConfigError(f"tilt_max_rad must be in (0, 80°), got {self.tilt_max_rad}")
        if not 0.0 <= self.thrust_min_norm < self.thrust_max_norm <= 1.0:
            raise ConfigError("thrust_min_norm/thrust_max_norm must satisfy 0 <= min < max <= 1")
        for k in ("rate_max_rad_s", "brake_m_s2", "attitude_gain_1_s"):
            if vals[k] <= 0.0:
                raise ConfigError(f"{k} must be > 0")
        if not 0.0 < self.vertical_thrust_factor < 1.0:
            raise ConfigError("vertical_thrust_factor must be in (0, 1)")
        floor = self.altitude_floor_m
        if floor is not None and (isinstance(floor, bool) or not isinstance(floor, int | float)
                                  or not (math.isfinite(floor) and 0.0 <= floor <= 100.0)):
            raise ConfigError(f"altitude_floor_m must be None or in [0, 100] m, got {floor!r}")
        if not (math.isfinite(self.floor_climb_m_s) and self.floor_climb_m_s >= 0.0):
            raise ConfigError(f"floor_climb_m_s must be finite and >= 0, got "
                              f"{self.floor_climb_m_s!r}")
        lo, hi = self.geofence_min_ned_m, self.geofence_max_ned_m
        if len(lo) != 3 or len(hi) != 3:
            raise ConfigError("geofence corners must have 3 values each")
        for i in range(3):
            if not (math.isfinite(lo[i]) and math.isfinite(hi[i]) and lo[i] < hi[i]):
                raise ConfigError(f"geofence_min_ned_m[{i}] must be finite and < max[{i}]")

    @property
    def fence_lo(self) -> FloatArray:
        """Return the geofence's minimum corner in m, NED."""
        return np.asarray(self.geofence_min_ned_m, dtype=float)

    @property
    def fence_hi(self) -> FloatArray:
        """Return the geofence's maximum corner in m, NED."""
        return np.asarray(self.geofence_max_ned_m, dtype=float)


@dataclass(frozen=True)
class SafeSetpoint:
    """A setpoint that passed the filter, with what was limited."""

    #: the interface's input vector (``layout``): thrust_norm + attitude (rad) or rates (rad/s).
    u: FloatArray
    interface: Interface
    flags: SafetyFlag


def clamp_to_geofence(
    pos_ned_m: ArrayLike, limits: SafetyLimits, margin_m: float = 0.5
) -> FloatArray:
    """Return ``pos_ned_m`` clamped into the geofence box shrunk by ``margin_m`` (m, NED)."""
    p = np.asarray(pos_ned_m, dtype=float)
    lo, hi = limits.fence_lo, limits.fence_hi
    m = np.minimum(margin_m, 0.49 * (hi - lo))
    return np.asarray(np.clip(p, lo + m, hi - m))


def hover_setpoint(
    interface: Interface, yaw_rad: float, hover_thrust_norm: float, limits: SafetyLimits
) -> FloatArray:
    """Return a level hover setpoint: thrust at hover, zero roll/pitch (or zero rates)."""
    thrust = _clip_thrust(hover_thrust_norm, limits)
    yaw = float(wrap_angle(yaw_rad)) if math.isfinite(yaw_rad) else 0.0
    if interface is Interface.RATES:
        return np.array([thrust, 0.0, 0.0, 0.0])
    return np.array([thrust, 0.0, 0.0, yaw])


def _clip_thrust(t: float, limits: SafetyLimits) -> float:
    if not math.isfinite(t):
        t = 0.5 * (limits.thrust_min_norm + limits.thrust_max_norm)
    return float(min(max(t, limits.thrust_min_norm), limits.thrust_max_norm))


def thrust_direction(roll_rad: float, pitch_rad: float, yaw_rad: float) -> FloatArray:
    """Return the unit thrust direction n = −R·e3 in NED (n_z < 0 when upright)."""
    return np.asarray(-rotation_from_euler(roll_rad, pitch_rad, yaw_rad)[:, 2])


def roll_pitch_from_direction(n_ned: FloatArray, yaw_rad: float) -> tuple[float, float]:
    """Return ZYX (roll, pitch) in rad whose thrust direction is ``n_ned`` at yaw ``yaw_rad``.

    With z_b = −n and w = Rz(ψ)ᵀ z_b = [cos φ sin θ, −sin φ, cos φ cos θ]: φ = −asin(w_y),
    θ = atan2(w_x, w_z).
    """
    zb = -np.asarray(n_ned, dtype=float)
    zb = zb / np.linalg.norm(zb)
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    wx = c * zb[0] + s * zb[1]
    wy = -s * zb[0] + c * zb[1]
    wz = zb[2]
    roll = -math.asin(max(-1.0, min(1.0, wy)))
    pitch = math.atan2(wx, wz)
    return roll, pitch


def tilt_rad(roll_rad: float, pitch_rad: float) -> float:
    """Return the tilt of the body z axis from vertical in rad (cos tilt = cos φ cos θ)."""
    return math.acos(max(-1.0, min(1.0, math.cos(roll_rad) * math.cos(pitch_rad))))


def _outward_axes(state: FloatArray, limits: SafetyLimits) -> list[tuple[int, float]]:
    """Return [(axis, outward_sign)] of axes on which the vehicle is, or will stop, outside."""
    pos, vel = state[POS], state[VEL]
    lo, hi = limits.fence_lo, limits.fence_hi
    out: list[tuple[int, float]] = []
    for i in range(3):
        stop = pos[i] + vel[i] * abs(vel[i]) / (2.0 * limits.brake_m_s2)
        if ((pos[i] >= hi[i] or stop >= hi[i]) and vel[i] >= 0.0) or pos[i] > hi[i]:
            out.append((i, 1.0))
        elif ((pos[i] <= lo[i] or stop <= lo[i]) and vel[i] <= 0.0) or pos[i] < lo[i]:
            out.append((i, -1.0))
    return out


def _limit_direction(
    n: FloatArray, state: FloatArray, limits: SafetyLimits, flags: SafetyFlag
) -> tuple[FloatArray, SafetyFlag]:
    """Return the thrust direction with the horizontal geofence and the tilt limit applied."""
    n = n.copy()
    up = -n[2]
    if up < 1e-6:  # a command at or beyond 90° of tilt: keep its direction, lift it upright
        n[2] = -1e-6
        up = 1e-6
    for axis, sign in _outward_axes(state, limits):
        if axis < 2:
            n[axis] = -sign * (limits.brake_m_s2 / GRAVITY_M_S2) * up
            flags |= SafetyFlag.GEOFENCE_XY
    h = math.hypot(n[0], n[1])
    h_max = math.tan(limits.tilt_max_rad) * up
    if h > h_max:
        n[0] *= h_max / h * (1.0 - 1e-9)
        n[1] *= h_max / h * (1.0 - 1e-9)
        flags |= SafetyFlag.TILT
    return n / np.linalg.norm(n), flags


def near_floor(state: FloatArray, limits: SafetyLimits) -> bool:
    """Return True if the altitude floor acts on state S (12,) (NED: z down).

    At or below the floor, or stopping below it while sinking, and not yet climbing back at
    ``floor_climb_m_s``.
    """
    floor = limits.altitude_floor_m
    if floor is None:
        return False
    height = -float(state[POS][2])
    v_down = float(state[VEL][2])
    if v_down <= -limits.floor_climb_m_s:
        return False
    stop = height - max(v_down, 0.0) ** 2 / (2.0 * limits.brake_m_s2)
    return height <= floor or stop <= floor


def _floor_thrust(hover: float, limits: SafetyLimits) -> float:
    """Return the vertical thrust (normalised) the floor asks for: a climb, within the limit."""
    return min((1.0 + limits.vertical_thrust_factor) * hover, limits.thrust_max_norm)


def _floor_direction(n: FloatArray, hover: float, limits: SafetyLimits) -> FloatArray:
    """Return the thrust direction tilted at most so the thrust limit still gives the climb."""
    cos_min = _floor_thrust(hover, limits) / limits.thrust_max_norm
    up = -float(n[2])
    if up >= cos_min - 1e-12:
        return n
    h = math.hypot(float(n[0]), float(n[1]))
    h_max = math.sqrt(max(0.0, 1.0 - cos_min * cos_min))
    out = np.array([0.0, 0.0, -cos_min])
    if h > 0.0:
        out[0], out[1] = n[0] / h * h_max, n[1] / h * h_max
    return out / np.linalg.norm(out)


def _vertical_fence(
    thrust: float, state: FloatArray, hover: float, limits: SafetyLimits, flags: SafetyFlag
) -> tuple[float, SafetyFlag]:
    for axis, sign in _outward_axes(state, limits):
        if axis != 2:
            continue
        k = limits.vertical_thrust_factor
        if sign < 0:  # above the ceiling (z_d too small) and climbing: less than hover thrust
            cap = max(limits.thrust_min_norm, (1.0 - k) * hover)
            if thrust > cap:
                thrust = cap
                flags |= SafetyFlag.GEOFENCE_Z
        else:  # below the floor and sinking: more than hover thrust
            floor = min(limits.thrust_max_norm, (1.0 + k) * hover)
            if thrust < floor:
                thrust = floor
                flags |= SafetyFlag.GEOFENCE_Z
    return thrust, flags


def filter_setpoint(
    u: ArrayLike,
    interface: Interface,
    state12: ArrayLike,
    limits: SafetyLimits,
    hover_thrust_norm: float,
) -> SafeSetpoint:
    """Return the setpoint ``u`` limited so it crosses no safety limit (see module docstring).

    ``u`` is the interface's input (``layout``), ``state12`` the current state S (eq. 1 layout,
    NED), ``hover_thrust_norm`` the current hover-thrust estimate (0..1). Never raises on
    non-finite flight data; raises InputError for a wrong interface or shape (a programming bug).
    """
    if interface not in (Interface.ATTITUDE, Interface.RATES):
        raise InputError(f"interface: the safety filter handles attitude|rates, not {interface}")
    uu = np.asarray(u, dtype=float).reshape(-1)
    x = np.asarray(state12, dtype=float).reshape(-1)
    if uu.shape != (4,) or x.shape != (12,):
        raise InputError(f"u must have 4 and state12 12 values, got {uu.shape} and {x.shape}")
    hover = _clip_thrust(float(hover_thrust_norm), limits)
    flags = SafetyFlag.NONE
    if not np.all(np.isfinite(x)):
        # No trustworthy state: level hover, geofence unknown.
        yaw = float(uu[3]) if interface is Interface.ATTITUDE else 0.0
        return SafeSetpoint(
            hover_setpoint(interface, yaw, hover, limits), interface, SafetyFlag.NON_FINITE
        )
    if not np.all(np.isfinite(uu)):
        uu = hover_setpoint(interface, float(x[EULER][2]), hover, limits)
        flags |= SafetyFlag.NON_FINITE
    if interface is Interface.ATTITUDE:
        out, flags = _filter_attitude(uu, x, limits, hover, flags)
    else:
        out, flags = _filter_rates(uu, x, limits, hover, flags)
    return SafeSetpoint(out, interface, flags)


def _filter_attitude(
    u: FloatArray, x: FloatArray, limits: SafetyLimits, hover: float, flags: SafetyFlag
) -> tuple[FloatArray, SafetyFlag]:
    yaw = float(wrap_angle(u[3]))
    n = thrust_direction(float(u[1]), float(u[2]), yaw)
    n, flags = _limit_direction(n, x, limits, flags)
    floor = near_floor(x, limits)
    if floor:
        n = _floor_direction(n, hover, limits)
    roll, pitch = roll_pitch_from_direction(n, yaw)
    thrust = float(u[0])
    clipped = _clip_thrust(thrust, limits)
    if clipped != thrust:
        flags |= SafetyFlag.THRUST
    thrust, flags = _vertical_fence(clipped, x, hover, limits, flags)
    if floor:
        # never a descent: the vertical component T·cos(tilt) at least the climb thrust
        need = min(_floor_thrust(hover, limits) / max(-float(n[2]), 1e-6),
                   limits.thrust_max_norm)
        if thrust < need:
            thrust = need
        flags |= SafetyFlag.ALTITUDE_FLOOR
    return np.array([thrust, roll, pitch, yaw]), flags


def _filter_rates(
    u: FloatArray, x: FloatArray, limits: SafetyLimits, hover: float, flags: SafetyFlag
) -> tuple[FloatArray, SafetyFlag]:
    euler = x[EULER]
    roll, pitch, yaw = (float(v) for v in euler)
    rates = u[1:4].copy()
    geo = [a for a, _ in _outward_axes(x, limits) if a < 2]
    floor = near_floor(x, limits)
    tilt_max = limits.tilt_max_rad
    if floor:
        tilt_max = min(tilt_max, math.acos(_floor_thrust(hover, limits)
                                           / limits.thrust_max_norm))
    if geo or tilt_rad(roll, pitch) > tilt_max:
        # Steer roll/pitch towards the limited direction (level, or a brake) with a P law on the
        # Euler angles; yaw rate zero so the map to body rates is linear in the gains.
        n, flags = _limit_direction(thrust_direction(roll, pitch, yaw), x, limits, flags)
        if not geo:
            n = np.array([0.0, 0.0, -1.0])
        elif floor:
            n = _floor_direction(n, hover, limits)
        roll_t, pitch_t = roll_pitch_from_direction(n, yaw)
        k = limits.attitude_gain_1_s
        euler_rates = np.array([k * (roll_t - roll), k * (pitch_t - pitch), 0.0])
        rates = body_rates_from_euler_rates(euler, euler_rates)
        flags |= SafetyFlag.TILT if not geo else SafetyFlag.GEOFENCE_XY
    norm = float(np.linalg.norm(rates))
    if norm > limits.rate_max_rad_s:
        rates = rates * (limits.rate_max_rad_s / norm * (1.0 - 1e-12))
        flags |= SafetyFlag.RATE
    thrust = float(u[0])
    clipped = _clip_thrust(thrust, limits)
    if clipped != thrust:
        flags |= SafetyFlag.THRUST
    thrust, flags = _vertical_fence(clipped, x, hover, limits, flags)
    if floor:
        cos_tilt = max(math.cos(roll) * math.cos(pitch), 1e-6)
        thrust = max(thrust, min(_floor_thrust(hover, limits) / cos_tilt,
                                 limits.thrust_max_norm))
        flags |= SafetyFlag.ALTITUDE_FLOOR
    return np.array([thrust, rates[0], rates[1], rates[2]]), flags
