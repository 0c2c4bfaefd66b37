"""Ground watch: ground contact and altitude-floor breaches in flight, a safety event each.

While the daemon commands the vehicle in the air, every tick's state (NED, the local origin on
the take-off ground) and PX4's land detector (EXTENDED_SYS_STATE ``landed_state``, 0 when the
link does not send it) are checked:

- **ground contact**: PX4 reports MAV_LANDED_STATE_ON_GROUND, or the vehicle is lower than
  ``contact_height_m`` (within a landing gear of the ground). The sample is marked so that no
  transition with it enters the experience pool (``ParallelMPC.step(ground_contact=...)``);
- **altitude-floor breach**: the vehicle is more than ``breach_margin_m`` below the altitude
  floor the MPC and the safety filter keep (both soft: a few centimetres below it are noise and
  overshoot, the margin is not).

The first of either is a safety event: the supervisor ends the flight as a safety stop (lands,
unless PX4 or a pilot has already taken the vehicle). Pure: the caller passes every sample.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np
from numpy.typing import NDArray

from pmpc_offboard.algorithm.layout import POS, VEL
from pmpc_offboard.errors import ConfigError
from pmpc_offboard.mavlink_enums import MavLandedState

FloatArray = NDArray[np.float64]


class GroundEvent(StrEnum):
    """What the ground watch reports (summary.json ``safety.events[].kind``)."""

    GROUND_CONTACT = "ground_contact"
    FLOOR_BREACH = "altitude_floor_breach"


@dataclass(frozen=True)
class GroundWatchConfig:
    """Thresholds of the ground watch (FlightConfig gives them)."""

    #: [m] the altitude floor above the NED origin that the MPC and the safety filter keep
    #: (None: no floor; ground contact is still watched)
    altitude_floor_m: float | None = 0.3
    #: [m] a breach is this far below the floor
    breach_margin_m: float = 0.1
    #: [m] lower than this above the origin counts as ground contact
    contact_height_m: float = 0.1

    def __post_init__(self) -> None:
        for name in ("altitude_floor_m", "breach_margin_m", "contact_height_m"):
            v = getattr(self, name)
            if v is None and name == "altitude_floor_m":
                continue
            if not (math.isfinite(v) and v >= 0.0):
                raise ConfigError(f"{name} must be finite and >= 0, got {v!r}")


@dataclass(frozen=True)
class GroundObservation:
    """One tick's verdict."""

    #: the sample touches the ground (never learned from)
    contact: bool
    #: a safety event raised by this tick (the first one only), else None
    event: GroundEvent | None = None


@dataclass
class GroundWatch:
    """Check each airborne tick (module docstring); counts for the summary."""

    config: GroundWatchConfig = field(default_factory=GroundWatchConfig)
    #: [m] lowest height above the origin seen while watching (NaN before the first tick)
    min_height_m: float = math.nan
    #: ticks watched, below the floor, and in ground contact
    ticks: int = 0
    ticks_below_floor: int = 0
    contact_ticks: int = 0
    #: safety events raised: (vehicle time s, kind, height m, down velocity m/s)
    events: list[tuple[float, GroundEvent, float, float]] = field(default_factory=list)

    def observe(self, t_s: float, state12: FloatArray, landed_state: int) -> GroundObservation:
        """Return the verdict on the state S (12,) at vehicle time ``t_s`` [s]."""
        x = np.asarray(state12, dtype=float)
        cfg = self.config
        height = -float(x[POS][2])
        if not math.isfinite(height):
            return GroundObservation(contact=landed_state == MavLandedState.ON_GROUND)
        self.ticks += 1
        self.min_height_m = height if math.isnan(self.min_height_m) else min(
            self.min_height_m, height)
        floor = cfg.altitude_floor_m
        if floor is not None and height < floor:
            self.ticks_below_floor += 1
        contact = landed_state == MavLandedState.ON_GROUND or height < cfg.contact_height_m
        event: GroundEvent | None = None
        if contact:
            self.contact_ticks += 1
            event = GroundEvent.GROUND_CONTACT
        elif floor is not None and height < floor - cfg.breach_margin_m:
            event = GroundEvent.FLOOR_BREACH
        if event is not None and not self.events:
            self.events.append((float(t_s), event, height, float(x[VEL][2])))
            return GroundObservation(contact, event)
        return GroundObservation(contact)

    @property
    def tripped(self) -> bool:
        """Return True once a safety event was raised."""
        return bool(self.events)

    def summary(self) -> dict[str, object]:
        """Return the summary.json ``safety`` figures of the ground watch."""
        cfg = self.config
        return {
            "altitude_floor_m": cfg.altitude_floor_m,
            "breach_margin_m": cfg.breach_margin_m,
            "contact_height_m": cfg.contact_height_m,
            "min_height_m": None if math.isnan(self.min_height_m) else self.min_height_m,
            "ticks_watched": self.ticks,
            "ticks_below_floor": self.ticks_below_floor,
            "ground_contact_ticks": self.contact_ticks,
            "events": [{"t_s": t, "kind": str(k), "height_m": h, "vz_down_m_s": v}
                       for t, k, h, v in self.events],
        }
