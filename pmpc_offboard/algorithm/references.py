"""Reference trajectories: the helix of eq. (27) and others, with analytic derivatives.

Every reference gives, at time t_s (s), the NED position (m), velocity (m/s), acceleration (m/s²),
a yaw (rad) and yaw rate (rad/s) (``sample``), and the 12-state targets S^d_k of eq. (20) in the
``layout.py`` order (``target_states``):

- position and velocity: the trajectory's, analytic;
- roll and pitch: those that point the thrust along what the acceleration needs (differential
  flatness, exact rather than small-angle): the FRD body z axis must be b₃ = (g e_z − a)/‖g e_z − a‖
  (NED); rotating b₃ by −ψ about z gives (cos φ sin θ, −sin φ, cos φ cos θ), hence
  φ = asin(−b₃'_y) and θ = atan2(b₃'_x, b₃'_z). In hover both are zero;
- yaw: ``yaw='constant'`` holds ``yaw_rad`` (zero by default: the paper's Fig. 4 keeps ψ ≈ 0);
  ``yaw='tangent'`` points the nose along the horizontal velocity, ψ = atan2(v_e, v_n), with
  rate (v_n a_e − v_e a_n)/(v_n² + v_e²) (falls back to ``yaw_rad`` below 1 cm/s);
- Euler rates: roll/pitch rates by central differences (±1 ms) of the map above, the yaw rate
  analytic.

Time before 0 is allowed for the analytic curves (they are defined for all t); ``WaypointFile``
holds its first point before its first time and its last point after its last time.
"""

from __future__ import annotations

import csv
import io
import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pmpc_offboard.algorithm.layout import EULER, EULER_RATES, NX, POS, VEL
from pmpc_offboard.constants import GRAVITY_M_S2
from pmpc_offboard.errors import ConfigError, InputError

FloatArray = NDArray[np.float64]

#: [s] half step of the central difference giving the roll/pitch rates
_RATE_STEP_S = 1e-3
#: [m/s] below this horizontal speed 'tangent' yaw falls back to ``yaw_rad``
_TANGENT_MIN_SPEED_M_S = 1e-2

YAW_MODES = ("constant", "tangent")


@dataclass(frozen=True)
class ReferenceSample:
    """The reference at one instant (NED, SI)."""

    #: [m] NED position
    pos_ned_m: FloatArray
    #: [m/s] NED velocity
    vel_ned_m_s: FloatArray
    #: [m/s²] NED acceleration
    acc_ned_m_s2: FloatArray
    #: [rad] yaw ψ, wrapped to [−π, π)
    yaw_rad: float
    #: [rad/s] yaw rate ψ̇
    yaw_rate_rad_s: float


@runtime_checkable
class Reference(Protocol):
    """A reference trajectory (docs/INTERFACES.md)."""

    def sample(self, t_s: float) -> ReferenceSample:
        """Return the reference at time t_s (s)."""
        ...

    def target_states(self, t_s: ArrayLike) -> FloatArray:
        """Return the 12-state targets S^d (N, 12) at times t_s (N,) (s)."""
        ...


def _times(t_s: ArrayLike) -> FloatArray:
    t = np.atleast_1d(np.asarray(t_s, dtype=float))
    if t.ndim != 1:
        raise InputError(f"t_s must be a scalar or a 1-D array, got shape {t.shape}")
    if not np.isfinite(t).all():
        raise InputError("t_s contains non-finite values")
    return t


def _vec3(owner: str, name: str, value: Any) -> tuple[float, float, float]:
    try:
        v = tuple(float(c) for c in value)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{owner}.{name} must be 3 numbers, got {value!r}") from exc
    if len(v) != 3 or not all(math.isfinite(c) for c in v):
        raise ConfigError(f"{owner}.{name} must be 3 finite numbers, got {value!r}")
    return (v[0], v[1], v[2])


