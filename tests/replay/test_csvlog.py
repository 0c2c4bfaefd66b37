"""CSV readers: the controller log of a flight directory, generic tables, PX4 per-topic exports."""

from __future__ import annotations

import contextlib
import io
import json
from pathlib import Path

import numpy as np
import pytest

from pmpc_offboard.algorithm.layout import STATE_NAMES
from pmpc_offboard.errors import LogFormatError
from pmpc_offboard.replay import detect_format, read_log
from tests.replay.conftest import MOTOR_FAILURE_ULG, Truth

TAKEOFF_S = 2.0


def write_controller_log(path: Path, truth: Truth, seconds: float = 8.0) -> np.ndarray:
    """Write a 50 Hz controller log in the service recorder's column layout; return t.

    A smooth climb from the ground to the analytic flight's start for TAKEOFF_S, then the
    analytic flight (at time t - TAKEOFF_S).
    """
    t = np.arange(0.0, seconds + TAKEOFF_S, 0.02)
    tf = np.maximum(t - TAKEOFF_S, 0.0)
    state = np.hstack([truth.pos(tf), truth.vel(tf), truth.euler(tf), truth.euler_rates(tf)])
    tau = np.clip(t / TAKEOFF_S, 0.0, 1.0)
    climb = t < TAKEOFF_S
    state[climb, 2] = -5.0 * (3 * tau[climb] ** 2 - 2 * tau[climb] ** 3)
    state[climb, 5] = -5.0 * (6 * tau[climb] - 6 * tau[climb] ** 2) / TAKEOFF_S
    state[climb, 3:5] = 0.0
    u = np.column_stack([truth.thrust(tf), truth.euler(tf)])
    cols = ["t_vehicle_s", "t_traj_s", "phase", "mode", "kind", *STATE_NAMES,
            "ref_x_n_m", "ref_y_e_m", "ref_z_d_m", *[f"u_sent_{i}" for i in range(4)]]  # fmt: skip
    lines = [",".join(cols)]
    for k in range(t.size):
        vals = [repr(float(t[k])), "nan", "track", "OFFBOARD", "track"]
        vals += [repr(float(x)) for x in state[k]]
        vals += [repr(float(x)) for x in truth.pos(tf[k : k + 1])[0]]
        vals += [repr(float(x)) for x in u[k]]
        lines.append(",".join(vals))
    path.write_text("\n".join(lines) + "\n")
    return t


def test_flight_directory_controller_log(tmp_path: Path, truth: Truth) -> None:
    # GIVEN a flight directory as the daemon leaves it
    d = tmp_path / "flight"
    d.mkdir()
    t = write_controller_log(d / "controller.csv", truth)
    (d / "summary.json").write_text(json.dumps({"interface": "attitude"}))
    assert detect_format(d) == "flight-dir"
    s = read_log(d)
    # THEN no land detector: airborne by height, from early in the climb to the end
    assert s.available_modes == ("fit", "shadow", "report")
    assert len(s.segment_list) == 1
    seg = s.segment_list[0]
    assert 0.2 < seg.t_start_s < 1.0 and seg.t_end_s > t[-1] - 0.05
    # AND state and input are those logged (after the climb: the analytic flight)
    flight = (s.segment_id >= 0) & (s.t_s >= TAKEOFF_S)
    tf = s.t_s[flight] - TAKEOFF_S
    assert np.allclose(s.state[flight][:, 9:12], truth.euler_rates(tf), atol=1e-6)
    assert np.allclose(s.u[flight, 0], truth.thrust(tf), atol=1e-6)
    assert np.allclose(s.pos_sp_ned_m[flight], truth.pos(tf), atol=1e-6)


def test_flight_directory_rates_interface(tmp_path: Path, truth: Truth) -> None:
    d = tmp_path / "flight"
    d.mkdir()
    write_controller_log(d / "controller.csv", truth)
    (d / "summary.json").write_text(json.dumps({"config": {"interface": "rates"}}))
    s = read_log(d)
    inside = s.segment_id >= 0
    assert np.isnan(s.u[inside]).all() and np.isfinite(s.u_rates[inside]).all()
    assert "rates_setpoint" in s.channel_sources


def test_a_line_cut_by_a_crash_is_skipped(tmp_path: Path, truth: Truth) -> None:
    log = tmp_path / "controller.csv"
    write_controller_log(log, truth)
    text = log.read_text()
    log.write_text(text[: len(text) - 40])  # the daemon died mid-line
    s = read_log(log)
    assert s.frames_skipped == 1
    assert any("unreadable" in w for w in s.warnings)


def test_generic_csv_with_short_names_and_quaternions(tmp_path: Path, truth: Truth) -> None:
    t = np.arange(0.0, 5.0, 0.1)
    q = truth.quat(t)
    p = truth.pos(t)
    rows = ["time_boot_ms,x,y,z,qw,qx,qy,qz,landed"]
    for k in range(t.size):
        rows.append(",".join(str(v) for v in [int(t[k] * 1000), *p[k], *q[k], "false"]))
    f = tmp_path / "export.csv"
    f.write_text("\n".join(rows))
    s = read_log(f)
    # velocity and rates differentiated, no input: fit unavailable, with the reason
    assert any("velocity differentiated" in w for w in s.warnings)
    assert "fit" not in s.available_modes and "thrust_norm" in s.unavailable["fit"]
    inside = s.segment_id >= 0
    assert np.allclose(s.state[inside][:, 3:6], truth.vel(s.t_s[inside]), atol=0.1)


def test_px4_per_topic_csv_export_matches_the_ulog(tmp_path: Path) -> None:
    from pyulog.ulog2csv import convert_ulog2csv

    with contextlib.redirect_stdout(io.StringIO()):
        convert_ulog2csv(str(MOTOR_FAILURE_ULG), None, str(tmp_path), ",", None, None)
    assert detect_format(tmp_path) == "px4-csv"
    s_csv = read_log(tmp_path)
    s_ulg = read_log(MOTOR_FAILURE_ULG)
    assert [(g.start, g.stop) for g in s_csv.segments()] == [
        (g.start, g.stop) for g in s_ulg.segments()
    ]
    assert np.nanmax(np.abs(s_csv.state - s_ulg.state)) < 1e-4
    # one file of the export stands for the whole export
    one = next(tmp_path.glob("*_vehicle_attitude_0.csv"))
    assert read_log(one).format == "px4-csv"


def test_csv_without_time_or_state_is_a_clear_error(tmp_path: Path) -> None:
    f = tmp_path / "a.csv"
    f.write_text("x,y,z\n1,2,3\n")
    with pytest.raises(LogFormatError, match="no time column"):
        read_log(f)
    f.write_text("t_s,foo\n1,2\n2,3\n")
    with pytest.raises(LogFormatError, match="missing position"):
        read_log(f)
