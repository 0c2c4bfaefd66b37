"""Issue #7 leftover: repeated daemon restarts against one flying vehicle.

Short CI versions of ``tools/soak.py --restarts K``: the SIGKILL soak with K = 3 runs by
default (about 25 s wall), the graceful one (a whole take-off and landing per daemon, about
18 s each) is marked slow. The unit tests check the counters and the log checks themselves
on synthetic input, so a second arm or a damaged log cannot go unnoticed.
"""

from __future__ import annotations

import math
import struct
from pathlib import Path
from types import SimpleNamespace

import pytest
from pymavlink.dialects.v20 import common as mavlink

from pmpc_offboard.errors import ConfigError
from pmpc_offboard.reliability.restarts import (
    ALREADY_ARMED,
    CMD_ARM_DISARM,
    CommandTap,
    RestartKind,
    RestartRecord,
    RestartSoakConfig,
    RestartSoakReport,
    check_flight_dir,
    daemon_config_toml,
    format_restart_row,
    format_restart_table,
    run_restart_soak,
)
from pmpc_offboard.service.recorder import COLUMNS

# -- unit: configuration ---------------------------------------------------------------------


@pytest.mark.parametrize("kw, field", [
    ({"restarts": 0}, "restarts"),
    ({"restarts": 2.5}, "restarts"),
    ({"kind": "reboot"}, "kind"),
    ({"offboard_loss_action": 4}, "offboard_loss_action"),  # LAND ends the flight
    ({"offboard_s": math.nan}, "offboard_s"),
    ({"kill_window_s": -1.0}, "kill_window_s"),
    ({"phase_timeout_s": 1.0}, "phase_timeout_s"),
])
def test_config_rejects_bad_values_naming_the_field(kw, field):
    with pytest.raises(ConfigError, match=field):
        RestartSoakConfig(**kw)


def test_config_accepts_the_kind_as_text_and_the_daemon_toml_is_valid():
    import tomllib

    from pmpc_offboard.service.flight_config import FlightConfig

    cfg = RestartSoakConfig(kind="graceful", restarts=2)  # type: ignore[arg-type]
    assert cfg.kind is RestartKind.GRACEFUL
    fc = FlightConfig.from_dict(tomllib.loads(daemon_config_toml(cfg))["fly"])
    assert fc.trajectory == "hover" and fc.confirm_real_vehicle
    assert fc.pmpc["train_every_ticks"] == 0


# -- unit: the simulator's command tap ---------------------------------------------------------


class _FakeVehicle:
    """command_result like SimVehicle's: ARM/DISARM flips the autopilot's armed state."""

    def __init__(self) -> None:
        self.simulation = SimpleNamespace(t_s=0.0, autopilot=SimpleNamespace(armed=False))

    def command_result(self, command, p, peer=None):
        if command == CMD_ARM_DISARM:
            self.simulation.autopilot.armed = round(p[0]) == 1
        return 0, []


def test_command_tap_counts_arms_and_arms_while_armed():
    # GIVEN a vehicle whose command handler is tapped
    veh = _FakeVehicle()
    tap = CommandTap(veh)
    nan = math.nan
    # WHEN it gets: a stream request, an arm, a second arm (already armed), a disarm
    for t, cmd, p1 in ((0.5, 511, 32.0), (1.0, CMD_ARM_DISARM, 1.0), (2.0, CMD_ARM_DISARM, 1.0),
                       (3.0, CMD_ARM_DISARM, 0.0)):
        veh.simulation.t_s = t
        assert veh.command_result(cmd, (p1, nan, nan, nan, nan, nan, nan)) == (0, [])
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


def _assert_soak(rep: RestartSoakReport) -> None:
    table = "\n".join(format_restart_table(rep))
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
    _assert_soak(rep)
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
    _assert_soak(rep)
    for r in rep.records:
        # THEN each daemon took off once, tracked, landed (AUTO.LAND) and exited 0
        assert r.arm_events == 1 and r.returncode == 0 and r.outcome == "interrupted"
        assert r.touchdowns == 1 and r.landed_disarmed_at_end
        assert r.pos_error_max_m < 0.5
    assert rep.arm_events == 4 and rep.arms_while_armed == 0