def _finite(owner: str, name: str, value: Any, *, positive: bool = False) -> None:
    ok = isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
    if not ok or (positive and value <= 0):
        kind = "a finite number > 0" if positive else "a finite number"
        raise ConfigError(f"{owner}.{name} must be {kind}, got {value!r}")


def _wrap(a: FloatArray) -> FloatArray:
    return np.asarray((a + math.pi) % (2.0 * math.pi) - math.pi)


def tilt_from_acceleration(
    acc_ned_m_s2: FloatArray, yaw_rad: FloatArray, gravity_m_s2: float = GRAVITY_M_S2
) -> tuple[FloatArray, FloatArray]:
    """Return (roll, pitch) (N,) in rad whose thrust direction gives NED accelerations (N, 3).

    Exact flatness map (module docstring) for ZYX Euler angles at the given yaw (N,).
    """
    f = np.array([0.0, 0.0, gravity_m_s2]) - acc_ned_m_s2
    norm = np.linalg.norm(f, axis=1)
    level = norm < 1e-9  # free fall: no thrust direction is needed, keep level
    b3 = np.where(
        level[:, None], np.array([0.0, 0.0, 1.0]), f / np.where(level, 1.0, norm)[:, None]
    )
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    bx = c * b3[:, 0] + s * b3[:, 1]
    by = -s * b3[:, 0] + c * b3[:, 1]
    roll = np.arcsin(np.clip(-by, -1.0, 1.0))
    pitch = np.arctan2(bx, b3[:, 2])
    return roll, pitch


