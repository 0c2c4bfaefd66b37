"""MAVLink .tlog reader: the real ArduCopter log (corrupt frames) and synthetic PX4-like logs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from pmpc_offboard.algorithm.layout import EULER, POS
from pmpc_offboard.errors import LogFormatError
from pmpc_offboard.link.tlog_io import scan_tlog, tlog_record
from pmpc_offboard.replay import read_log
from pmpc_offboard.replay.tlog import read_tlog
from tests.replay.conftest import DRONEKIT_TLOG, Truth


@pytest.fixture(scope="module")
def dronekit():  # type: ignore[no-untyped-def]
    return read_tlog(DRONEKIT_TLOG)


def test_dronekit_tlog_reads_and_counts_corrupt_frames(dronekit) -> None:  # type: ignore[no-untyped-def]
    s = dronekit
    assert s.format == "tlog"
    # pymavlink's own robust parser reports 1314 BAD_DATA (CRC) frames in this file
    assert s.frames_skipped == 1314
    # 7 arm cycles; short hops are dropped but most flights remain
    assert len(s.segment_list) >= 5
    assert s.airborne_duration_s > 200.0
    assert np.isfinite(s.state[s.segment_id >= 0]).all()
    # The vehicle rebooted during the log: the clock is stitched, time stays increasing
    assert np.all(np.diff(s.t_s) > 0)
    assert any("reboot" in w for w in s.warnings)


def test_dronekit_tlog_has_no_input_so_fit_is_unavailable(dronekit) -> None:  # type: ignore[no-untyped-def]
    s = dronekit
    assert s.available_modes == ("shadow", "report")
    assert "ATTITUDE_TARGET" in s.unavailable["fit"]
    with pytest.raises(LogFormatError, match=r"'fit' is not possible.*shadow, report"):
        s.require("fit")


# --------------------------------------------------------------------------------------------
# Synthetic PX4-like tlog: vehicle (sysid 1) telemetry + offboard controller (sysid 255) setpoints


def _record(mav: mavlink2.MAVLink, msg: mavlink2.MAVLink_message, t_us: int) -> bytes:
    return tlog_record(t_us, msg.pack(mav))


def write_tlog(
    path: Path, truth: Truth, seconds: float = 10.0, boot_offset_s: float = 100.0
) -> int:
    """Write a 50 Hz MAVLink 2 tlog of the analytic flight; return the number of records."""
    veh = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    gcs = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    out = bytearray()
    n = 0
    wall0 = 1_700_000_000_000_000
    for k in range(int(seconds * 50)):
        t = k / 50.0
        tb = t + boot_offset_s
        ms = round(tb * 1000)
        wall = wall0 + int(t * 1e6)
        ta = np.array([t])
        p, v, e = truth.pos(ta)[0], truth.vel(ta)[0], truth.euler(ta)[0]
        pqr = truth.body_rates(ta)[0]
        if k % 50 == 0:
            armed = 128 if t >= 1.0 else 0
            out += _record(
                veh, mavlink2.MAVLink_heartbeat_message(2, 12, 1 | armed, 6 << 16, 4, 3), wall
            )
            out += _record(gcs, mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3), wall)
            landed = 2 if t >= 2.0 else 1
            out += _record(veh, mavlink2.MAVLink_extended_sys_state_message(0, landed), wall)
            n += 3
        out += _record(veh, mavlink2.MAVLink_local_position_ned_message(ms, *p, *v), wall + 100)
        out += _record(veh, mavlink2.MAVLink_attitude_message(ms, *e, *pqr), wall + 200)
        q = truth.quat(ta)[0]
        sp = mavlink2.MAVLink_set_attitude_target_message(
            ms, 1, 1, 7, q.tolist(), 0.0, 0.0, 0.0, float(truth.thrust(ta)[0])
        )
        out += _record(gcs, sp, wall + 300)
        n += 3
    path.write_bytes(bytes(out))
    return n


def test_synthetic_px4_tlog_round_trips(tmp_path: Path, truth: Truth) -> None:
    # GIVEN a tlog of a known flight, with the controller's SET_ATTITUDE_TARGET in it
    log = tmp_path / "flight.bin"  # the name does not matter: detection is by content
    write_tlog(log, truth)
    s = read_log(log)
    assert s.format == "tlog" and s.frames_skipped == 0
    assert s.available_modes == ("fit", "shadow", "report")
    # THEN airborne from EXTENDED_SYS_STATE (in air from 2 s), vehicle clock time base
    seg = s.segment_list[0]
    assert abs(seg.t_start_s - 102.0) < 0.05
    t = s.t_s[seg.start : seg.stop] - 100.0
    st = s.state[seg.start : seg.stop]
    assert np.max(np.abs(st[:, POS] - truth.pos(t))) < 2e-3
    err = (st[:, EULER] - truth.euler(t) + np.pi) % (2 * np.pi) - np.pi
    assert np.max(np.abs(err)) < 1e-3
    # AND the commanded input is what the controller sent
    u = s.u[seg.start : seg.stop]
    ok = np.isfinite(u).all(axis=1)
    assert ok.mean() > 0.95
    assert np.max(np.abs(u[ok, 0] - truth.thrust(t[ok]))) < 0.02
    assert s.channel_sources["thrust"] == "SET_ATTITUDE_TARGET.thrust"


def test_corrupt_frames_are_skipped_and_counted(tmp_path: Path, truth: Truth) -> None:
    # GIVEN a tlog with 3 frames damaged (payload byte flipped) and a run of garbage bytes
    good = tmp_path / "good.tlog"
    write_tlog(good, truth)
    data = bytearray(good.read_bytes())
    rng = np.random.default_rng(1)
    for off in (5_000, 20_000, 40_000):
        i = data.index(b"\xfd", off) + 12  # inside a frame's payload
        data[i] ^= 0xFF
    data[30_000:30_000] = bytes(rng.integers(0, 255, 300, dtype=np.uint8))
    bad = tmp_path / "bad.tlog"
    bad.write_bytes(bytes(data))
    # WHEN read THEN no error, the damage counted, the flight still there
    s = read_log(bad)
    scan = scan_tlog(bytes(data))
    assert scan.bad_crc >= 3 and scan.garbage_runs >= 1
    assert s.frames_skipped == scan.bad_crc + scan.garbage_runs
    assert s.airborne_duration_s > 7.0
    assert any("corrupt" in w for w in s.warnings)


def test_truncated_mid_frame_warns(tmp_path: Path, truth: Truth) -> None:
    log = tmp_path / "cut.tlog"
    write_tlog(log, truth)
    data = log.read_bytes()
    log.write_bytes(data[: len(data) - 13])
    s = read_log(log)
    assert any("truncated" in w for w in s.warnings)


def test_too_short_or_empty_tlog_is_a_clear_error(tmp_path: Path) -> None:
    short = tmp_path / "short.tlog"
    short.write_bytes(DRONEKIT_TLOG.read_bytes()[:20])  # timestamp + part of one frame
    with pytest.raises(LogFormatError, match="no MAVLink frame"):
        read_log(short)
    empty = tmp_path / "empty.tlog"
    empty.write_bytes(b"")
    with pytest.raises(LogFormatError, match="empty"):
        read_tlog(empty)


def test_gcs_heartbeats_do_not_make_the_vehicle_armed(tmp_path: Path) -> None:
    # GIVEN a GCS heartbeat with the armed bit (nonsense, but it happens) and a disarmed vehicle
    veh = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    gcs = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    out = bytearray()
    for k in range(200):
        ms, wall = 1000 + 20 * k, 10**15 + 20_000 * k
        out += _record(gcs, mavlink2.MAVLink_heartbeat_message(6, 8, 128, 0, 0, 3), wall)
        out += _record(veh, mavlink2.MAVLink_heartbeat_message(2, 12, 1, 0, 3, 3), wall)
        out += _record(
            veh, mavlink2.MAVLink_local_position_ned_message(ms, 0, 0, -5.0, 0, 0, 0), wall
        )
        out += _record(veh, mavlink2.MAVLink_attitude_message(ms, 0, 0, 0, 0, 0, 0), wall)
    log = tmp_path / "gcs.tlog"
    log.write_bytes(bytes(out))
    s = read_log(log)
    assert not s.airborne.any() and not s.segment_list
    assert s.available_modes == ("report",)
