"""Scenarios: time-scheduled changes of the true dynamics, disturbances, wind and a battery.

The paper (Qi et al., Processes 2023, 11, 1706, Sec. 4) changes the dynamics in flight and adds
an external disturbance at t = 20 s without saying how; the ``paper`` scenario names it: at
t = 10 s the mass rises by 30 % (payload) and rotor 1 loses 15 % thrust, at t = 20 s a 0.25 N push
along north acts for 0.5 s.

A ``Scenario`` is pure and steppable. ``conditions(t_s)`` returns the true parameters
(``airframe.TrueParams``) and the disturbance (``airframe.Disturbance``) at time t; it is
deterministic for a given seed. The only state is the battery, advanced explicitly by
``step_battery(dt_s, total_thrust_n)``; its loaded voltage sets ``TrueParams.battery_scale``,
which lowers the reachable rotor speed, so the hover thrust drifts as on a real vehicle.

Events (each sets a value from its time on; later events override earlier ones):
``MassChange`` (factor on the nominal mass), ``RotorEfficiencyChange`` (one rotor, PX4 number
1..4), ``CogShift`` (FRD offset), ``InertiaChange`` (factors on the nominal I_x, I_y, I_z);
``Impulse`` adds a force (NED) and torque (FRD) during [t_s, t_s + duration_s).
"""

from __future__ import annotations

import bisect
import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from typing import Any, Final

import numpy as np

from pmpc_offboard.errors import ConfigError, InputError
from sim_bridge.core.airframe import NO_DISTURBANCE, Airframe, Disturbance, TrueParams

Vec3 = tuple[float, float, float]

#: Quantum of the battery scale handed to the plant: new ``TrueParams`` only when it moves.
BATTERY_SCALE_QUANTUM: Final = 1e-4
_MIN_BATTERY_SCALE: Final = 0.3
#: [s] sample period of the wind field (linear interpolation between samples).
_WIND_GRID_S: Final = 0.01


def _finite(owner: str, name: str, v: Any) -> float:
    try:
        f = float(v)
    except (TypeError, ValueError) as err:
        raise ConfigError(f"{owner}.{name} must be a number, got {v!r}") from err
    if not math.isfinite(f):
        raise ConfigError(f"{owner}.{name} must be finite, got {v!r}")
    return f


def _vec3(owner: str, name: str, v: Any) -> Vec3:
    try:
        items = [float(e) for e in v]
    except (TypeError, ValueError) as err:
        raise ConfigError(f"{owner}.{name} must be 3 numbers, got {v!r}") from err
    if len(items) != 3 or not all(math.isfinite(e) for e in items):
        raise ConfigError(f"{owner}.{name} must be 3 finite numbers, got {v!r}")
    return (items[0], items[1], items[2])


def _time(owner: str, v: Any) -> float:
    t = _finite(owner, "t_s", v)
    if t < 0.0:
        raise ConfigError(f"{owner}.t_s must be >= 0, got {t}")
    return t


# -- events ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class MassChange:
    """From ``t_s`` [s] the true mass is ``factor`` × the nominal mass (payload pick-up/drop)."""

    t_s: float
    factor: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "t_s", _time("MassChange", self.t_s))
        f = _finite("MassChange", "factor", self.factor)
        if not 0.1 <= f <= 10.0:
            raise ConfigError(f"MassChange.factor must be in [0.1, 10], got {f}")
        object.__setattr__(self, "factor", f)


@dataclass(frozen=True)
class RotorEfficiencyChange:
    """From ``t_s`` [s] rotor ``rotor`` (PX4 number 1..4) gives ``efficiency`` ∈ [0, 1] thrust."""

    t_s: float
    rotor: int
    efficiency: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "t_s", _time("RotorEfficiencyChange", self.t_s))
        if isinstance(self.rotor, bool) or not isinstance(self.rotor, int | np.integer):
            raise ConfigError(
                f"RotorEfficiencyChange.rotor must be an int 1..4, got {self.rotor!r}"
            )
        if not 1 <= int(self.rotor) <= 4:
            raise ConfigError(f"RotorEfficiencyChange.rotor must be 1..4, got {self.rotor}")
        object.__setattr__(self, "rotor", int(self.rotor))
        e = _finite("RotorEfficiencyChange", "efficiency", self.efficiency)
        if not 0.0 <= e <= 1.0:
            raise ConfigError(f"RotorEfficiencyChange.efficiency must be in [0, 1], got {e}")
        object.__setattr__(self, "efficiency", e)