@dataclass(frozen=True)
class _Trajectory:
    """Shared machinery: subclasses give analytic (pos, vel, acc) and the yaw mode."""

    def _pva(self, t: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        raise NotImplementedError

    def _yaw_mode(self) -> str:
        return "constant"

    def _yaw_const(self) -> float:
        return 0.0

    def _yaw(self, t: FloatArray, v: FloatArray, a: FloatArray) -> tuple[FloatArray, FloatArray]:
        n = t.shape[0]
        const = np.full(n, self._yaw_const())
        if self._yaw_mode() == "constant":
            return _wrap(const), np.zeros(n)
        speed2 = v[:, 0] ** 2 + v[:, 1] ** 2
        moving = speed2 > _TANGENT_MIN_SPEED_M_S**2
        yaw = np.where(moving, np.arctan2(v[:, 1], v[:, 0]), const)
        rate = np.where(
            moving, (v[:, 0] * a[:, 1] - v[:, 1] * a[:, 0]) / np.where(moving, speed2, 1.0), 0.0
        )
        return _wrap(yaw), rate

    def _angles(self, t: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        _, v, a = self._pva(t)
        yaw, yaw_rate = self._yaw(t, v, a)
        roll, pitch = tilt_from_acceleration(a, yaw)
        return roll, pitch, yaw, yaw_rate

    def sample(self, t_s: float) -> ReferenceSample:
        """Return the reference at time t_s (s)."""
        t = _times(t_s)
        if t.shape != (1,):
            raise InputError(f"sample takes one time, got shape {t.shape}")
        p, v, a = self._pva(t)
        yaw, rate = self._yaw(t, v, a)
        return ReferenceSample(p[0], v[0], a[0], float(yaw[0]), float(rate[0]))

    def target_states(self, t_s: ArrayLike) -> FloatArray:
        """Return S^d (N, 12): position, velocity, Euler angles and Euler rates at times t_s."""
        t = _times(t_s)
        n = t.shape[0]
        # one batched evaluation at t, t + h and t − h (the central difference of the tilt):
        # the same elementwise arithmetic as three calls, a third of the overhead per tick
        roll3, pitch3, yaw3, rate3 = self._angles(
            np.concatenate([t, t + _RATE_STEP_S, t - _RATE_STEP_S])
        )
        p, v, _ = self._pva(t)
        out = np.empty((n, NX))
        out[:, POS] = p
        out[:, VEL] = v
        out[:, EULER] = np.stack([roll3[:n], pitch3[:n], yaw3[:n]], axis=1)
        out[:, EULER_RATES] = np.stack(
            [
                (roll3[n : 2 * n] - roll3[2 * n :]) / (2 * _RATE_STEP_S),
                (pitch3[n : 2 * n] - pitch3[2 * n :]) / (2 * _RATE_STEP_S),
                rate3[:n],
            ],
            axis=1,
        )
        return out


#: The shared machinery for references defined in other modules (``path_reference``).
AnalyticTrajectory = _Trajectory


def _check_yaw(owner: str, yaw: str, yaw_rad: float, modes: Sequence[str] = YAW_MODES) -> None:
    if yaw not in modes:
        raise ConfigError(f"{owner}.yaw must be one of {tuple(modes)}, got {yaw!r}")
    _finite(owner, "yaw_rad", yaw_rad)


@dataclass(frozen=True)
class Helix(_Trajectory):
    """The paper's target trajectory, eq. (27), in NED with a configurable start altitude.

    Eq. (27) is written in the paper's z-up frame (x = 2 cos 0.05πt, y = 2 sin 0.05πt,
    z = 0.2 t); the frame map to NED (``sim_bridge.core.paper_frame.paper_to_ned_state``: x = x_p,
    y = −y_p, z = −z_p) gives x_n = c_n + r cos(ωt + φ₀), y_e = c_e − r sin(ωt + φ₀),
    z_d = z₀ − c·t: a circle of radius r = 2 m at ω = 0.05π rad/s (one turn in 40 s),
    counter-clockwise seen from above (north, then west), climbing at c = 0.2 m/s (z_d
    decreases: the altitude rises). ``center_ned_m`` = (c_n, c_e, z₀); the paper's experiment
    starts at z₀ = −1 m (1 m up).
    """

    radius_m: float = 2.0
    omega_rad_s: float = 0.05 * math.pi
    climb_m_s: float = 0.2
    center_ned_m: tuple[float, float, float] = (0.0, 0.0, -1.0)
    phase_rad: float = 0.0
    yaw: str = "constant"
    yaw_rad: float = 0.0

    def __post_init__(self) -> None:
        name = type(self).__name__
        _finite(name, "radius_m", self.radius_m, positive=True)
        _finite(name, "omega_rad_s", self.omega_rad_s)
        _finite(name, "climb_m_s", self.climb_m_s)
        _finite(name, "phase_rad", self.phase_rad)
        object.__setattr__(self, "center_ned_m", _vec3(name, "center_ned_m", self.center_ned_m))
        _check_yaw(name, self.yaw, self.yaw_rad)

    def _yaw_mode(self) -> str:
        return self.yaw

    def _yaw_const(self) -> float:
        return float(self.yaw_rad)

    def _pva(self, t: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        return _turn_pva(t, self.radius_m, self.omega_rad_s, self.climb_m_s,
                         self.center_ned_m, self.phase_rad, east_sign=-1.0)


def _turn_pva(
    t: FloatArray,
    r: float,
    w: float,
    climb: float,
    center: tuple[float, float, float],
    phase: float,
    east_sign: float,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Return (pos, vel, acc) (N, 3) of x_n = c_n + r cos φ, y_e = c_e ± r sin φ, z_d = z₀ − c t.

    φ = ωt + φ₀; ``east_sign`` +1 turns north → east (clockwise seen from above), −1 north →
    west (counter-clockwise).
    """
    cn, ce, z0 = center
    ph = w * t + phase
    cs, sn = np.cos(ph), np.sin(ph)
    zero = np.zeros_like(t)
    p = np.stack([cn + r * cs, ce + east_sign * r * sn, z0 - climb * t], axis=1)
    v = np.stack([-r * w * sn, east_sign * r * w * cs, np.full_like(t, -climb)], axis=1)
    a = np.stack([-r * w * w * cs, -east_sign * r * w * w * sn, zero], axis=1)
    return p, v, a


@dataclass(frozen=True)
class Circle(_Trajectory):
    """A level circle of ``radius_m`` at ``speed_m_s``, north → east (clockwise from above)."""

    radius_m: float = 2.0
    speed_m_s: float = 1.0
    center_ned_m: tuple[float, float, float] = (0.0, 0.0, -2.0)
    phase_rad: float = 0.0
    yaw: str = "constant"
    yaw_rad: float = 0.0

    def __post_init__(self) -> None:
        name = type(self).__name__
        _finite(name, "radius_m", self.radius_m, positive=True)
        _finite(name, "speed_m_s", self.speed_m_s, positive=True)
        _finite(name, "phase_rad", self.phase_rad)
        object.__setattr__(self, "center_ned_m", _vec3(name, "center_ned_m", self.center_ned_m))
        _check_yaw(name, self.yaw, self.yaw_rad)

    def _yaw_mode(self) -> str:
        return self.yaw

    def _yaw_const(self) -> float:
        return float(self.yaw_rad)

    def _pva(self, t: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        return _turn_pva(t, self.radius_m, self.speed_m_s / self.radius_m, 0.0,
                         self.center_ned_m, self.phase_rad, east_sign=1.0)


@dataclass(frozen=True)
class Figure8(_Trajectory):
    """A level figure-8 (Gerono lemniscate): x = a sin(ωt), y = (a/2) sin(2ωt) about the centre.

    Its speed a·ω·sqrt(cos²ωt + cos²2ωt) peaks at the crossing (t = 0, period 2π/ω), so
    ω = peak_speed / (a·sqrt 2); ``size_m`` = a is the half-length along north.
    """

    size_m: float = 3.0
    peak_speed_m_s: float = 2.0
    center_ned_m: tuple[float, float, float] = (0.0, 0.0, -2.0)
    yaw: str = "constant"
    yaw_rad: float = 0.0

    def __post_init__(self) -> None:
        name = type(self).__name__
        _finite(name, "size_m", self.size_m, positive=True)
        _finite(name, "peak_speed_m_s", self.peak_speed_m_s, positive=True)
        object.__setattr__(self, "center_ned_m", _vec3(name, "center_ned_m", self.center_ned_m))
        _check_yaw(name, self.yaw, self.yaw_rad)

    @property
    def omega_rad_s(self) -> float:
        """Return ω (rad/s) giving the configured peak speed."""
        return self.peak_speed_m_s / (self.size_m * math.sqrt(2.0))

    def _yaw_mode(self) -> str:
        return self.yaw

    def _yaw_const(self) -> float:
        return float(self.yaw_rad)

    def _pva(self, t: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        a, w = self.size_m, self.omega_rad_s
        cn, ce, cd = self.center_ned_m
        s1, c1 = np.sin(w * t), np.cos(w * t)
        s2, c2 = np.sin(2 * w * t), np.cos(2 * w * t)
        zero = np.zeros_like(t)
        p = np.stack([cn + a * s1, ce + 0.5 * a * s2, np.full_like(t, cd)], axis=1)
        v = np.stack([a * w * c1, a * w * c2, zero], axis=1)
        acc = np.stack([-a * w * w * s1, -2.0 * a * w * w * s2, zero], axis=1)
        return p, v, acc


@dataclass(frozen=True)
class Hover(_Trajectory):
    """Hold a fixed NED position and yaw."""

    pos_ned_m: tuple[float, float, float] = (0.0, 0.0, -1.0)
    yaw_rad: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "pos_ned_m", _vec3("Hover", "pos_ned_m", self.pos_ned_m))
        _finite("Hover", "yaw_rad", self.yaw_rad)

    def _yaw_const(self) -> float:
        return float(self.yaw_rad)

    def _pva(self, t: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        p = np.tile(np.array(self.pos_ned_m), (t.shape[0], 1))
        z = np.zeros_like(p)
        return p, z, z.copy()


@dataclass(frozen=True)
class Waypoint:
    """One row of a waypoint file: be at ``pos_ned_m`` at time ``t_s``."""

    #: [s] time of arrival
    t_s: float
    #: [m] NED position
    pos_ned_m: tuple[float, float, float]
    #: [rad] yaw at the waypoint (None: not given)
    yaw_rad: float | None = None

    def __post_init__(self) -> None:
        _finite("Waypoint", "t_s", self.t_s)
        object.__setattr__(self, "pos_ned_m", _vec3("Waypoint", "pos_ned_m", self.pos_ned_m))
        if self.yaw_rad is not None:
            _finite("Waypoint", "yaw_rad", self.yaw_rad)


def _quintic(tau: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Return s, ds/dτ, d²s/dτ² of the rest-to-rest quintic 10τ³ − 15τ⁴ + 6τ⁵."""
    t2 = tau * tau
    s = t2 * tau * (10.0 - 15.0 * tau + 6.0 * t2)
    ds = 30.0 * t2 * (1.0 - 2.0 * tau + t2)
    dds = 60.0 * tau * (1.0 - 3.0 * tau + 2.0 * t2)
    return s, ds, dds


@dataclass(frozen=True)
class WaypointFile(_Trajectory):
    """Timed waypoints joined rest-to-rest by quintics in time (stop-and-go, smooth acceleration).

    Velocity and acceleration are zero at each waypoint, continuous in between.
    ``rows`` come from ``parse_waypoint_csv`` (the file is read at the edge, not here).
    ``yaw='waypoints'`` interpolates the rows' yaws along the shortest arc (rows without yaw use
    ``yaw_rad``); 'constant' and 'tangent' as for the other references.
    """

    rows: tuple[Waypoint, ...] = field(default_factory=tuple)
    yaw: str = "waypoints"
    yaw_rad: float = 0.0

    def __post_init__(self) -> None:
        rows = tuple(self.rows)
        if not rows or not all(isinstance(r, Waypoint) for r in rows):
            raise ConfigError("WaypointFile.rows must be a non-empty sequence of Waypoint")
        times = [r.t_s for r in rows]
        if any(b <= a for a, b in itertools.pairwise(times)):
            raise ConfigError(f"WaypointFile.rows: times must increase strictly, got {times}")
        object.__setattr__(self, "rows", rows)
        _check_yaw("WaypointFile", self.yaw, self.yaw_rad, (*YAW_MODES, "waypoints"))

    @property
    def end_t_s(self) -> float:
        """Return the time (s) of the last waypoint."""
        return self.rows[-1].t_s

    def _yaw_mode(self) -> str:
        return self.yaw

    def _yaw_const(self) -> float:
        return float(self.yaw_rad)

    def _segments(
        self, t: FloatArray
    ) -> tuple[NDArray[np.intp], FloatArray, FloatArray, FloatArray]:
        times = np.array([r.t_s for r in self.rows])
        if times.size == 1:
            return np.zeros(t.shape, dtype=int), np.zeros_like(t), np.ones_like(t), times
        k = np.clip(np.searchsorted(times, t, side="right") - 1, 0, times.size - 2)
        dur = times[k + 1] - times[k]
        tau = np.clip((t - times[k]) / dur, 0.0, 1.0)
        return k, tau, dur, times

    def _pva(self, t: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        pts = np.array([r.pos_ned_m for r in self.rows])
        k, tau, dur, times = self._segments(t)
        if times.size == 1:
            p = np.tile(pts[0], (t.shape[0], 1))
            return p, np.zeros_like(p), np.zeros_like(p)
        s, ds, dds = _quintic(tau)
        d = pts[k + 1] - pts[k]
        p = pts[k] + s[:, None] * d
        v = (ds / dur)[:, None] * d
        a = (dds / (dur * dur))[:, None] * d
        return p, v, a

    def _yaw(self, t: FloatArray, v: FloatArray, a: FloatArray) -> tuple[FloatArray, FloatArray]:
        if self.yaw != "waypoints":
            return super()._yaw(t, v, a)
        yaws = np.array([self.yaw_rad if r.yaw_rad is None else r.yaw_rad for r in self.rows])
        k, tau, dur, times = self._segments(t)
        if times.size == 1:
            return _wrap(np.full(t.shape, yaws[0])), np.zeros_like(t)
        s, ds, _ = _quintic(tau)
        dy = _wrap(yaws[k + 1] - yaws[k])
        return _wrap(yaws[k] + s * dy), ds / dur * dy


_CSV_COLUMNS = ("t_s", "x_n_m", "y_e_m", "z_d_m", "yaw_rad")


def parse_waypoint_csv(text: str) -> list[Waypoint]:
    """Return the waypoints of CSV text: ``t_s, x_n_m, y_e_m, z_d_m[, yaw_rad]`` per row.

    Blank lines and lines starting with '#' are skipped; an optional header row naming those
    columns (in that order) is accepted. Errors raise ``InputError`` with the line number.
    """
    rows: list[Waypoint] = []
    reader = csv.reader(io.StringIO(text))
    header_allowed = True
    for cells in reader:
        line = reader.line_num
        cells = [c.strip() for c in cells]
        if not cells or all(not c for c in cells) or cells[0].startswith("#"):
            continue
        if header_allowed and not _is_number(cells[0]):
            if tuple(cells) != _CSV_COLUMNS[: len(cells)] or len(cells) < 4:
                raise InputError(
                    f"waypoint CSV line {line}: header must be {', '.join(_CSV_COLUMNS[:4])}"
                    f"[, yaw_rad], got {', '.join(cells)}"
                )
            header_allowed = False
            continue
        header_allowed = False
        if len(cells) not in (4, 5):
            raise InputError(f"waypoint CSV line {line}: expected 4 or 5 columns, got {len(cells)}")
        try:
            vals = [float(c) for c in cells]
        except ValueError as exc:
            raise InputError(f"waypoint CSV line {line}: not a number in {cells}") from exc
        if not all(math.isfinite(v) for v in vals):
            raise InputError(f"waypoint CSV line {line}: non-finite value in {cells}")
        if rows and vals[0] <= rows[-1].t_s:
            raise InputError(
                f"waypoint CSV line {line}: time {vals[0]} s does not increase "
                f"(previous {rows[-1].t_s} s)"
            )
        rows.append(
            Waypoint(vals[0], (vals[1], vals[2], vals[3]), vals[4] if len(vals) == 5 else None)
        )
    if not rows:
        raise InputError("waypoint CSV: no waypoints")
    return rows


def _is_number(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True


def _waypoints(
    rows: Sequence[Waypoint] | None = None, csv_text: str | None = None, **kw: Any
) -> WaypointFile:
    if (rows is None) == (csv_text is None):
        raise ConfigError("reference 'waypoints' needs exactly one of rows=... or csv_text=...")
    parsed = parse_waypoint_csv(csv_text) if csv_text is not None else list(rows or ())
    return WaypointFile(tuple(parsed), **kw)


_FACTORIES: dict[str, Callable[..., _Trajectory]] = {
    "helix": Helix,
    "hover": Hover,
    "circle": Circle,
    "figure8": Figure8,
    "waypoints": _waypoints,
}


def reference_names() -> tuple[str, ...]:
    """Return the names ``reference_from_name`` accepts."""
    return tuple(_FACTORIES)


def reference_from_name(name: str, **params: Any) -> Reference:
    """Return the reference called ``name`` built with ``params`` (e.g. a TOML table).

    Names: 'helix' (eq. 27), 'hover', 'circle', 'figure8' ('figure-8' too), 'waypoints'
    (rows=... or csv_text=...). Sequences (TOML arrays) are accepted for 3-vectors.
    """
    key = name.strip().lower().replace("-", "").replace("_", "")
    if key not in _FACTORIES:
        raise ConfigError(f"reference: unknown name {name!r}; known: {', '.join(_FACTORIES)}")
    try:
        return _FACTORIES[key](**params)
    except TypeError as exc:
        raise ConfigError(f"reference {name!r}: bad parameters {sorted(params)}: {exc}") from exc
