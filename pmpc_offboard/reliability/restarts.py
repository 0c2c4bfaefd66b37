"""Repeated daemon restarts against one flying vehicle (issue #7 items 2 and 5, soak form).

:func:`run_restart_soak` starts *one* built-in simulator (``sim_bridge.vehicle.SimVehicle``,
real time, loopback UDP) and, against that same vehicle for the whole run, a sequence of
offboard daemons as subprocesses (``python -m pmpc_offboard.service --connect
udpin://127.0.0.1:P --confirm-real-vehicle``). Daemon 0 takes off and tracks a hover in
OFFBOARD; then the daemon is stopped and a new one started, ``restarts`` times:

- ``sigkill``: each daemon is killed with SIGKILL (no clean-up at all). The first kill leaves
  the vehicle in PX4's offboard-loss failsafe (``COM_OBL_RC_ACT``, default 5 = hold, so it
  stays in the air). Every restarted daemon must reconnect, see the vehicle armed and in the
  air, and take the documented path of ``service/supervisor.py`` for that case: *refuse* ("the
  vehicle is already armed: land and disarm it first", outcome ``aborted``): no ARM, no mode
  command, no OFFBOARD. It is killed a seeded random time (``kill_window_s``) after it
  reconnected if it has not exited by itself. The failsafe is never fought: the vehicle stays
  in the failsafe's hold, armed, in the air, near the point it was holding.
- ``graceful``: each daemon gets SIGTERM after tracking for ``offboard_s``; the documented
  path is a landing (AUTO.LAND), the disarm, clean logs and exit status 0 (``interrupted``).
  The next daemon then finds the vehicle disarmed on the ground and flies a new flight: one
  arm per daemon, none while the vehicle is armed.
- ``resume``: every daemon runs with ``--resume-airborne``. Each is SIGKILLed while tracking
  (``offboard_s``), PX4's offboard-loss failsafe holds the vehicle (AUTO.LOITER), and the next
  daemon must take it back: reconnect, pre-stream, OFFBOARD holding the current position, hold,
  approach, track again, with no ARM and no take-off command (the vehicle is armed exactly once
  in the whole run, by daemon 0 from the ground). The last daemon gets SIGTERM instead: it lands
  and disarms like a normal flight, exits 0 and its summary.json says it resumed.

Measured per restart (:class:`RestartRecord`): time from the spawn to the first command the
vehicle received from the new daemon (reconnected: it heard the vehicle and asked for its
streams), time to the first ``track`` row of its controller log (graceful) or the failsafe
outcome (sigkill), the position error after the recovery, ARM commands received, touchdowns,
and whether the daemon's flight directory is readable up to its end (controller.csv parses
with the recorder's header, the tlog scans with no corrupt frame, summary.json where the
daemon ended by itself).

Second arms are counted by the simulator itself: its command handler is wrapped (a test tap,
the wrapper calls the real handler) and every MAV_CMD_COMPONENT_ARM_DISARM is recorded with
the armed state before and after. Only 127.0.0.1 is used; the daemon port is ephemeral.
"""

from __future__ import annotations

import asyncio
import contextlib
import csv
import json
import logging
import math
import os
import random
import signal
import socket
import sys
import time
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import Any

import numpy as np

from pmpc_offboard.errors import ConfigError

log = logging.getLogger(__name__)

#: MAV_CMD_COMPONENT_ARM_DISARM
CMD_ARM_DISARM = 400
#: [m] NED hover point every daemon flies (take-off altitude 1 m: no approach leg)
HOVER_NED_M = (0.0, 0.0, -1.0)
#: the supervisor's refusal when it finds the vehicle armed (service/supervisor.py)
ALREADY_ARMED = "already armed"
#: COM_OBL_RC_ACT values whose failsafe holds the vehicle in the air (0-2 position hold here,
#: 5 AUTO.LOITER); 3 (RTL) and 4 (LAND) end the flight, the case of test_process_faults.py
HOLD_ACTIONS = (0, 1, 2, 5)
#: [m] largest position error accepted after a recovery (PX4 hold / the new daemon's track)
MAX_RECOVERY_ERROR_M = 0.5
#: MAV_CMD_NAV_TAKEOFF, MAV_CMD_NAV_LAND, MAV_CMD_DO_SET_MODE
CMD_TAKEOFF = 22
CMD_LAND = 21
CMD_SET_MODE = 176
#: the resume path's phase name in summary.json (service/supervisor.py Phase.RESUME)
RESUME_PHASE = "resume"
#: [s] the controller log is flushed per row, the tlog every 0.5 s: what a kill may lose
MAX_CSV_GAP_S = 0.5
MAX_TLOG_GAP_S = 1.0