@dataclass(frozen=True)
class CogShift:
    """From ``t_s`` [s] the centre of gravity sits at ``offset_frd_m`` [m] from the centre."""

    t_s: float
    offset_frd_m: Vec3

    def __post_init__(self) -> None:
        object.__setattr__(self, "t_s", _time("CogShift", self.t_s))
        off = _vec3("CogShift", "offset_frd_m", self.offset_frd_m)
        if any(abs(v) > 0.1 for v in off):
            raise ConfigError(f"CogShift.offset_frd_m must be within ±0.1 m, got {off}")
        object.__setattr__(self, "offset_frd_m", off)


@dataclass(frozen=True)
class InertiaChange:
    """From ``t_s`` [s] the moments are ``factor`` × the nominal (I_x, I_y, I_z)."""

    t_s: float
    factor: Vec3

    def __post_init__(self) -> None:
        object.__setattr__(self, "t_s", _time("InertiaChange", self.t_s))
        f = _vec3("InertiaChange", "factor", self.factor)
        if any(not 0.1 <= v <= 10.0 for v in f):
            raise ConfigError(f"InertiaChange.factor must be in [0.1, 10], got {f}")
        object.__setattr__(self, "factor", f)


@dataclass(frozen=True)
class Impulse:
    """A force [N, NED] and torque [N m, FRD] acting during [t_s, t_s + duration_s)."""

    t_s: float
    duration_s: float
    force_ned_n: Vec3 = (0.0, 0.0, 0.0)
    torque_frd_n_m: Vec3 = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        object.__setattr__(self, "t_s", _time("Impulse", self.t_s))
        d = _finite("Impulse", "duration_s", self.duration_s)
        if d <= 0.0:
            raise ConfigError(f"Impulse.duration_s must be > 0, got {d}")
        object.__setattr__(self, "duration_s", d)
        f = _vec3("Impulse", "force_ned_n", self.force_ned_n)
        tq = _vec3("Impulse", "torque_frd_n_m", self.torque_frd_n_m)
        if any(abs(v) > 100.0 for v in f) or any(abs(v) > 10.0 for v in tq):
            raise ConfigError("Impulse force beyond ±100 N or torque beyond ±10 N m")
        object.__setattr__(self, "force_ned_n", f)
        object.__setattr__(self, "torque_frd_n_m", tq)

    def active(self, t_s: float) -> bool:
        """Return True while the impulse acts at time ``t_s`` [s]."""
        return self.t_s <= t_s < self.t_s + self.duration_s


Event = MassChange | RotorEfficiencyChange | CogShift | InertiaChange | Impulse
_EVENT_TYPES: Final[dict[str, type]] = {
    "mass": MassChange,
    "rotor_efficiency": RotorEfficiencyChange,
    "cog_shift": CogShift,
    "inertia": InertiaChange,
    "impulse": Impulse,
}


