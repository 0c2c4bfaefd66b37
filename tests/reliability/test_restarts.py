"""Repeated daemon restarts against one flying vehicle (the restart soak).

Short CI versions of ``tools/soak.py --restarts K``: the SIGKILL soak with K = 3 runs by
default (about 25 s wall), the graceful one (a whole take-off and landing per daemon, about
18 s each) is marked slow. The resume soak (``--resume-airborne`` daemons take the vehicle
back after each SIGKILL, about 13 s per daemon) runs with K = 1 by default (~30 s) and with
K = 3 marked slow. The unit tests check the counters and the log checks themselves
on synthetic input, so a second arm or a damaged log cannot go unnoticed.
"""

from __future__ import annotations

import json
import math
import struct
from pathlib import Path
from types import SimpleNamespace

import pytest
from pymavlink.dialects.v20 import common as mavlink

from pmpc_offboard.errors import ConfigError
from pmpc_offboard.mavlink_enums import MavCmd
from pmpc_offboard.reliability.restarts.analysis import analyse_record
from pmpc_offboard.reliability.restarts.command_tap import CommandTap
from pmpc_offboard.reliability.restarts.flight_logs import check_flight_dir
from pmpc_offboard.reliability.restarts.records import RestartRecord, RestartSoakReport, Sample
from pmpc_offboard.reliability.restarts.report import format_restart_row, format_restart_table
from pmpc_offboard.reliability.restarts.runner import run_restart_soak
from pmpc_offboard.reliability.restarts.scenario import (
    ALREADY_ARMED,
    RestartKind,
    RestartSoakConfig,
    daemon_config_toml,
)
from pmpc_offboard.service.recorder import COLUMNS
from sim_bridge.mavlink.commands import CommandEvent
from tests.realtime import skip_if_overrun

# -- unit: configuration ---------------------------------------------------------------------


@pytest.mark.parametrize("kw, field", [
    ({"restarts": 0}, "restarts"),
    ({"restarts": 2.5}, "restarts"),
    ({"kind": "reboot"}, "kind"),
    ({"offboard_loss_action": 4}, "offboard_loss_action"),  # LAND ends the flight
    ({"offboard_s": math.nan}, "offboard_s"),
    ({"kill_window_s": -1.0}, "kill_window_s"),
    ({"phase_timeout_s": 1.0}, "phase_timeout_s"),
    # a failsafe into POSCTL leaves the vehicle to a pilot: the daemon would refuse to resume
    ({"kind": "resume", "offboard_loss_action": 0}, "offboard_loss_action"),
])
def test_config_rejects_bad_values_naming_the_field(kw, field):
    with pytest.raises(ConfigError, match=field):
        RestartSoakConfig(**kw)


def test_config_accepts_the_kind_as_text_and_the_daemon_toml_is_valid():
    import tomllib

    from pmpc_offboard.service.flight_config import FlightConfig

    cfg = RestartSoakConfig(kind="graceful", restarts=2)  # type: ignore[arg-type]
    assert cfg.kind is RestartKind.GRACEFUL
    assert RestartSoakConfig(kind="resume").kind is RestartKind.RESUME  # type: ignore[arg-type]
    fc = FlightConfig.from_dict(tomllib.loads(daemon_config_toml(cfg))["fly"])
    assert fc.trajectory == "hover" and fc.confirm_real_vehicle
    assert fc.pmpc["train_every_ticks"] == 0


# -- unit: the simulator's command tap ---------------------------------------------------------


class _FakeVehicle:
    """Runs commands like SimVehicle: ARM/DISARM flips armed; the observer sees each one."""

    def __init__(self) -> None:
        self.simulation = SimpleNamespace(t_s=0.0, autopilot=SimpleNamespace(armed=False))
        self.command_observer = None

    def command(self, command, p):
        ap = self.simulation.autopilot
        before = ap.armed
        if command == MavCmd.COMPONENT_ARM_DISARM:
            ap.armed = round(p[0]) == 1
        event = CommandEvent(self.simulation.t_s, command, p, 0, before, ap.armed, 0)
        assert self.command_observer is not None
        return self.command_observer(event)


