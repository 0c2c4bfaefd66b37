"""Each daemon of a restart soak judged by the rules: arms, modes, touchdowns, tracking, logs."""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np

from pmpc_offboard.mavlink_enums import MavCmd
from pmpc_offboard.reliability.restarts.command_tap import CommandTap
from pmpc_offboard.reliability.restarts.flight_logs import (
    check_flight_dir,
    first_phase_t_s,
    track_errors,
)
from pmpc_offboard.reliability.restarts.records import RestartRecord, Sample
from pmpc_offboard.reliability.restarts.scenario import (
    ALREADY_ARMED,
    HOVER_NED_M,
    MAX_CSV_GAP_S,
    MAX_RECOVERY_ERROR_M,
    MAX_TLOG_GAP_S,
    RESUME_PHASE,
    RestartKind,
    RestartSoakConfig,
)

#: commands that fly the vehicle: none may reach one a failsafe holds
_FLIGHT_COMMANDS = (MavCmd.COMPONENT_ARM_DISARM, MavCmd.DO_SET_MODE, MavCmd.NAV_LAND,
                    MavCmd.NAV_TAKEOFF, MavCmd.NAV_RETURN_TO_LAUNCH)


class RunView(Protocol):
    """What the analysis reads of a run: its configuration, command tap and vehicle samples."""

    cfg: RestartSoakConfig
    tap: CommandTap
    samples: list[Sample]


def analyse_record(run: RunView, rec: RestartRecord, t1_s: float, t_stop_unix: float, *,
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
    rows = track_errors(rec.out_dir / "controller.csv")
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
        flight_cmds = sorted({c for c in cmds if c in _FLIGHT_COMMANDS})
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
            _check_graceful_stop(rec)
        if killed:
            _check_kill(cfg, rec, t_stop_unix)


def _note_tracking_error(rec: RestartRecord, rows: np.ndarray, when: str) -> None:
    """Record the RMS and worst tracking error of ``rows`` [m]; a problem if over the limit."""
    if rows.size:
        rec.pos_error_m = float(np.sqrt(np.mean(rows**2)))
        rec.pos_error_max_m = float(rows.max())
    if not (math.isfinite(rec.pos_error_max_m) and rec.pos_error_max_m < MAX_RECOVERY_ERROR_M):
        rec.problems.append(f"tracking error {rec.pos_error_max_m:.2f} m{when}")


def _check_graceful_stop(rec: RestartRecord) -> None:
    """A SIGTERMed daemon: exit 0 with outcome ``interrupted``, the vehicle landed and disarmed."""
    if rec.returncode != 0 or rec.outcome != "interrupted":
        rec.problems.append(f"graceful stop ended with exit {rec.returncode}, outcome "
                            f"{rec.outcome!r} ({rec.reason!r})")
    if not rec.landed_disarmed_at_end:
        rec.problems.append("not landed and disarmed after the graceful stop")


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


def _analyse_resumed(run: RunView, rec: RestartRecord, win: list[Sample], rows: np.ndarray,
                     cmds: list[int], t_stop_unix: float) -> None:
    """A ``--resume-airborne`` daemon against the failsafe-holding vehicle: take it back."""
    p = rec.problems
    if rec.arm_commands:
        p.append(f"{rec.arm_commands} ARM command(s) while resuming (no second arm allowed)")
    if MavCmd.NAV_TAKEOFF in cmds:
        p.append("a take-off command while resuming")
    if rec.offboard_entries != 1:
        p.append(f"{rec.offboard_entries} switches to OFFBOARD (expected 1)")
    if not math.isfinite(rec.back_to_tracking_s):
        p.append("never back to tracking")
    _note_tracking_error(rec, rows, " after resuming")
    # until the approach leg starts: pre-stream, OFFBOARD switch, hold (the approach itself
    # moves it from the failsafe's hold point to the reference start)
    t_end = first_phase_t_s(rec.out_dir / "controller.csv", ("approach", "track"))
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
        _check_graceful_stop(rec)
    else:
        p.append(f"ended by itself ({rec.outcome!r}: {rec.reason!r}) instead of tracking on")


def _distances(samples: list[Sample], point: tuple[float, float, float]) -> np.ndarray:
    if not samples:
        return np.zeros(0)
    pos = np.array([s.pos_ned_m for s in samples])
    return np.asarray(np.linalg.norm(pos - np.asarray(point), axis=1))