# -- wind ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Wind:
    """Constant wind plus a seeded Dryden-like gust, both in NED [m/s] (air velocity over ground).

    The gust on each axis is a sum of ``n_components`` sines at log-spaced frequencies in
    [0.05, 10] rad/s with amplitudes from the Dryden longitudinal spectrum
    Φ(Ω) ∝ 1 / (1 + (L Ω / V)²) (L = ``gust_length_m``, V = ``airspeed_m_s``) and random phases
    from the scenario seed, scaled so its RMS is ``gust_rms_m_s``. Both parts ramp in linearly
    over ``ramp_s`` from ``start_s``. A sum of sines is evaluable at any t, so ``conditions``
    stays a pure function of time.
    """

    mean_ned_m_s: Vec3 = (0.0, 0.0, 0.0)
    gust_rms_m_s: Vec3 = (0.0, 0.0, 0.0)
    gust_length_m: float = 50.0
    airspeed_m_s: float = 5.0
    start_s: float = 0.0
    ramp_s: float = 1.0
    n_components: int = 12

    def __post_init__(self) -> None:
        object.__setattr__(self, "mean_ned_m_s", _vec3("Wind", "mean_ned_m_s", self.mean_ned_m_s))
        rms = _vec3("Wind", "gust_rms_m_s", self.gust_rms_m_s)
        if any(v < 0.0 for v in rms):
            raise ConfigError(f"Wind.gust_rms_m_s must be >= 0, got {rms}")
        object.__setattr__(self, "gust_rms_m_s", rms)
        if any(abs(v) > 30.0 for v in self.mean_ned_m_s) or any(v > 15.0 for v in rms):
            raise ConfigError("Wind.mean_ned_m_s beyond ±30 m/s or gust_rms_m_s beyond 15 m/s")
        for name in ("gust_length_m", "airspeed_m_s"):
            v = _finite("Wind", name, getattr(self, name))
            if v <= 0.0:
                raise ConfigError(f"Wind.{name} must be > 0, got {v}")
            object.__setattr__(self, name, v)
        for name in ("start_s", "ramp_s"):
            v = _finite("Wind", name, getattr(self, name))
            if v < 0.0:
                raise ConfigError(f"Wind.{name} must be >= 0, got {v}")
            object.__setattr__(self, name, v)
        n = self.n_components
        if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= 200:
            raise ConfigError(f"Wind.n_components must be an int in [1, 200], got {n!r}")


class _WindField:
    """The evaluable wind of one ``Wind`` and seed."""

    def __init__(self, wind: Wind, seed: int) -> None:
        self.wind = wind
        rng = np.random.default_rng(seed)
        freqs = np.geomspace(0.05, 10.0, wind.n_components)
        d_omega = np.gradient(freqs)
        corner = wind.airspeed_m_s / wind.gust_length_m
        psd = d_omega / (1.0 + (freqs / corner) ** 2)
        unit_amp = np.sqrt(2.0 * psd / psd.sum())  # Σ a²/2 = 1: unit RMS
        self._axes: list[list[tuple[float, float, float]]] = []
        for rms in wind.gust_rms_m_s:
            phases = rng.uniform(0.0, 2.0 * math.pi, wind.n_components)
            self._axes.append(
                [
                    (float(rms * a), float(w), float(ph))
                    for a, w, ph in zip(unit_amp, freqs, phases, strict=True)
                    if rms > 0.0
                ]
            )

        self._k = -(2**62)
        self._w0: Vec3 = (0.0, 0.0, 0.0)
        self._w1: Vec3 = (0.0, 0.0, 0.0)

    def exact(self, t_s: float) -> Vec3:
        """Return the wind [m/s, NED] at ``t_s`` [s] from the sum of sines itself."""
        w = self.wind
        if t_s < w.start_s:
            return (0.0, 0.0, 0.0)
        ramp = 1.0 if w.ramp_s == 0.0 else min(1.0, (t_s - w.start_s) / w.ramp_s)
        out = []
        for mean, comps in zip(w.mean_ned_m_s, self._axes, strict=True):
            gust = 0.0
            for a, om, ph in comps:
                gust += a * math.sin(om * t_s + ph)
            out.append(ramp * (mean + gust))
        return (out[0], out[1], out[2])

    def at(self, t_s: float) -> Vec3:
        """Return the wind [m/s, NED] at ``t_s`` [s], linear between 100 Hz samples of ``exact``.

        The gusts' highest frequency is 10 rad/s, so the interpolation error is below 0.2 %;
        it keeps a 1 kHz caller from evaluating dozens of sines per step. Pure in t.
        """
        h = _WIND_GRID_S
        k = math.floor(t_s / h)
        if k != self._k:
            self._w0 = self._w1 if k == self._k + 1 else self.exact(k * h)
            self._w1 = self.exact((k + 1) * h)
            self._k = k
        a = t_s / h - k
        w0, w1 = self._w0, self._w1
        return (
            w0[0] + a * (w1[0] - w0[0]),
            w0[1] + a * (w1[1] - w0[1]),
            w0[2] + a * (w1[2] - w0[2]),
        )