def test_command_tap_counts_arms_and_arms_while_armed():
    # GIVEN a vehicle whose command handler is tapped
    veh = _FakeVehicle()
    tap = CommandTap(veh)
    nan = math.nan
    # WHEN it gets: a stream request, an arm, a second arm (already armed), a disarm
    arm = MavCmd.COMPONENT_ARM_DISARM
    for t, cmd, p1 in ((0.5, 511, 32.0), (1.0, arm, 1.0), (2.0, arm, 1.0), (3.0, arm, 0.0)):
        veh.simulation.t_s = t
        assert veh.command(cmd, (p1, nan, nan, nan, nan, nan, nan)) is None  # result kept
    # THEN the tap saw every command and classifies the arms
    assert [c for _, c in tap.commands] == [511, 400, 400, 400]
    arms = tap.arms_between(0.0, 10.0)
    assert [(a.armed_before, a.armed_after) for a in arms] == [(False, True), (True, True)]
    assert tap.first_command_after(0.7) == 1.0
    assert not tap.arm_commands[-1].arm and not veh.simulation.autopilot.armed


def test_second_arms_count_what_the_documented_path_does_not_allow():
    rec = [RestartRecord(i, "sigkill", Path(".")) for i in range(3)]
    rep = RestartSoakReport(RestartSoakConfig(restarts=2), records=rec, arm_events=1)
    assert rep.second_arms == 0 and rep.faults_injected == 2
    # a restarted daemon that re-arms an airborne vehicle is a second arm
    rep.arms_while_armed = 1
    assert rep.second_arms == 1 and not rep.ok
    # graceful: one arm per daemon flight is allowed, two by one daemon are not
    rec_g = [RestartRecord(i, "graceful", Path("."), arm_events=1) for i in range(3)]
    cfg_g = RestartSoakConfig(restarts=2, kind=RestartKind.GRACEFUL)
    rep_g = RestartSoakReport(cfg_g, records=rec_g, arm_events=3)
    assert rep_g.second_arms == 0
    rec_g[1].arm_events = 2
    assert rep_g.second_arms == 1
    # data lost counts the daemons whose logs failed their check
    rec_g[2].problems.append("logs: csv ValueError")
    assert rep_g.data_lost == 1
    assert "second arms" in "\n".join(format_restart_table(rep_g))
    assert "FAILED" in format_restart_row(rep_g)


def test_resume_soak_counts_any_arm_after_the_first_as_a_second_arm():
    rec = [RestartRecord(i, "resume", Path(".")) for i in range(3)]
    rep = RestartSoakReport(RestartSoakConfig(restarts=2, kind=RestartKind.RESUME),
                            records=rec, arm_events=1)
    assert rep.second_arms == 0
    rep.arm_events = 2  # a resumed daemon re-armed after a disarm
    assert rep.second_arms == 1 and not rep.ok


# -- unit: the resume record's checks on synthetic input ------------------------------------


