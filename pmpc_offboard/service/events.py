"""The flight's safety events: what acted on the setpoints or the flight, and when.

A generic list any part of the daemon adds to (the control loop: safety-filter interventions,
stale-telemetry holds, the end of commanding; other guards their own kinds). An event is an
instant or a span in vehicle time, with the trajectory time when it happened while tracking.
``summary.json`` lists them (``events``) and ``tracking.png`` marks them.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

#: Most events kept per flight; later ones are counted (``EventLog.dropped``), not stored.
MAX_EVENTS = 500


@dataclass
class FlightEvent:
    """One event: ``kind`` from ``t_s`` (to ``t_end_s`` for a span), in vehicle time [s]."""

    t_s: float
    kind: str
    detail: str = ""
    #: [s] trajectory time at ``t_s`` (None: not tracking then)
    t_traj_s: float | None = None
    #: [s] end of a span (None: an instant, or a span still open)
    t_end_s: float | None = None
    #: [s] trajectory time at ``t_end_s``
    t_traj_end_s: float | None = None

    def as_dict(self) -> dict[str, Any]:
        """Return the event as a JSON-ready dict (non-finite times as None)."""
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                for k, v in asdict(self).items()}


class EventLog:
    """Instants and spans of a flight, in the order they started."""

    def __init__(self, max_events: int = MAX_EVENTS) -> None:
        """Keep at most ``max_events`` events."""
        self.events: list[FlightEvent] = []
        self.dropped = 0
        self._max = max_events
        self._open: dict[str, FlightEvent] = {}

    def note(self, t_s: float, kind: str, detail: str = "",
             t_traj_s: float | None = None) -> None:
        """Record an instant event."""
        self._add(FlightEvent(t_s, kind, detail, t_traj_s))

    def span(self, kind: str, active: bool, t_s: float, detail: str = "",
             t_traj_s: float | None = None) -> None:
        """Open a span of ``kind`` while ``active`` (details accumulate), close it when not."""
        ev = self._open.get(kind)
        if active:
            if ev is None:
                ev = FlightEvent(t_s, kind, detail, t_traj_s)
                if self._add(ev):
                    self._open[kind] = ev
            elif detail:
                parts = set(ev.detail.split(",")) if ev.detail else set()
                ev.detail = ",".join(sorted(parts | set(detail.split(","))))
            if ev is not None:
                ev.t_end_s, ev.t_traj_end_s = t_s, t_traj_s
        elif ev is not None:
            del self._open[kind]

    def as_list(self) -> list[dict[str, Any]]:
        """Return every stored event as JSON-ready dicts."""
        return [e.as_dict() for e in self.events]

    def _add(self, ev: FlightEvent) -> bool:
        if len(self.events) >= self._max:
            self.dropped += 1
            return False
        self.events.append(ev)
        return True