# -- battery ---------------------------------------------------------------------------------
#: LiPo open-circuit voltage per cell [V] against state of charge (piecewise linear).
_LIPO_OCV: Final = ((0.0, 3.30), (0.1, 3.60), (0.2, 3.70), (0.5, 3.80), (0.8, 3.95), (1.0, 4.20))


@dataclass(frozen=True)
class Battery:
    """A LiPo pack: V = cells · OCV(SoC) − I R, with current I = I_idle + k · total thrust.

    ``battery_scale`` = V / (cells · 4.2 V), clipped to [0.3, 1]: motor speed scales with
    voltage (ω_max ∝ K_v V), so thrust at full command falls as the pack sags and drains.
    Defaults: a 1S 250 mAh pack; hover (0.68 N) draws ≈ 2.3 A and sags ≈ 4 % at once, then
    drains ≈ 15 % of capacity per minute.
    """

    cells: int = 1
    capacity_mah: float = 250.0
    internal_resistance_ohm: float = 0.08
    current_per_thrust_a_n: float = 3.0
    idle_current_a: float = 0.2
    initial_soc: float = 1.0

    def __post_init__(self) -> None:
        c = self.cells
        if isinstance(c, bool) or not isinstance(c, int) or not 1 <= c <= 12:
            raise ConfigError(f"Battery.cells must be an int in [1, 12], got {self.cells!r}")
        for name in ("capacity_mah",):
            v = _finite("Battery", name, getattr(self, name))
            if v <= 0.0:
                raise ConfigError(f"Battery.{name} must be > 0, got {v}")
            object.__setattr__(self, name, v)
        for name in ("internal_resistance_ohm", "current_per_thrust_a_n", "idle_current_a"):
            v = _finite("Battery", name, getattr(self, name))
            if v < 0.0:
                raise ConfigError(f"Battery.{name} must be >= 0, got {v}")
            object.__setattr__(self, name, v)
        soc = _finite("Battery", "initial_soc", self.initial_soc)
        if not 0.0 <= soc <= 1.0:
            raise ConfigError(f"Battery.initial_soc must be in [0, 1], got {soc}")
        object.__setattr__(self, "initial_soc", soc)

    @property
    def full_voltage_v(self) -> float:
        """Return the unloaded voltage [V] of a full pack."""
        return self.cells * _LIPO_OCV[-1][1]

    def open_circuit_voltage_v(self, soc: float) -> float:
        """Return the unloaded pack voltage [V] at state of charge ``soc`` ∈ [0, 1]."""
        s = min(1.0, max(0.0, soc))
        for (s0, v0), (s1, v1) in itertools.pairwise(_LIPO_OCV):
            if s <= s1:
                return self.cells * (v0 + (v1 - v0) * (s - s0) / (s1 - s0))
        return self.cells * _LIPO_OCV[-1][1]


# -- scenario --------------------------------------------------------------------------------
@dataclass(frozen=True)
class Conditions:
    """What the plant sees at one time: true parameters and external disturbance."""

    params: TrueParams
    disturbance: Disturbance = field(default=NO_DISTURBANCE)


_CHANGE_TYPES: Final = (MassChange, RotorEfficiencyChange, CogShift, InertiaChange)


