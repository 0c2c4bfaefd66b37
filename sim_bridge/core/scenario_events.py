"""Scenario events: changes of the true dynamics from their time on, and timed pushes.

``MassChange`` (factor on the nominal mass), ``RotorEfficiencyChange`` (one rotor, PX4 number
1..4), ``CogShift`` (FRD offset), ``InertiaChange`` (factors on the nominal I_x, I_y, I_z);
``Impulse`` adds a force (NED) and torque (FRD) during [t_s, t_s + duration_s).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

import numpy as np

from pmpc_offboard.errors import ConfigError
from sim_bridge.core.scenario_values import Vec3, event_time, finite_number, finite_vec3


@dataclass(frozen=True)
class MassChange:
    """From ``t_s`` [s] the true mass is ``factor`` × the nominal mass (payload pick-up/drop)."""

    t_s: float
    factor: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "t_s", event_time("MassChange", self.t_s))
        f = finite_number("MassChange", "factor", self.factor)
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
        object.__setattr__(self, "t_s", event_time("RotorEfficiencyChange", self.t_s))
        if isinstance(self.rotor, bool) or not isinstance(self.rotor, int | np.integer):
            raise ConfigError(
                f"RotorEfficiencyChange.rotor must be an int 1..4, got {self.rotor!r}"
            )
        if not 1 <= int(self.rotor) <= 4:
            raise ConfigError(f"RotorEfficiencyChange.rotor must be 1..4, got {self.rotor}")
        object.__setattr__(self, "rotor", int(self.rotor))
        e = finite_number("RotorEfficiencyChange", "efficiency", self.efficiency)
        if not 0.0 <= e <= 1.0:
            raise ConfigError(f"RotorEfficiencyChange.efficiency must be in [0, 1], got {e}")
        object.__setattr__(self, "efficiency", e)


@dataclass(frozen=True)
class CogShift:
    """From ``t_s`` [s] the centre of gravity sits at ``offset_frd_m`` [m] from the centre."""

    t_s: float
    offset_frd_m: Vec3

    def __post_init__(self) -> None:
        object.__setattr__(self, "t_s", event_time("CogShift", self.t_s))
        off = finite_vec3("CogShift", "offset_frd_m", self.offset_frd_m)
        if any(abs(v) > 0.1 for v in off):
            raise ConfigError(f"CogShift.offset_frd_m must be within ±0.1 m, got {off}")
        object.__setattr__(self, "offset_frd_m", off)


@dataclass(frozen=True)
class InertiaChange:
    """From ``t_s`` [s] the moments are ``factor`` × the nominal (I_x, I_y, I_z)."""

    t_s: float
    factor: Vec3

    def __post_init__(self) -> None:
        object.__setattr__(self, "t_s", event_time("InertiaChange", self.t_s))
        f = finite_vec3("InertiaChange", "factor", self.factor)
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
        object.__setattr__(self, "t_s", event_time("Impulse", self.t_s))
        d = finite_number("Impulse", "duration_s", self.duration_s)
        if d <= 0.0:
            raise ConfigError(f"Impulse.duration_s must be > 0, got {d}")
        object.__setattr__(self, "duration_s", d)
        f = finite_vec3("Impulse", "force_ned_n", self.force_ned_n)
        tq = finite_vec3("Impulse", "torque_frd_n_m", self.torque_frd_n_m)
        if any(abs(v) > 100.0 for v in f) or any(abs(v) > 10.0 for v in tq):
            raise ConfigError("Impulse force beyond ±100 N or torque beyond ±10 N m")
        object.__setattr__(self, "force_ned_n", f)
        object.__setattr__(self, "torque_frd_n_m", tq)

    def active(self, t_s: float) -> bool:
        """Return True while the impulse acts at time ``t_s`` [s]."""
        return self.t_s <= t_s < self.t_s + self.duration_s


Event = MassChange | RotorEfficiencyChange | CogShift | InertiaChange | Impulse
EVENT_TYPES: Final[dict[str, type]] = {
    "mass": MassChange,
    "rotor_efficiency": RotorEfficiencyChange,
    "cog_shift": CogShift,
    "inertia": InertiaChange,
    "impulse": Impulse,
}
#: the events that change the true parameters from their time on (all but ``Impulse``)
CHANGE_TYPES: Final = (MassChange, RotorEfficiencyChange, CogShift, InertiaChange)
