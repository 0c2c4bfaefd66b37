"""Validated values of scenario tables: finite numbers, 3-vectors, event times (ConfigError)."""

from __future__ import annotations

import math
from typing import Any

from pmpc_offboard.errors import ConfigError

Vec3 = tuple[float, float, float]


def finite_number(owner: str, name: str, v: Any) -> float:
    """Return ``v`` as a finite float; ConfigError names ``owner.name`` otherwise."""
    try:
        f = float(v)
    except (TypeError, ValueError) as err:
        raise ConfigError(f"{owner}.{name} must be a number, got {v!r}") from err
    if not math.isfinite(f):
        raise ConfigError(f"{owner}.{name} must be finite, got {v!r}")
    return f


def finite_vec3(owner: str, name: str, v: Any) -> Vec3:
    """Return ``v`` as 3 finite floats; ConfigError names ``owner.name`` otherwise."""
    try:
        items = [float(e) for e in v]
    except (TypeError, ValueError) as err:
        raise ConfigError(f"{owner}.{name} must be 3 numbers, got {v!r}") from err
    if len(items) != 3 or not all(math.isfinite(e) for e in items):
        raise ConfigError(f"{owner}.{name} must be 3 finite numbers, got {v!r}")
    return (items[0], items[1], items[2])


def event_time(owner: str, v: Any) -> float:
    """Return an event's time ``t_s`` [s], finite and >= 0."""
    t = finite_number(owner, "t_s", v)
    if t < 0.0:
        raise ConfigError(f"{owner}.t_s must be >= 0, got {t}")
    return t