class Scenario:
    """A named, seeded schedule of dynamics changes, impulses, wind and battery (pure)."""

    def __init__(
        self,
        name: str = "custom",
        events: Sequence[Event] = (),
        wind: Wind | None = None,
        battery: Battery | None = None,
        seed: int = 0,
        nominal: TrueParams | None = None,
    ) -> None:
        if not isinstance(name, str) or not name:
            raise ConfigError(f"Scenario.name must be a non-empty string, got {name!r}")
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
            raise ConfigError(f"Scenario.seed must be an int >= 0, got {seed!r}")
        for i, ev in enumerate(events):
            if not isinstance(ev, (*_CHANGE_TYPES, Impulse)):
                raise ConfigError(f"Scenario.events[{i}] is not an event: {ev!r}")
        self.name = name
        self.seed = int(seed)
        self.wind = wind
        self.battery = battery
        if nominal is not None and not isinstance(nominal, TrueParams):
            raise ConfigError(f"Scenario.nominal must be a TrueParams, got {nominal!r}")
        self.nominal = nominal if nominal is not None else TrueParams.nominal(Airframe())
        # stable sort by time: events at the same time apply in the order given
        self.events: tuple[Event, ...] = tuple(sorted(events, key=lambda e: e.t_s))
        self._impulses = tuple(e for e in self.events if isinstance(e, Impulse))
        changes = [e for e in self.events if isinstance(e, _CHANGE_TYPES)]
        self._change_times: list[float] = []
        self._segments: list[TrueParams] = [self.nominal]
        p = self.nominal
        for ev in changes:
            p = self._apply(p, ev)
            if self._change_times and self._change_times[-1] == ev.t_s:
                self._segments[-1] = p
            else:
                self._change_times.append(ev.t_s)
                self._segments.append(p)
        self._wind = _WindField(wind, self.seed) if wind is not None else None
        self._cache_key: tuple[int, float] = (-1, -1.0)
        self._cache_params = self.nominal
        self.reset()

    def _apply(self, p: TrueParams, ev: Event) -> TrueParams:
        n = self.nominal
        if isinstance(ev, MassChange):
            return _replace(p, mass_kg=n.mass_kg * ev.factor)
        if isinstance(ev, RotorEfficiencyChange):
            eff = list(p.rotor_efficiency)
            eff[ev.rotor - 1] = ev.efficiency
            return _replace(p, rotor_efficiency=tuple(eff))
        if isinstance(ev, CogShift):
            return _replace(p, cog_offset_frd_m=ev.offset_frd_m)
        if isinstance(ev, InertiaChange):
            inertia = tuple(i * f for i, f in zip(n.inertia_kg_m2, ev.factor, strict=True))
            return _replace(p, inertia_kg_m2=inertia)
        raise ConfigError(f"not a dynamics change: {ev!r}")  # pragma: no cover

    # -- battery ---------------------------------------------------------------------------
    def reset(self) -> None:
        """Return the battery to its initial charge (events and wind are functions of time)."""
        self._soc = self.battery.initial_soc if self.battery is not None else 1.0
        self._current_a = 0.0
        self._voltage_v = (
            self.battery.open_circuit_voltage_v(self._soc) if self.battery is not None else 0.0
        )

    def step_battery(self, dt_s: float, total_thrust_n: float) -> None:
        """Advance the battery by ``dt_s`` [s] under the collective thrust [N] of that interval."""
        if not (math.isfinite(dt_s) and dt_s >= 0.0):
            raise InputError(f"step_battery dt_s must be finite and >= 0, got {dt_s!r}")
        if not (math.isfinite(total_thrust_n) and total_thrust_n >= 0.0):
            raise InputError(
                f"step_battery total_thrust_n must be finite and >= 0, got {total_thrust_n!r}"
            )
        b = self.battery
        if b is None:
            return
        current = b.idle_current_a + b.current_per_thrust_a_n * total_thrust_n
        self._soc = max(0.0, self._soc - current * dt_s / (b.capacity_mah * 3.6))
        self._current_a = current
        sag_v = current * b.internal_resistance_ohm
        self._voltage_v = max(0.0, b.open_circuit_voltage_v(self._soc) - sag_v)

    @property
    def battery_soc(self) -> float:
        """Return the state of charge ∈ [0, 1] (1 without a battery model)."""
        return self._soc

    @property
    def battery_voltage_v(self) -> float:
        """Return the loaded pack voltage [V] (0 without a battery model)."""
        return self._voltage_v

    @property
    def battery_current_a(self) -> float:
        """Return the pack current [A] of the last ``step_battery`` (0 before)."""
        return self._current_a

    @property
    def battery_scale(self) -> float:
        """Return V / V_full ∈ [0.3, 1], the factor on the reachable rotor speed (1: no battery)."""
        if self.battery is None:
            return 1.0
        s = self._voltage_v / self.battery.full_voltage_v
        return min(1.0, max(_MIN_BATTERY_SCALE, s))

    # -- conditions ------------------------------------------------------------------------
    @property
    def change_times_s(self) -> tuple[float, ...]:
        """Return the times [s] at which the true dynamics change."""
        return tuple(self._change_times)

    def params_at(self, t_s: float) -> TrueParams:
        """Return the true parameters at ``t_s`` [s] with the current battery scale."""
        if not math.isfinite(t_s):
            raise InputError(f"t_s must be finite, got {t_s!r}")
        seg = bisect.bisect_right(self._change_times, t_s)
        q = BATTERY_SCALE_QUANTUM
        scale = min(1.0, round(self.battery_scale / q) * q)
        key = (seg, scale)
        if key != self._cache_key:
            base = self._segments[seg]
            self._cache_params = base if scale == 1.0 else _replace(base, battery_scale=scale)
            self._cache_key = key
        return self._cache_params

    def disturbance_at(self, t_s: float) -> Disturbance:
        """Return the external disturbance at ``t_s`` [s]: active impulses plus wind."""
        if not math.isfinite(t_s):
            raise InputError(f"t_s must be finite, got {t_s!r}")
        active = [e for e in self._impulses if e.active(t_s)]
        if not active and self._wind is None:
            return NO_DISTURBANCE
        fx = fy = fz = tx = ty = tz = 0.0
        for e in active:
            fx += e.force_ned_n[0]
            fy += e.force_ned_n[1]
            fz += e.force_ned_n[2]
            tx += e.torque_frd_n_m[0]
            ty += e.torque_frd_n_m[1]
            tz += e.torque_frd_n_m[2]
        wind = self._wind.at(t_s) if self._wind is not None else (0.0, 0.0, 0.0)
        # every term is a sum of validated finite numbers and sines: skip re-validation
        return Disturbance.unchecked((fx, fy, fz), (tx, ty, tz), wind)

    def conditions(self, t_s: float) -> Conditions:
        """Return the true parameters and disturbance at ``t_s`` [s] (deterministic per seed)."""
        return Conditions(params=self.params_at(t_s), disturbance=self.disturbance_at(t_s))

    def describe(self) -> list[str]:
        """Return one human-readable line per scheduled item."""
        lines = [f"scenario {self.name!r} (seed {self.seed})"]
        lines += [f"  {e!r}" for e in self.events]
        if self.wind is not None:
            lines.append(f"  {self.wind!r}")
        if self.battery is not None:
            lines.append(f"  {self.battery!r}")
        return lines


