"""Parameter overrides of a scenario's events, wind and battery: a new ``Scenario``, pure.

An override key names what to change and a value replaces it:

- ``<event>.<field>``: that field of every event of one type, where ``<event>`` is a TOML event
  type (``mass``, ``rotor_efficiency``, ``cog_shift``, ``inertia``, ``impulse``), e.g.
  ``impulse.force_ned_n = [0.5, 0, 0]`` (the push's force), ``impulse.duration_s = 1.0`` (its
  length), ``mass.factor = 1.5`` (the change's size);
- ``<event>[i].<field>``: only the i-th event of that type (0-based, in time order);
- ``change.t_s``: the time of every dynamics change (mass, rotor efficiency, cog shift, inertia),
  which moves the whole in-flight change at once;
- ``wind.<field>`` / ``battery.<field>``: a field of the scenario's ``Wind`` / ``Battery``.

Each changed event, wind or battery is rebuilt through its own validation, so a bad value raises
``ConfigError`` naming the key. A key that matches nothing in the scenario (no impulse in
``nominal``) is an error too: an override is never dropped silently.
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Mapping
from typing import Any, Final

from pmpc_offboard.errors import ConfigError
from sim_bridge.core.scenario import Scenario
from sim_bridge.core.scenario_events import CHANGE_TYPES, EVENT_TYPES, Event

_KEY: Final = re.compile(r"^(?P<what>[a-z_]+)(?:\[(?P<index>\d+)\])?\.(?P<field>[a-z_]+)$")


def _replace(obj: Any, field: str, value: Any, key: str) -> Any:
    allowed = [f.name for f in dataclasses.fields(obj)]
    if field not in allowed:
        raise ConfigError(f"scenario override {key!r}: {type(obj).__name__} has no field "
                          f"{field!r}; fields: {', '.join(allowed)}")
    if isinstance(value, list):
        value = tuple(value)
    try:
        return dataclasses.replace(obj, **{field: value})
    except (ConfigError, TypeError, ValueError) as err:
        raise ConfigError(f"scenario override {key!r} = {value!r}: {err}") from err


def override_scenario(scenario: Scenario, overrides: Mapping[str, Any]) -> Scenario:
    """Return a copy of ``scenario`` with ``overrides`` applied (keys in the module docstring).

    Overrides apply in the order given; the name and seed are kept. ``scenario`` is unchanged.
    """
    if not isinstance(overrides, Mapping):
        raise ConfigError(f"scenario overrides must be a table, got {overrides!r}")
    events: list[Event] = list(scenario.events)
    wind, battery = scenario.wind, scenario.battery
    for key, value in overrides.items():
        m = _KEY.match(str(key))
        if m is None:
            raise ConfigError(f"scenario override {key!r}: expected '<event>.<field>', "
                              "'<event>[i].<field>', 'change.t_s', 'wind.<field>' or "
                              "'battery.<field>'")
        what, index, field = m["what"], m["index"], m["field"]
        if what in ("wind", "battery"):
            target = wind if what == "wind" else battery
            if index is not None:
                raise ConfigError(f"scenario override {key!r}: {what} takes no index")
            if target is None:
                raise ConfigError(f"scenario override {key!r}: scenario {scenario.name!r} has "
                                  f"no {what} (start from a scenario table that has one)")
            if what == "wind":
                wind = _replace(target, field, value, key)
            else:
                battery = _replace(target, field, value, key)
            continue
        if what == "change":
            if field != "t_s" or index is not None:
                raise ConfigError(f"scenario override {key!r}: 'change' takes only 't_s'")
            picked = [i for i, e in enumerate(events) if isinstance(e, CHANGE_TYPES)]
        elif what in EVENT_TYPES:
            picked = [i for i, e in enumerate(events) if isinstance(e, EVENT_TYPES[what])]
            if index is not None:
                k = int(index)
                if k >= len(picked):
                    raise ConfigError(f"scenario override {key!r}: scenario {scenario.name!r} "
                                      f"has {len(picked)} {what} event(s)")
                picked = [picked[k]]
        else:
            choices = ", ".join([*sorted(EVENT_TYPES), "change", "wind", "battery"])
            raise ConfigError(f"scenario override {key!r}: {what!r} unknown; choose from "
                              f"{choices}")
        if not picked:
            raise ConfigError(f"scenario override {key!r}: scenario {scenario.name!r} has no "
                              f"{what} event")
        for i in picked:
            events[i] = _replace(events[i], field, value, key)
    return Scenario(scenario.name, events, wind=wind, battery=battery, seed=scenario.seed,
                    nominal=scenario.nominal)
