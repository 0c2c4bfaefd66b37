"""How a flight went: the supervisor's phases, the outcome, the report the summary is built from."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum


class Phase(StrEnum):
    """Supervisor phases (the console and the log show them)."""

    CONNECT = "connect"
    WAIT_TELEMETRY = "wait_telemetry"
    #: resume path: the vehicle was found armed in the air and is being taken back.
    RESUME = "resume"
    PRESTREAM = "prestream"
    ARM = "arm"
    TAKEOFF = "takeoff"
    OFFBOARD = "offboard"
    APPROACH = "approach"
    HOLD = "hold"
    TRACK = "track"
    LAND = "land"
    DISARM = "disarm"
    DONE = "done"
    TAKEN_OVER = "taken_over"
    FAILSAFE = "failsafe"
    ABORTED = "aborted"
    SAFETY_STOP = "safety_stop"


class Outcome(StrEnum):
    """How the flight ended (summary.json ``outcome``)."""

    COMPLETED = "completed"
    INTERRUPTED = "interrupted"
    TAKEN_OVER = "taken_over"
    FAILSAFE = "failsafe"
    ABORTED = "aborted"
    #: the daemon stopped the flight for safety (ground contact, altitude-floor breach)
    SAFETY_STOP = "safety_stop"


@dataclass
class SupervisorReport:
    """What happened, for the summary."""

    outcome: Outcome = Outcome.ABORTED
    reason: str = ""
    phases: list[tuple[float, str]] = field(default_factory=list)
    #: [s] vehicle time when tracking started / ended.
    track_start_s: float | None = None
    track_end_s: float | None = None
    stale_limit_hit: bool = False
    #: the flight took back a vehicle found armed in the air (resume path; no ARM, no take-off):
    #: set once the vehicle has shown OFFBOARD
    resumed: bool = False