def _resume_run(tmp: Path, commands: list[tuple[float, int, float]], *,
                failsafe_after_kill: bool = True):
    """A stand-in for the soak's run: tapped fake vehicle, watcher samples, one flight dir."""
    veh = _FakeVehicle()
    veh.simulation.autopilot.armed = True
    tap = CommandTap(veh)
    nan = math.nan
    for t, cmd, p1 in commands:
        veh.simulation.t_s = t
        veh.command(cmd, (p1, nan, nan, nan, nan, nan, nan))
    # the vehicle holds (the previous daemon's failsafe), is taken back into OFFBOARD at 1 s,
    # tracks, is killed at 2.99 s, and PX4's failsafe holds it again from 3 s
    def mode(i: int) -> str:
        return "OFFBOARD" if 50 <= i < 150 else "AUTO.LOITER"

    def fs(i: int) -> str | None:
        return "offboard_loss" if i < 50 or (i >= 150 and failsafe_after_kill) else None

    samples = [Sample(0.02 * i, mode(i), True, False, fs(i), (0.0, 0.0, -1.0 - 0.0001 * i))
               for i in range(160)]
    samples.insert(0, Sample(-0.02, "AUTO.LOITER", True, False, "offboard_loss",
                             (0.0, 0.0, -1.0)))
    run = SimpleNamespace(cfg=RestartSoakConfig(restarts=1, kind=RestartKind.RESUME), tap=tap,
                          samples=samples)
    out = _flight_dir(tmp, 150, cut=True)
    # the daemon's own phases: held until 2 s (pre-stream, OFFBOARD switch, hold), then tracked
    csv_path = out / "controller.csv"
    lines = csv_path.read_text().split("\n")
    i_ph = list(COLUMNS).index("phase")
    for k in range(1, 101):
        cells = lines[k].split(",")
        cells[i_ph] = "hold"
        lines[k] = ",".join(cells)
    csv_path.write_text("\n".join(lines))
    rec = RestartRecord(1, "resume", out, spawn_t_s=0.0, end_t_s=2.99, reconnect_s=1.0,
                        back_to_tracking_s=2.0, stopped_by="killed")
    return run, rec


def test_a_clean_resumed_daemon_passes_and_an_arm_or_takeoff_is_flagged(tmp_path):
    # GIVEN a resumed daemon that only asked for streams and OFFBOARD (176)
    run, rec = _resume_run(tmp_path / "a", [(0.1, 511, 32.0), (1.0, 176, 129.0)])
    analyse_record(run, rec, 3.2, 1_700_000_000.5, hover_expected=False,  # type: ignore[arg-type]
                   resume_expected=True)
    # THEN every expectation held; the switch moved the vehicle by 10 mm only
    assert rec.ok, rec.problems
    assert rec.offboard_entries == 1 and rec.arm_commands == 0
    assert rec.switch_dev_m == pytest.approx(0.01, abs=0.006)
    assert rec.failsafe == "offboard_loss"
    # GIVEN the same, but no failsafe after the kill (only the previous daemon's at the spawn)
    run, rec = _resume_run(tmp_path / "c", [(1.0, 176, 129.0)], failsafe_after_kill=False)
    analyse_record(run, rec, 3.2, 1_700_000_000.5, hover_expected=False,  # type: ignore[arg-type]
                   resume_expected=True)
    assert "no offboard-loss failsafe after the kill" in rec.problems
    # GIVEN one that re-armed the airborne vehicle and sent a take-off
    run, rec = _resume_run(tmp_path / "b", [(0.5, MavCmd.COMPONENT_ARM_DISARM, 1.0),
                                            (0.6, MavCmd.NAV_TAKEOFF, 0.0)])
    analyse_record(run, rec, 3.2, 1_700_000_000.5, hover_expected=False,  # type: ignore[arg-type]
                   resume_expected=True)
    # THEN both are problems and the arm counts as an arm while armed
    text = "; ".join(rec.problems)
    assert "ARM command" in text and "take-off" in text and rec.arms_while_armed == 1


# -- unit: flight directory checks ----------------------------------------------------------


def _row(t: float) -> list[str]:
    text = {"phase": "track", "mode": "OFFBOARD", "kind": "track", "status": "solved",
            "model_source": "nominal"}
    return [text.get(c, f"{t:.3f}" if c == "t_vehicle_s" else "0.5") for c in COLUMNS]


def _tlog(n: int) -> bytes:
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    out = b""
    for i in range(n):
        frame = bytes(mav.heartbeat_encode(2, 12, 1, 0, 4, 3).pack(mav))
        out += struct.pack(">Q", 1_700_000_000_000_000 + i * 100_000) + frame
    return out