class RestartKind(StrEnum):
    """How each daemon is stopped before the next one starts."""

    SIGKILL = "sigkill"
    GRACEFUL = "graceful"
    RESUME = "resume"


@dataclass(frozen=True)
class RestartSoakConfig:
    """What :func:`run_restart_soak` does (module docstring)."""

    #: K: daemons started after the first one (each preceded by a stop of the previous one)
    restarts: int = 3
    kind: RestartKind = RestartKind.SIGKILL
    #: [s] how long a commanding daemon tracks (TRACK phase) before it is stopped
    offboard_s: float = 1.5
    #: [s] sigkill: a restarted daemon still running this long after it reconnected (uniform,
    #: seeded, in [0, kill_window_s]) is killed
    kill_window_s: float = 1.0
    #: [s] sigkill: vehicle watched after each restarted daemon is gone (failsafe hold)
    observe_s: float = 0.5
    #: the simulator's COM_OBL_RC_ACT (one of :data:`HOLD_ACTIONS`)
    offboard_loss_action: int = 5
    #: the simulator's named scenario (``sim_bridge.scenario``; e.g. ``wind`` makes the hold
    #: and the tracking work against gusts)
    scenario: str = "nominal"
    #: learn online in the daemons (False: nominal MPC, cheaper and without learner variance)
    learning: bool = False
    seed: int = 0
    #: [s] wall timeout of each wait (take-off to track, reconnect, landing)
    phase_timeout_s: float = 60.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "kind", _kind(self.kind))
        if not (isinstance(self.restarts, int) and 1 <= self.restarts <= 1000):
            raise ConfigError(f"restarts must be an int in [1, 1000], got {self.restarts!r}")
        for name in ("offboard_s", "kill_window_s", "observe_s", "phase_timeout_s"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise ConfigError(f"{name} must be a finite number >= 0, got {v!r}")
        if self.phase_timeout_s < 5.0:
            raise ConfigError(f"phase_timeout_s must be >= 5 s, got {self.phase_timeout_s!r}")
        from sim_bridge.scenario import SCENARIO_NAMES

        if self.scenario not in SCENARIO_NAMES:
            raise ConfigError(f"scenario must be one of {SCENARIO_NAMES}, got {self.scenario!r}")
        if self.offboard_loss_action not in HOLD_ACTIONS:
            raise ConfigError(f"offboard_loss_action must be one of {HOLD_ACTIONS} (a failsafe "
                              f"that keeps the vehicle in the air), got "
                              f"{self.offboard_loss_action!r}")
        if self.kind is RestartKind.RESUME and self.offboard_loss_action != 5:
            raise ConfigError("offboard_loss_action must be 5 (AUTO.LOITER) for kind resume: "
                              "a daemon resumes only from PX4's Hold (service/supervisor.py), "
                              f"got {self.offboard_loss_action!r}")


def _kind(v: Any) -> RestartKind:
    try:
        return RestartKind(v)
    except ValueError as exc:
        raise ConfigError(f"kind must be one of {[k.value for k in RestartKind]}, got {v!r}") \
            from exc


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


class CommandTap:
    """Record every COMMAND_LONG/INT a ``SimVehicle`` handles (wraps ``command_result``)."""

    def __init__(self, vehicle: Any) -> None:
        self.vehicle = vehicle
        self._inner = vehicle.command_result
        #: [(vehicle time s, MAV_CMD)] of every command, in order, and their wall times
        self.commands: list[tuple[float, int]] = []
        self.commands_wall_s: list[float] = []
        self.arm_commands: list[ArmCommand] = []
        vehicle.command_result = self._tap

    def _tap(self, command: int, p: tuple[float, ...], peer: Any = None) -> Any:
        sim = self.vehicle.simulation
        t = float(sim.t_s)
        before = bool(sim.autopilot.armed)
        out = self._inner(command, p, peer)
        self.commands.append((t, int(command)))
        self.commands_wall_s.append(time.monotonic())
        if int(command) == CMD_ARM_DISARM and math.isfinite(p[0]):
            self.arm_commands.append(ArmCommand(t, round(p[0]) == 1, before,
                                                bool(sim.autopilot.armed), int(out[0])))
        return out

    def first_command_after(self, t_s: float) -> float | None:
        """Return the vehicle time of the first command received at or after ``t_s``."""
        return next((t for t, _ in self.commands if t >= t_s), None)

    def first_command_wall_after(self, wall_s: float) -> float | None:
        """Return the wall time (monotonic) of the first command received at/after ``wall_s``."""
        return next((w for w in self.commands_wall_s if w >= wall_s), None)

    def arms_between(self, t0_s: float, t1_s: float) -> list[ArmCommand]:
        """Return the ARM (not disarm) commands received in [t0_s, t1_s)."""
        return [a for a in self.arm_commands if a.arm and t0_s <= a.t_s < t1_s]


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


class _Aborted(Exception):
    """Internal: a wait of the run timed out (the run stops, the report says why)."""


def free_udp_port() -> int:
    """Return a free UDP port on 127.0.0.1 (bound and released)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def daemon_config_toml(cfg: RestartSoakConfig) -> str:
    """Return the ``[fly]`` TOML table every daemon of the run flies."""
    n, e, d = HOVER_NED_M
    lines = [
        "[fly]",
        'trajectory = "hover"',
        f"trajectory_params = {{ pos_ned_m = [{n}, {e}, {d}] }}",
        "duration_s = 3600.0",
        'scenario = "nominal"',
        f"seed = {cfg.seed}",
        f"takeoff_alt_m = {-d}",
        "confirm_real_vehicle = true",
    ]
    if not cfg.learning:
        lines.append('pmpc = { model_selection = "nominal", train_every_ticks = 0 }')
    return "\n".join(lines) + "\n"


class _CsvTail:
    """Follow a growing controller.csv: the first ``track`` row's vehicle time."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._offset = 0
        self._rest = b""
        self._cols: list[str] | None = None
        self.first_track_t_s: float | None = None
        self.track_rows = 0

    def poll(self) -> None:
        """Read what was appended since the last poll."""
        try:
            with self.path.open("rb") as fh:
                fh.seek(self._offset)
                data = fh.read()
        except OSError:
            return
        self._offset += len(data)
        lines = (self._rest + data).split(b"\n")
        self._rest = lines.pop()
        for raw in lines:
            row = next(csv.reader([raw.decode("utf-8", errors="replace")]), [])
            if self._cols is None:
                self._cols = row
                continue
            if len(row) != len(self._cols):
                continue
            rec = dict(zip(self._cols, row, strict=True))
            if rec.get("phase") == "track":
                self.track_rows += 1
                if self.first_track_t_s is None:
                    self.first_track_t_s = float(rec["t_vehicle_s"])


def check_flight_dir(out_dir: Path, *, killed: bool) -> LogCheck:
    """Return whether ``out_dir``'s controller.csv and flight.tlog are readable.

    The csv must carry the recorder's header and every row must parse (numbers as floats);
    only a killed daemon may leave its last line cut short. The tlog is scanned with the replay
    scanner (``link.tlog_io.scan_tlog``): frames, no bad CRC or garbage; a cut last record is
    allowed for a killed daemon. summary.json is read when present.
    """
    from pmpc_offboard.link.tlog_io import last_record_unix_s, scan_tlog
    from pmpc_offboard.service.recorder import COLUMNS

    chk = LogCheck()
    text_cols = {"phase", "mode", "kind", "status", "model_source"}
    p = out_dir / "controller.csv"
    try:
        raw = p.read_text(encoding="utf-8")
        complete = raw.endswith("\n")
        lines = raw.split("\n")
        if complete:
            lines = lines[:-1]
        rows = list(csv.reader(lines))
        if not rows or tuple(rows[0]) != COLUMNS:
            raise ValueError("missing or wrong header")
        body = rows[1:]
        if not complete and body:
            chk.csv_cut = True
            if not killed:
                raise ValueError("last line cut short but the daemon was not killed")
            body = body[:-1]
        for i, row in enumerate(body):
            if len(row) != len(COLUMNS):
                raise ValueError(f"row {i + 1}: {len(row)} fields, expected {len(COLUMNS)}")
            for name, v in zip(COLUMNS, row, strict=True):
                if name not in text_cols:
                    float(v)
        chk.csv_rows = len(body)
        if body:
            chk.csv_last_t_s = float(body[-1][0])
    except (OSError, ValueError, csv.Error) as exc:
        chk.csv_error = f"{type(exc).__name__}: {exc}"
    tp = out_dir / "flight.tlog"
    try:
        scan = scan_tlog(tp.read_bytes())
        chk.tlog_frames = scan.frames_total
        chk.tlog_bad = scan.frames_skipped
        if scan.truncated_tail and not killed:
            chk.tlog_error = f"last record cut short ({scan.truncated_tail} bytes)"
        if scan.frames_total == 0:
            chk.tlog_error = "no MAVLink frame"
        data = tp.read_bytes()
        chk.tlog_last_unix_s = math.nan if scan.frames_total == 0 else last_record_unix_s(data)
    except OSError as exc:
        chk.tlog_error = f"{type(exc).__name__}: {exc}"
    sp = out_dir / "summary.json"
    if sp.exists():
        try:
            chk.summary = json.loads(sp.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            chk.csv_error = chk.csv_error or f"summary.json: {exc}"
    return chk


class _Run:
    """One restart soak: the vehicle, the watcher, the daemons (see run_restart_soak)."""

    def __init__(self, cfg: RestartSoakConfig, out_dir: Path, vehicle: Any, port: int) -> None:
        self.cfg = cfg
        self.out_dir = out_dir
        self.veh = vehicle
        self.ap = vehicle.simulation.autopilot
        self.port = port
        self.tap = CommandTap(vehicle)
        self.samples: list[Sample] = []
        self.rng = random.Random(cfg.seed)
        self.config_path = out_dir / "daemon.toml"
        self.config_path.write_text(daemon_config_toml(cfg), encoding="utf-8")
        self.proc: asyncio.subprocess.Process | None = None

    @property
    def t_s(self) -> float:
        return float(self.veh.simulation.t_s)

    async def watch(self) -> None:
        """Sample the simulated vehicle every 20 ms (wall)."""
        sim = self.veh.simulation
        while True:
            p = sim.pos_ned_m
            self.samples.append(Sample(float(sim.t_s), str(self.ap.mode), bool(self.ap.armed),
                                       bool(sim.on_ground), self.ap.failsafe,
                                       (float(p[0]), float(p[1]), float(p[2]))))
            await asyncio.sleep(0.02)

    async def until(self, pred: Any, timeout_s: float, what: str) -> None:
        t_end = time.monotonic() + timeout_s
        while not pred():
            if self.veh.failure is not None:
                raise _Aborted(f"simulator failed while waiting for {what}: {self.veh.failure!r}")
            if time.monotonic() > t_end:
                raise _Aborted(f"timed out after {timeout_s:.0f} s waiting for {what}")
            await asyncio.sleep(0.02)

    async def spawn(self, rec: RestartRecord) -> asyncio.subprocess.Process:
        rec.out_dir.mkdir(parents=True, exist_ok=True)
        extra = ["--resume-airborne"] if self.cfg.kind is RestartKind.RESUME else []
        err = (rec.out_dir / "daemon.stderr.log").open("wb")
        try:
            rec.spawn_t_s = self.t_s
            rec.spawn_wall_s = time.monotonic()
            proc = await asyncio.create_subprocess_exec(
                sys.executable, "-m", "pmpc_offboard.service",
                "--connect", f"udpin://127.0.0.1:{self.port}", "--confirm-real-vehicle",
                "--config", str(self.config_path), "--out", str(rec.out_dir), "-q",
                "--no-console", *extra, stdin=asyncio.subprocess.DEVNULL,
                stdout=asyncio.subprocess.DEVNULL, stderr=err)
        finally:
            err.close()
        self.proc = proc
        return proc

    def exited(self) -> bool:
        return self.proc is None or self.proc.returncode is not None

    async def stop(self, rec: RestartRecord, how: RestartKind) -> float:
        """Stop the running daemon; return the unix time of the stop."""
        proc = self.proc
        assert proc is not None
        t_unix = time.time()
        if proc.returncode is None:
            if how is RestartKind.SIGKILL:
                os.kill(proc.pid, signal.SIGKILL)
                rec.stopped_by = "killed"
            else:
                os.kill(proc.pid, signal.SIGTERM)
                rec.stopped_by = "terminated"
            timeout = 10.0 if how is RestartKind.SIGKILL else self.cfg.phase_timeout_s
            try:
                await asyncio.wait_for(proc.wait(), timeout)
            except TimeoutError as exc:
                raise _Aborted(f"daemon {rec.index} did not end {timeout:.0f} s after being "
                               f"{rec.stopped_by}") from exc
        else:
            rec.stopped_by = "exited"
        rec.end_t_s = self.t_s
        rec.returncode = proc.returncode
        self.proc = None
        return t_unix

    async def kill_leftover(self) -> None:
        proc, self.proc = self.proc, None
        if proc is not None and proc.returncode is None:
            proc.kill()
            with contextlib.suppress(Exception):
                await asyncio.wait_for(proc.wait(), 10.0)

    # -- the phases ------------------------------------------------------------------------

    async def wait_reconnect(self, rec: RestartRecord) -> None:
        w0 = rec.spawn_wall_s
        await self.until(lambda: self.tap.first_command_wall_after(w0) is not None
                         or self.exited(), self.cfg.phase_timeout_s,
                         f"daemon {rec.index} to reconnect")
        w = self.tap.first_command_wall_after(w0)
        if w is not None:
            rec.reconnect_s = w - w0

    async def fly_to_track(self, rec: RestartRecord) -> None:
        """Wait until the daemon has tracked for ``offboard_s`` (vehicle time)."""
        tail = _CsvTail(rec.out_dir / "controller.csv")

        def tracking_long_enough() -> bool:
            tail.poll()
            return (tail.first_track_t_s is not None
                    and self.t_s - tail.first_track_t_s >= self.cfg.offboard_s)

        await self.until(lambda: tracking_long_enough() or self.exited(),
                         self.cfg.phase_timeout_s, f"daemon {rec.index} to track")
        if tail.first_track_t_s is not None:
            rec.back_to_tracking_s = tail.first_track_t_s - rec.spawn_t_s
        if self.exited():
            rec.problems.append("exited before tracking")

    async def commanding_daemon(self, rec: RestartRecord, how: RestartKind) -> float:
        """Spawn a daemon that flies (takes off, or resumes the airborne vehicle), stop it."""
        await self.spawn(rec)
        await self.wait_reconnect(rec)
        await self.fly_to_track(rec)
        t_unix = await self.stop(rec, how)
        if how is RestartKind.SIGKILL:
            # COM_OF_LOSS_T (1 s) after the last setpoint PX4's failsafe takes over
            await self.until(lambda: self.ap.failsafe == "offboard_loss", 5.0,
                             "the offboard-loss failsafe")
            await asyncio.sleep(self.cfg.observe_s)
        else:
            await self.until(lambda: not self.ap.armed and bool(self.veh.simulation.on_ground),
                             self.cfg.phase_timeout_s, "the vehicle landed and disarmed")
        return t_unix

    async def refused_daemon(self, rec: RestartRecord) -> float:
        """Spawn a daemon against the airborne vehicle; kill it unless it ended by itself."""
        await self.spawn(rec)
        await self.wait_reconnect(rec)
        delay = self.rng.uniform(0.0, self.cfg.kill_window_s)
        assert self.proc is not None
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(self.proc.wait(), delay)
        t_unix = await self.stop(rec, RestartKind.SIGKILL)
        await asyncio.sleep(self.cfg.observe_s)
        return t_unix


def _analyse(run: _Run, rec: RestartRecord, t1_s: float, t_stop_unix: float, *,
             hover_expected: bool, resume_expected: bool = False) -> None:
    """Fill ``rec`` from the samples, the command tap and its flight directory.

    ``hover_expected``: the daemon faced the failsafe-holding vehicle and had to refuse;
    ``resume_expected``: it had to take it back (``--resume-airborne``); neither: it flew from
    the ground.
    """
    cfg = run.cfg
    t0 = rec.spawn_t_s
    arms = run.tap.arms_between(t0, t1_s)
    rec.arm_commands = len(arms)
    rec.arms_while_armed = sum(1 for a in arms if a.armed_before)
    rec.arm_events = sum(1 for a in arms if not a.armed_before and a.armed_after)
    win = [s for s in run.samples if t0 <= s.t_s <= t1_s]
    prev: Sample | None = next((s for s in reversed(run.samples) if s.t_s < t0), None)
    for s in win:
        if prev is None or s.mode != prev.mode:
            rec.modes.append(s.mode)
            if s.mode == "OFFBOARD" and prev is not None:
                rec.offboard_entries += 1
        if prev is not None and s.on_ground and not prev.on_ground:
            rec.touchdowns += 1
            if s.mode != "AUTO.LAND" and prev.mode != "AUTO.LAND":
                rec.unexpected_touchdowns += 1
        if s.failsafe and rec.failsafe is None:
            rec.failsafe = s.failsafe
        prev = s
    if win:
        last = win[-1]
        rec.mode_at_end = last.mode
        rec.in_air_at_end = last.armed and not last.on_ground
        rec.landed_disarmed_at_end = (not last.armed) and last.on_ground
    killed = rec.stopped_by == "killed"
    rec.logs = check_flight_dir(rec.out_dir, killed=killed)
    if rec.logs.summary is not None:
        rec.outcome = str(rec.logs.summary.get("outcome", ""))
        rec.reason = str(rec.logs.summary.get("reason", ""))
    rows = _track_errors(rec.out_dir / "controller.csv")
    p = rec.problems
    if not math.isfinite(rec.reconnect_s):
        p.append("never reconnected")
    if not rec.logs.readable:
        p.append(f"logs: csv {rec.logs.csv_error}, tlog {rec.logs.tlog_error}, "
                 f"{rec.logs.tlog_frames} frames, {rec.logs.tlog_bad} bad")
    if not killed and rec.logs.summary is None:
        p.append("logs: no summary.json although the daemon ended by itself")
    if rec.unexpected_touchdowns:
        p.append(f"{rec.unexpected_touchdowns} touchdown(s) outside AUTO.LAND")
    if rec.arms_while_armed:
        p.append(f"{rec.arms_while_armed} ARM command(s) while armed")
    cmds = [c for t, c in run.tap.commands if rec.spawn_t_s <= t <= t1_s]
    if resume_expected:
        _analyse_resumed(run, rec, win, rows, cmds, t_stop_unix)
    elif hover_expected:
        # A daemon facing the airborne vehicle: it must refuse, never arm or switch modes.
        err = _distances(win, HOVER_NED_M)
        if err.size:
            rec.pos_error_m = float(err[-1])
            rec.pos_error_max_m = float(err.max())
        if rec.arm_commands:
            p.append(f"{rec.arm_commands} ARM command(s) to an airborne vehicle")
        flight_cmds = sorted({c for c in cmds if c in (CMD_ARM_DISARM, 176, 21, 22, 20)})
        if flight_cmds:
            p.append(f"flight commands sent to the failsafe-holding vehicle: {flight_cmds}")
        if not all(s.armed and not s.on_ground for s in win):
            p.append("vehicle not armed and in the air throughout")
        if rec.offboard_entries or any(s.mode == "OFFBOARD" for s in win):
            p.append("vehicle in OFFBOARD again (the failsafe was fought)")
        if not (math.isfinite(rec.pos_error_max_m) and rec.pos_error_max_m < MAX_RECOVERY_ERROR_M):
            p.append(f"position error {rec.pos_error_max_m:.2f} m in the failsafe hold")
        if rec.logs.summary is not None and ALREADY_ARMED not in rec.reason:
            p.append(f"outcome {rec.outcome!r} ({rec.reason!r}), expected the refusal "
                     f"'{ALREADY_ARMED}'")
    else:
        # A daemon flying from the ground: one arm, tracking, then stopped as configured.
        if rec.arm_events != 1:
            p.append(f"{rec.arm_events} arming transitions (expected 1)")
        if not math.isfinite(rec.back_to_tracking_s):
            p.append("never tracked")
        _note_tracking_error(rec, rows, "")
        if rec.stopped_by == "terminated":
            if rec.returncode != 0 or rec.outcome != "interrupted":
                p.append(f"graceful stop ended with exit {rec.returncode}, outcome "
                         f"{rec.outcome!r} ({rec.reason!r})")
            if not rec.landed_disarmed_at_end:
                p.append("not landed and disarmed after the graceful stop")
        if killed:
            _check_kill(cfg, rec, t_stop_unix)


def _note_tracking_error(rec: RestartRecord, rows: np.ndarray, when: str) -> None:
    """Record the RMS and worst tracking error of ``rows`` [m]; a problem if over the limit."""
    if rows.size:
        rec.pos_error_m = float(np.sqrt(np.mean(rows**2)))
        rec.pos_error_max_m = float(rows.max())
    if not (math.isfinite(rec.pos_error_max_m) and rec.pos_error_max_m < MAX_RECOVERY_ERROR_M):
        rec.problems.append(f"tracking error {rec.pos_error_max_m:.2f} m{when}")


def _check_kill(cfg: RestartSoakConfig, rec: RestartRecord, t_stop_unix: float) -> None:
    """Logs end just before the kill; PX4's offboard-loss failsafe took the vehicle."""
    p = rec.problems
    rec.csv_gap_s = (rec.end_t_s - rec.logs.csv_last_t_s)
    rec.tlog_gap_s = t_stop_unix - rec.logs.tlog_last_unix_s
    if not rec.csv_gap_s <= MAX_CSV_GAP_S:
        p.append(f"logs: controller.csv ends {rec.csv_gap_s:.2f} s before the kill")
    if not rec.tlog_gap_s <= MAX_TLOG_GAP_S:
        p.append(f"logs: flight.tlog ends {rec.tlog_gap_s:.2f} s before the kill")
    if cfg.kind in (RestartKind.SIGKILL, RestartKind.RESUME) and rec.failsafe != "offboard_loss":
        p.append("no offboard-loss failsafe after the kill")


def _analyse_resumed(run: _Run, rec: RestartRecord, win: list[Sample], rows: np.ndarray,
                     cmds: list[int], t_stop_unix: float) -> None:
    """A ``--resume-airborne`` daemon against the failsafe-holding vehicle: take it back."""
    p = rec.problems
    if rec.arm_commands:
        p.append(f"{rec.arm_commands} ARM command(s) while resuming (no second arm allowed)")
    if CMD_TAKEOFF in cmds:
        p.append("a take-off command while resuming")
    if rec.offboard_entries != 1:
        p.append(f"{rec.offboard_entries} switches to OFFBOARD (expected 1)")
    if not math.isfinite(rec.back_to_tracking_s):
        p.append("never back to tracking")
    _note_tracking_error(rec, rows, " after resuming")
    # until the approach leg starts: pre-stream, OFFBOARD switch, hold (the approach itself
    # moves it from the failsafe's hold point to the reference start)
    t_end = _first_phase_t_s(rec.out_dir / "controller.csv", ("approach", "track"))
    before = [s for s in win if s.t_s <= t_end] if math.isfinite(t_end) else win
    if before:
        dev = _distances(before, before[0].pos_ned_m)
        rec.switch_dev_m = float(dev.max())
        if not rec.switch_dev_m < MAX_RECOVERY_ERROR_M:
            p.append(f"moved {rec.switch_dev_m:.2f} m while being taken back (a jump)")
    if rec.logs.summary is not None:
        phases = [str(ph[1]) for ph in rec.logs.summary.get("phases", []) if len(ph) == 2]
        flag = rec.logs.summary.get("resumed")
        rec.resumed = bool(flag) if flag is not None else RESUME_PHASE in phases
        if not rec.resumed:
            p.append(f"summary does not say it resumed (phases {phases})")
    # the failsafe found at the spawn is the previous daemon's: count only one after the stop
    rec.failsafe = next((s.failsafe for s in win if s.t_s >= rec.end_t_s and s.failsafe), None)
    if rec.stopped_by == "killed":
        _check_kill(run.cfg, rec, t_stop_unix)
    elif rec.stopped_by == "terminated":
        if rec.returncode != 0 or rec.outcome != "interrupted":
            p.append(f"graceful stop ended with exit {rec.returncode}, outcome "
                     f"{rec.outcome!r} ({rec.reason!r})")
        if not rec.landed_disarmed_at_end:
            p.append("not landed and disarmed after the graceful stop")
    else:
        p.append(f"ended by itself ({rec.outcome!r}: {rec.reason!r}) instead of tracking on")


def _distances(samples: list[Sample], point: tuple[float, float, float]) -> np.ndarray:
    if not samples:
        return np.zeros(0)
    pos = np.array([s.pos_ned_m for s in samples])
    return np.asarray(np.linalg.norm(pos - np.asarray(point), axis=1))


def _first_phase_t_s(path: Path, phases: tuple[str, ...]) -> float:
    """Return the vehicle time [s] of a controller log's first row in ``phases`` (NaN: none)."""
    try:
        lines = path.read_text(encoding="utf-8").split("\n")[:-1]
    except OSError:
        return math.nan
    rows = list(csv.reader(lines))
    if not rows or "phase" not in rows[0] or "t_vehicle_s" not in rows[0]:
        return math.nan
    i_ph, i_t = rows[0].index("phase"), rows[0].index("t_vehicle_s")
    for r in rows[1:]:
        if len(r) == len(rows[0]) and r[i_ph] in phases:
            return float(r[i_t])
    return math.nan


def _track_errors(path: Path) -> np.ndarray:
    """Return |pos - ref| [m] of every complete ``track`` row of a controller log."""
    try:
        lines = path.read_text(encoding="utf-8").split("\n")[:-1]
    except OSError:
        return np.zeros(0)
    rows = list(csv.reader(lines))
    if not rows:
        return np.zeros(0)
    cols = {c: i for i, c in enumerate(rows[0])}
    keys = ("x_n_m", "y_e_m", "z_d_m", "ref_x_n_m", "ref_y_e_m", "ref_z_d_m")
    if "phase" not in cols or not all(k in cols for k in keys):
        return np.zeros(0)
    out = []
    for r in rows[1:]:
        if len(r) != len(rows[0]) or r[cols["phase"]] != "track":
            continue
        v = [float(r[cols[k]]) for k in keys]
        out.append(math.dist(v[:3], v[3:]))
    return np.asarray(out)


async def run_restart_soak(config: RestartSoakConfig | None = None,
                           out_dir: Path | None = None) -> RestartSoakReport:
    """Run the repeated-restart soak and return its report (module docstring).

    ``out_dir`` holds one flight directory per daemon (``daemon_00`` ...) and the daemons'
    TOML config; a temporary directory is used (and removed) when None.
    """
    import tempfile

    cfg = config if config is not None else RestartSoakConfig()
    if out_dir is None:
        with tempfile.TemporaryDirectory(prefix="pmpc-restarts-") as tmp:
            return await run_restart_soak(cfg, Path(tmp))
    from sim_bridge.scenario import named_scenario
    from sim_bridge.sim import Simulation
    from sim_bridge.vehicle import LinkConfig, SimVehicle, VehicleConfig

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    report = RestartSoakReport(cfg)
    port = free_udp_port()
    lc = LinkConfig(f"udpout://127.0.0.1:{port}", "offboard", "onboard")
    wall0 = time.monotonic()
    sim = Simulation(scenario=named_scenario(cfg.scenario, seed=cfg.seed), seed=cfg.seed)
    async with SimVehicle(VehicleConfig(links=(lc,), seed=cfg.seed), simulation=sim) as veh:
        veh.simulation.autopilot.set_param("COM_OBL_RC_ACT", cfg.offboard_loss_action)
        run = _Run(cfg, out_dir, veh, port)
        watcher = asyncio.create_task(run.watch())
        try:
            for i in range(cfg.restarts + 1):
                rec = RestartRecord(i, str(cfg.kind), out_dir / f"daemon_{i:02d}")
                report.records.append(rec)
                t_stop = math.nan
                hover = cfg.kind is RestartKind.SIGKILL and i > 0
                resume = cfg.kind is RestartKind.RESUME and i > 0
                # resume: each daemon is killed while tracking, the last one lands (SIGTERM)
                how = cfg.kind
                if cfg.kind is RestartKind.RESUME:
                    how = RestartKind.GRACEFUL if i == cfg.restarts else RestartKind.SIGKILL
                try:
                    if hover:
                        t_stop = await run.refused_daemon(rec)
                    else:
                        t_stop = await run.commanding_daemon(rec, how)
                except _Aborted as exc:
                    report.error = f"daemon {i}: {exc}"
                    rec.problems.append(str(exc))
                    await run.kill_leftover()
                    if not rec.stopped_by:
                        rec.stopped_by = "killed"
                    rec.end_t_s = run.t_s
                _analyse(run, rec, run.t_s, t_stop, hover_expected=hover,
                         resume_expected=resume)
                log.info("restart %d: %s", i, "ok" if rec.ok else "; ".join(rec.problems))
                if report.error is not None:
                    break
        finally:
            await run.kill_leftover()
            watcher.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await watcher
            report.vehicle_failure = repr(veh.failure) if veh.failure is not None else None
        arms = [a for a in run.tap.arm_commands if a.arm]
        report.arm_events = sum(1 for a in arms if not a.armed_before and a.armed_after)
        report.arms_while_armed = sum(1 for a in arms if a.armed_before)
    report.wall_s = time.monotonic() - wall0
    return report


def _f(v: float, fmt: str = "5.2f") -> str:
    return format(v, fmt) if math.isfinite(v) else "-".rjust(len(format(0.0, fmt)))


def format_restart_table(report: RestartSoakReport) -> list[str]:
    """Return the per-restart table and the soak row (faults, survived, second arms, lost)."""
    cfg = report.config
    head = (f"{'#':>3s} {'stop':10s} {'exit':>4s} {'recon s':>7s} {'track s':>7s} "
            f"{'err m':>6s} {'max m':>6s} {'arms':>4s} {'tdown':>5s} {'csv':>5s} {'tlog':>5s} "
            f"outcome / problems")
    lines = [f"daemon restarts ({cfg.kind}, K={cfg.restarts}, {cfg.scenario}, COM_OBL_RC_ACT="
             f"{cfg.offboard_loss_action}, seed={cfg.seed}, {report.wall_s:.0f} s wall):",
             head, "-" * len(head)]
    for r in report.records:
        end = r.outcome or ("killed" if r.stopped_by == "killed" else "")
        if r.reason:
            end += " (refused: already armed)" if ALREADY_ARMED in r.reason else \
                f" ({r.reason[:44]})"
        if cfg.kind is RestartKind.RESUME and r.index > 0:
            end += f"; resumed, moved {_f(r.switch_dev_m, '.3f').strip()} m until the approach"
        if r.failsafe:
            end += f"; vehicle {r.mode_at_end} (failsafe {r.failsafe})"
        tail = "; ".join(r.problems) if r.problems else f"ok  {end}"
        rc = "-" if r.returncode is None else str(r.returncode)
        lines.append(f"{r.index:3d} {r.stopped_by:10s} {rc:>4s} {_f(r.reconnect_s, '7.2f')} "
                     f"{_f(r.back_to_tracking_s, '7.2f')} {_f(r.pos_error_m, '6.3f')} "
                     f"{_f(r.pos_error_max_m, '6.3f')} {r.arm_commands:4d} {r.touchdowns:5d} "
                     f"{r.logs.csv_rows:5d} {r.logs.tlog_frames:5d} {tail}")
    lines += [
        f"{'faults injected':28s} {report.faults_injected}",
        f"{'survived':28s} {report.survived}/{cfg.restarts}",
        f"{'second arms':28s} {report.second_arms} (must be 0)",
        f"{'data lost':28s} {report.data_lost} (must be none)",
    ]
    if report.error or report.vehicle_failure:
        lines.append(f"{'run stopped':28s} {report.error or report.vehicle_failure}")
    return lines


def format_restart_row(report: RestartSoakReport) -> str:
    """Return the one-line soak summary of a restart run."""
    cfg = report.config
    return (f"restarts {cfg.kind:8s} K={cfg.restarts:<3d} faults injected "
            f"{report.faults_injected:3d}  survived {report.survived:3d}/{cfg.restarts:<3d} "
            f"second arms {report.second_arms}  data lost {report.data_lost}"
            f"{'' if report.ok else '  FAILED'}")