def _replace(p: TrueParams, **changes: Any) -> TrueParams:
    values = {f.name: getattr(p, f.name) for f in fields(p)}
    values.update(changes)
    return TrueParams(**values)


# -- named scenarios and TOML tables ---------------------------------------------------------
SCENARIO_NAMES: Final = ("nominal", "paper", "wind", "payload", "rotor_loss", "battery")


def named_scenario(name: str, seed: int = 0, airframe: Airframe | None = None) -> Scenario:
    """Return a built-in scenario.

    - ``nominal``: nothing changes;
    - ``paper`` (Sec. 4): t = 10 s mass ×1.3 and rotor 1 efficiency 0.85; t = 20 s a 0.25 N north
      push for 0.5 s;
    - ``wind``: a 1.5 m/s mean wind blowing toward north-east (1.2 N, 0.9 E) ramped in over 2 s,
      with 0.6 m/s horizontal and 0.2 m/s vertical RMS gusts;
    - ``payload``: t = 10 s mass ×1.3 hung 5 mm forward and 10 mm below, inertia ×1.15;
    - ``rotor_loss``: t = 10 s rotor 1 efficiency 0.85;
    - ``battery``: a small 1S 150 mAh pack that sags and drains (hover thrust drifts up).
    """
    nominal = TrueParams.nominal(airframe if airframe is not None else Airframe())
    events: list[Event] = []
    wind: Wind | None = None
    battery: Battery | None = None
    if name == "nominal":
        pass
    elif name == "paper":
        events = [
            MassChange(t_s=10.0, factor=1.3),
            RotorEfficiencyChange(t_s=10.0, rotor=1, efficiency=0.85),
            Impulse(t_s=20.0, duration_s=0.5, force_ned_n=(0.25, 0.0, 0.0)),
        ]
    elif name == "wind":
        wind = Wind(mean_ned_m_s=(1.2, 0.9, 0.0), gust_rms_m_s=(0.6, 0.6, 0.2), ramp_s=2.0)
    elif name == "payload":
        events = [
            MassChange(t_s=10.0, factor=1.3),
            CogShift(t_s=10.0, offset_frd_m=(0.005, 0.0, 0.01)),
            InertiaChange(t_s=10.0, factor=(1.15, 1.15, 1.15)),
        ]
    elif name == "rotor_loss":
        events = [RotorEfficiencyChange(t_s=10.0, rotor=1, efficiency=0.85)]
    elif name == "battery":
        battery = Battery(capacity_mah=150.0)
    else:
        raise ConfigError(f"scenario name {name!r} unknown; choose one of {SCENARIO_NAMES}")
    return Scenario(name, events, wind=wind, battery=battery, seed=seed, nominal=nominal)


