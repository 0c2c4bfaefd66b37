"""The navigator's PX4-named parameters (NAV_*, MIS_*, GF_*), validated, served by the vehicle."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

from pmpc_offboard.errors import ConfigError
from sim_bridge.core.geofence import GeofenceAction


def _f(default: float, doc: str) -> Any:
    return dataclasses.field(default=default, metadata={"doc": doc})


@dataclass(frozen=True)
class NavigatorParams:
    """PX4-named navigator and geofence parameters (served by the vehicle's param server)."""

    NAV_MC_ALT_RAD: float = _f(0.8, "[m] vertical acceptance radius of multicopter items")
    MIS_YAW_ERR: float = _f(12.0, "[deg] heading error accepted at an item with a heading")
    MIS_YAW_TMT: float = _f(-1.0, "[s] give up waiting for the heading after this (< 0: wait)")
    MPC_YAWRAUTO_MAX: float = _f(45.0, "[deg/s] heading rate of AUTO modes")
    GF_ACTION: int = _f(2, "geofence action: 0 none, 1 warning, 2 hold, 3 return, 4 terminate, "
                           "5 land")
    GF_MAX_HOR_DIST: float = _f(0.0, "[m] horizontal distance from home breaching the fence "
                                     "(0: off)")
    GF_MAX_VER_DIST: float = _f(0.0, "[m] height above home breaching the fence (0: off)")

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise ConfigError(f"{f.name}: {v!r} is not a finite number")
        if self.GF_ACTION not in tuple(GeofenceAction) or int(self.GF_ACTION) != self.GF_ACTION:
            raise ConfigError(f"GF_ACTION: {self.GF_ACTION!r} is not one of 0..5")
        for name in ("NAV_MC_ALT_RAD", "MIS_YAW_ERR", "MPC_YAWRAUTO_MAX"):
            if not getattr(self, name) > 0.0:
                raise ConfigError(f"{name}: {getattr(self, name)!r} must be > 0")
        for name in ("GF_MAX_HOR_DIST", "GF_MAX_VER_DIST"):
            if getattr(self, name) < 0.0:
                raise ConfigError(f"{name}: {getattr(self, name)!r} must be >= 0")

    def as_dict(self) -> dict[str, float | int]:
        """Return the parameters by name (GF_ACTION as an int)."""
        return {f.name: (int(getattr(self, f.name)) if f.name == "GF_ACTION"
                         else float(getattr(self, f.name))) for f in dataclasses.fields(self)}

    def with_param(self, name: str, value: float | int) -> NavigatorParams:
        """Return a copy with one parameter changed; ConfigError if unknown or invalid."""
        if name not in {f.name for f in dataclasses.fields(self)}:
            raise ConfigError(f"{name}: no such navigator parameter")
        fv = float(value)
        if name == "GF_ACTION":
            if not math.isfinite(fv) or fv != int(fv):
                raise ConfigError(f"GF_ACTION: {value!r} is not an integer")
            return dataclasses.replace(self, GF_ACTION=int(fv))
        kwargs: dict[str, Any] = {name: fv}
        return dataclasses.replace(self, **kwargs)