def _flight_dir(tmp: Path, rows: int, *, cut: bool = False, tlog: bytes | None = None) -> Path:
    tmp.mkdir(parents=True, exist_ok=True)
    lines = [",".join(COLUMNS)] + [",".join(_row(0.02 * i)) for i in range(rows)]
    text = "\n".join(lines) + "\n"
    if cut:
        text += ",".join(_row(99.0))[:40]
    (tmp / "controller.csv").write_text(text)
    (tmp / "flight.tlog").write_bytes(_tlog(5) if tlog is None else tlog)
    return tmp


def test_flight_dir_check_accepts_a_cut_last_line_only_after_a_kill(tmp_path):
    d = _flight_dir(tmp_path / "a", 10, cut=True)
    ok = check_flight_dir(d, killed=True)
    assert ok.readable and ok.csv_rows == 10 and ok.csv_cut and ok.tlog_frames == 5
    assert ok.csv_last_t_s == pytest.approx(0.18)
    assert ok.tlog_last_unix_s == pytest.approx(1_700_000_000.4)
    assert not check_flight_dir(d, killed=False).readable


def test_flight_dir_check_rejects_bad_header_bad_rows_and_corrupt_tlog(tmp_path):
    d = _flight_dir(tmp_path / "b", 3)
    (d / "controller.csv").write_text("t,x\n1,2\n")
    assert "header" in str(check_flight_dir(d, killed=True).csv_error)
    d = _flight_dir(tmp_path / "c", 3)
    with (d / "controller.csv").open("a") as fh:
        fh.write(",".join(["zz"] * len(COLUMNS)) + "\n")
    assert check_flight_dir(d, killed=True).csv_error is not None
    good = _tlog(4)
    bad = bytearray(good)
    bad[len(good) // 2] ^= 0xFF  # a flipped byte in the middle: a bad CRC / garbage run
    d = _flight_dir(tmp_path / "d", 3, tlog=bytes(bad))
    chk = check_flight_dir(d, killed=True)
    assert chk.tlog_bad > 0 and not chk.readable
    d = _flight_dir(tmp_path / "e", 3, tlog=b"")
    assert not check_flight_dir(d, killed=True).readable
    (tmp_path / "f").mkdir()
    assert not check_flight_dir(tmp_path / "f", killed=True).readable


# -- integration: the restart soaks -----------------------------------------------------------


def _assert_soak(rep: RestartSoakReport, out_dir: Path) -> None:
    table = "\n".join(format_restart_table(rep))
    # whatever the machine's load: never a second arm, never a damaged log
    assert rep.second_arms == 0 and rep.data_lost == 0, table
    for summary in sorted(out_dir.glob("**/summary.json")):
        skip_if_overrun(json.loads(summary.read_text()).get("reason", ""), summary.parent.name)
    assert rep.error is None and rep.vehicle_failure is None, table
    assert len(rep.records) == rep.config.restarts + 1, table
    assert rep.ok, table
    assert rep.second_arms == 0 and rep.data_lost == 0, table
    for r in rep.records:
        assert math.isfinite(r.reconnect_s) and r.reconnect_s < 15.0, table
        assert r.unexpected_touchdowns == 0 and r.logs.readable, table


@pytest.mark.integration
@pytest.mark.timeout(120)
async def test_sigkill_restarts_never_arm_twice_nor_fight_the_failsafe(tmp_path):
    # GIVEN one simulated vehicle with the offboard-loss failsafe set to hold (COM_OBL_RC_ACT 5)
    # and a daemon flying it in OFFBOARD
    cfg = RestartSoakConfig(restarts=3, kind=RestartKind.SIGKILL, offboard_s=1.0,
                            kill_window_s=0.3, seed=1)
    # WHEN the daemon is SIGKILLed and a new one started, three times
    rep = await run_restart_soak(cfg, tmp_path)
    _assert_soak(rep, tmp_path)
    first, restarted = rep.records[0], rep.records[1:]
    # THEN the first daemon armed once and flew, its logs end at most 0.5 s before the kill,
    # and PX4's failsafe took the vehicle into hold
    assert first.arm_events == 1 and first.stopped_by == "killed"
    assert math.isfinite(first.back_to_tracking_s)
    assert first.csv_gap_s <= 0.5 and first.failsafe == "offboard_loss"
    # AND every restarted daemon reconnected, sent no ARM and no mode command, left the
    # vehicle armed in the failsafe's hold near its hover point
    assert rep.arm_events == 1 and rep.arms_while_armed == 0
    for r in restarted:
        assert r.arm_commands == 0 and r.offboard_entries == 0
        assert r.in_air_at_end and r.mode_at_end == "AUTO.LOITER"
        assert r.pos_error_max_m < 0.5
        # the documented path: the refusal (unless the kill came first)
        assert r.stopped_by == "killed" or ALREADY_ARMED in r.reason


@pytest.mark.integration
@pytest.mark.slow
@pytest.mark.timeout(240)
async def test_graceful_restarts_land_then_each_daemon_arms_once(tmp_path):
    # GIVEN one vehicle, WHEN each daemon gets SIGTERM while tracking and a new one starts
    cfg = RestartSoakConfig(restarts=3, kind=RestartKind.GRACEFUL, offboard_s=1.0, seed=2)
    rep = await run_restart_soak(cfg, tmp_path)
    _assert_soak(rep, tmp_path)
    for r in rep.records:
        # THEN each daemon took off once, tracked, landed (AUTO.LAND) and exited 0
        assert r.arm_events == 1 and r.returncode == 0 and r.outcome == "interrupted"
        assert r.touchdowns == 1 and r.landed_disarmed_at_end
        assert r.pos_error_max_m < 0.5
    assert rep.arm_events == 4 and rep.arms_while_armed == 0


def _assert_resumed(rep: RestartSoakReport, out_dir: Path) -> None:
    table = "\n".join(format_restart_table(rep))
    _assert_soak(rep, out_dir)
    first, restarted = rep.records[0], rep.records[1:]
    # the only arm of the whole run: daemon 0, from the ground
    assert first.arm_events == 1 and rep.arm_events == 1 and rep.arms_while_armed == 0, table
    for r in restarted:
        # every restarted daemon took the holding vehicle back: no ARM, one OFFBOARD switch,
        # tracking again, no jump at the switch, a small error after the recovery
        assert r.arm_commands == 0 and r.offboard_entries == 1, table
        assert math.isfinite(r.back_to_tracking_s) and r.back_to_tracking_s < 15.0, table
        assert r.switch_dev_m < 0.1 and r.pos_error_max_m < 0.5, table
    for r in restarted[:-1]:
        assert r.stopped_by == "killed" and r.failsafe == "offboard_loss", table
    last = restarted[-1]
    # the last one lands and disarms like a normal flight and its summary says it resumed
    assert last.stopped_by == "terminated" and last.returncode == 0, table
    assert last.outcome == "interrupted" and last.resumed is True, table
    assert last.landed_disarmed_at_end and last.touchdowns == 1, table


@pytest.mark.integration
@pytest.mark.timeout(120)
async def test_a_resumed_daemon_takes_the_flying_vehicle_back_without_a_second_arm(tmp_path):
    # GIVEN a daemon (with --resume-airborne) flying the vehicle in OFFBOARD
    cfg = RestartSoakConfig(restarts=1, kind=RestartKind.RESUME, offboard_s=1.0, seed=3)
    # WHEN it is SIGKILLed (PX4's failsafe holds) and a new one started with the flag
    rep = await run_restart_soak(cfg, tmp_path)
    # THEN the new one flies the vehicle again without arming it, and lands it at the end
    _assert_resumed(rep, tmp_path)


@pytest.mark.integration
@pytest.mark.slow
@pytest.mark.timeout(240)
async def test_resume_restarts_k3(tmp_path):
    cfg = RestartSoakConfig(restarts=3, kind=RestartKind.RESUME, offboard_s=1.0, seed=4)
    rep = await run_restart_soak(cfg, tmp_path)
    _assert_resumed(rep, tmp_path)