def _build(cls: type, table: Any, where: str, skip: tuple[str, ...] = ()) -> Any:
    if not isinstance(table, Mapping):
        raise ConfigError(f"{where} must be a table, got {table!r}")
    allowed = {f.name for f in fields(cls)}
    kwargs = {}
    for key, value in table.items():
        if key in skip:
            continue
        if key not in allowed:
            raise ConfigError(f"{where}.{key}: unknown key; allowed: {sorted(allowed)}")
        kwargs[key] = value
    try:
        return cls(**kwargs)
    except TypeError as err:
        raise ConfigError(f"{where}: {err}") from err
    except ConfigError as err:
        raise ConfigError(f"{where}: {err}") from err


def scenario_from_dict(d: Mapping[str, Any], airframe: Airframe | None = None) -> Scenario:
    """Return the scenario described by a TOML table.

    Keys: ``name`` (str), ``seed`` (int), ``base`` (a named scenario to extend), ``events``
    (array of tables with ``type`` = mass | rotor_efficiency | cog_shift | inertia | impulse and
    that event's fields), ``wind`` (table of ``Wind`` fields), ``battery`` (table of
    ``Battery`` fields). Unknown keys or bad values raise ``ConfigError`` naming the key.
    """
    if not isinstance(d, Mapping):
        raise ConfigError(f"scenario must be a table, got {d!r}")
    allowed = {"name", "seed", "base", "events", "wind", "battery"}
    for key in d:
        if key not in allowed:
            raise ConfigError(f"scenario.{key}: unknown key; allowed: {sorted(allowed)}")
    seed = d.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ConfigError(f"scenario.seed must be an int >= 0, got {seed!r}")
    events: list[Event] = []
    wind: Wind | None = None
    battery: Battery | None = None
    name = d.get("name", d.get("base", "custom"))
    if not isinstance(name, str) or not name:
        raise ConfigError(f"scenario.name must be a non-empty string, got {name!r}")
    if "base" in d:
        if not isinstance(d["base"], str):
            raise ConfigError(f"scenario.base must be a scenario name, got {d['base']!r}")
        try:
            base = named_scenario(d["base"], seed=seed, airframe=airframe)
        except ConfigError as err:
            raise ConfigError(f"scenario.base: {err}") from err
        events, wind, battery = list(base.events), base.wind, base.battery
    raw_events = d.get("events", [])
    if not isinstance(raw_events, Sequence) or isinstance(raw_events, str):
        raise ConfigError(f"scenario.events must be an array of tables, got {raw_events!r}")
    for i, ev in enumerate(raw_events):
        where = f"scenario.events[{i}]"
        if not isinstance(ev, Mapping) or "type" not in ev:
            raise ConfigError(f"{where} must be a table with a 'type' key, got {ev!r}")
        kind = ev["type"]
        if kind not in _EVENT_TYPES:
            raise ConfigError(
                f"{where}.type {kind!r} unknown; choose one of {sorted(_EVENT_TYPES)}"
            )
        events.append(_build(_EVENT_TYPES[kind], ev, where, skip=("type",)))
    if "wind" in d:
        wind = _build(Wind, d["wind"], "scenario.wind")
    if "battery" in d:
        battery = _build(Battery, d["battery"], "scenario.battery")
    nominal = TrueParams.nominal(airframe if airframe is not None else Airframe())
    return Scenario(name, events, wind=wind, battery=battery, seed=seed, nominal=nominal)
