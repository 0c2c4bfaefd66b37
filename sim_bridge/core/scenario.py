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

Events (``scenario_events``; each sets a value from its time on, later events override earlier
ones): ``MassChange``, ``RotorEfficiencyChange``, ``CogShift``, ``InertiaChange``, ``Impulse``.
Wind and battery are ``environment``'s.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from typing import Any, Final

import numpy as np

from pmpc_offboard.errors import ConfigError, InputError
from sim_bridge.core.airframe import NO_DISTURBANCE, Airframe, Disturbance, TrueParams
from sim_bridge.core.environment import Battery, Wind, WindField
from sim_bridge.core.scenario_events import (
    CHANGE_TYPES,
    EVENT_TYPES,
    CogShift,
    Event,
    Impulse,
    InertiaChange,
    MassChange,
    RotorEfficiencyChange,
)

#: Quantum of the battery scale handed to the plant: new ``TrueParams`` only when it moves.
BATTERY_SCALE_QUANTUM: Final = 1e-4
_MIN_BATTERY_SCALE: Final = 0.3


@dataclass(frozen=True)
class Conditions:
    """What the plant sees at one time: true parameters and external disturbance."""

    params: TrueParams
    disturbance: Disturbance = field(default=NO_DISTURBANCE)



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
            if not isinstance(ev, (*CHANGE_TYPES, Impulse)):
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
        changes = [e for e in self.events if isinstance(e, CHANGE_TYPES)]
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
        self._wind = WindField(wind, self.seed) if wind is not None else None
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
        if kind not in EVENT_TYPES:
            raise ConfigError(
                f"{where}.type {kind!r} unknown; choose one of {sorted(EVENT_TYPES)}"
            )
        events.append(_build(EVENT_TYPES[kind], ev, where, skip=("type",)))
    if "wind" in d:
        wind = _build(Wind, d["wind"], "scenario.wind")
    if "battery" in d:
        battery = _build(Battery, d["battery"], "scenario.battery")
    nominal = TrueParams.nominal(airframe if airframe is not None else Airframe())
    return Scenario(name, events, wind=wind, battery=battery, seed=seed, nominal=nominal)
