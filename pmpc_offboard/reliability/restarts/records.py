"""What a restart soak records: the vehicle's samples, each daemon's record, the run's report."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pmpc_offboard.reliability.restarts.scenario import RestartKind, RestartSoakConfig


@dataclass
class ArmCommand:
    """One MAV_CMD_COMPONENT_ARM_DISARM the vehicle received."""

    #: [s] vehicle (simulation) time
    t_s: float
    #: True: arm (param1 1); False: disarm
    arm: bool
    armed_before: bool
    armed_after: bool
    #: MAV_RESULT sent back
    result: int


@dataclass
class Sample:
    """The vehicle as the 50 Hz watcher saw it."""

    t_s: float
    mode: str
    armed: bool
    on_ground: bool
    failsafe: str | None
    pos_ned_m: tuple[float, float, float]


@dataclass
class LogCheck:
    """Whether a daemon's flight directory is readable (up to its kill)."""

    csv_rows: int = 0
    #: the csv's last line was cut short (allowed only for a killed daemon)
    csv_cut: bool = False
    csv_error: str | None = None
    #: [s] vehicle time of the last complete row (NaN: no row)
    csv_last_t_s: float = math.nan
    tlog_frames: int = 0
    tlog_bad: int = 0
    tlog_error: str | None = None
    #: [s] unix time of the last tlog record (NaN: none)
    tlog_last_unix_s: float = math.nan
    summary: dict[str, Any] | None = None

    @property
    def readable(self) -> bool:
        """Return True if the csv parses and the tlog scans with frames and no corruption."""
        return (self.csv_error is None and self.tlog_error is None and self.tlog_frames > 0
                and self.tlog_bad == 0)


@dataclass
class RestartRecord:
    """One daemon of the run (index 0 = the one that took off)."""

    index: int
    kind: str
    out_dir: Path
    #: [s] vehicle time the daemon was spawned / ended (killed, or seen exited); wall
    #: (monotonic) time of the spawn
    spawn_t_s: float = math.nan
    spawn_wall_s: float = math.nan
    end_t_s: float = math.nan
    #: [s] wall time from the spawn (process start, imports included) to the first command the
    #: vehicle received from it (it heard the vehicle and asked for its streams: reconnected)
    reconnect_s: float = math.nan
    #: [s] spawn -> first ``track`` row of its controller log (NaN: never tracked)
    back_to_tracking_s: float = math.nan
    #: how it ended: 'killed', 'terminated' (SIGTERM), 'exited'
    stopped_by: str = ""
    returncode: int | None = None
    #: summary.json outcome / reason ('' when killed before writing it)
    outcome: str = ""
    reason: str = ""
    #: ARM commands received while it ran, of them while the vehicle was already armed, and
    #: arming transitions it caused
    arm_commands: int = 0
    arms_while_armed: int = 0
    arm_events: int = 0
    #: it switched the vehicle to OFFBOARD (mode transitions into OFFBOARD while it ran)
    offboard_entries: int = 0
    #: modes the vehicle went through while it ran (consecutive duplicates removed)
    modes: list[str] = field(default_factory=list)
    failsafe: str | None = None
    #: [m] after the recovery: sigkill, max distance from the hover point while it ran and the
    #: vehicle was watched after it; graceful, RMS / max tracking error of its track rows
    pos_error_m: float = math.nan
    pos_error_max_m: float = math.nan
    #: touchdowns while it ran, and of them outside AUTO.LAND (a crash; must be 0)
    touchdowns: int = 0
    unexpected_touchdowns: int = 0
    #: the vehicle's mode when the record closed; it ended in the air / disarmed on the ground
    mode_at_end: str = ""
    in_air_at_end: bool = False
    landed_disarmed_at_end: bool = False
    logs: LogCheck = field(default_factory=LogCheck)
    #: [s] stop -> last complete controller row (vehicle time) / last tlog record (wall time)
    csv_gap_s: float = math.nan
    tlog_gap_s: float = math.nan
    #: resume: [m] max distance of the vehicle from where it was at the spawn, from the spawn
    #: to the first approach row (the pre-stream, the OFFBOARD switch, the hold: no jump)
    switch_dev_m: float = math.nan
    #: resume: the daemon's summary says it resumed (None: no summary, it was killed)
    resumed: bool | None = None
    #: what went wrong ('' when every expectation held)
    problems: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        """Return True if every expectation of the module docstring held."""
        return not self.problems


@dataclass
class RestartSoakReport:
    """Outcome of :func:`run_restart_soak` (a row of tools/soak.py)."""

    config: RestartSoakConfig
    records: list[RestartRecord] = field(default_factory=list)
    #: arming transitions of the vehicle over the whole run, ARM commands while armed
    arm_events: int = 0
    arms_while_armed: int = 0
    #: the run itself stopped early (a wait timed out, the simulator died)
    error: str | None = None
    vehicle_failure: str | None = None
    wall_s: float = math.nan

    @property
    def faults_injected(self) -> int:
        """Return the number of daemon stops that were followed by a restart."""
        return max(0, len(self.records) - 1)

    @property
    def survived(self) -> int:
        """Return the number of restarts (records 1..K) whose expectations all held."""
        return sum(1 for r in self.records[1:] if r.ok)

    @property
    def second_arms(self) -> int:
        """Return arms beyond what the documented path allows (must be 0).

        sigkill and resume: the vehicle is armed once for the whole run; graceful: once per
        daemon, from the ground. ARM commands received while the vehicle was armed always count.
        """
        if self.config.kind in (RestartKind.SIGKILL, RestartKind.RESUME):
            return max(0, self.arm_events - 1) + self.arms_while_armed
        return sum(max(0, r.arm_events - 1) for r in self.records) + self.arms_while_armed

    @property
    def data_lost(self) -> int:
        """Return the number of daemons whose flight directory is not readable to its end."""
        return sum(1 for r in self.records if any(p.startswith("logs:") for p in r.problems))

    @property
    def ok(self) -> bool:
        """Return True if the run completed and every restart survived."""
        n = self.config.restarts
        return (self.error is None and self.vehicle_failure is None
                and len(self.records) == n + 1 and self.records[0].ok
                and self.survived == n and self.second_arms == 0 and self.data_lost == 0)
