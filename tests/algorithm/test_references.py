"""References: eq. (27) helix in NED, analytic derivatives, target states, waypoints, factory."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pmpc_offboard.algorithm.references import (
    Circle,
    Figure8,
    Helix,
    Hover,
    Reference,
    Waypoint,
    WaypointFile,
    parse_waypoint_csv,
    reference_from_name,
    reference_names,
    tilt_from_acceleration,
)
from pmpc_offboard.constants import GRAVITY_M_S2
from pmpc_offboard.errors import ConfigError, InputError
from pmpc_offboard.frames import rotation_from_euler, wrap_angle
from sim_bridge.core.paper_frame import paper_to_ned_state

WAYPOINTS = (
    Waypoint(0.0, (0.0, 0.0, -1.0), 0.0),
    Waypoint(4.0, (4.0, 0.0, -1.0), 1.0),
    Waypoint(8.0, (4.0, 3.0, -2.0), 3.0),
    Waypoint(10.0, (0.0, 3.0, -2.0), -3.0),
)

ALL_REFERENCES = {
    "helix": Helix(),
    "helix-tangent": Helix(yaw="tangent"),
    "circle": Circle(radius_m=3.0, speed_m_s=1.5, yaw="tangent"),
    "figure8": Figure8(),
    "figure8-tangent": Figure8(yaw="tangent"),
    "hover": Hover((1.0, 2.0, -3.0), yaw_rad=0.5),
    "waypoints": WaypointFile(WAYPOINTS),
}


def test_helix_is_eq_27_in_ned() -> None:
    # GIVEN the paper's helix, started at 1 m altitude
    ref = Helix()
    t = np.array([0.0, 5.0, 10.0, 20.0, 40.0])
    s = ref.target_states(t)
    w = 0.05 * math.pi
    # THEN it is eq. (27) as printed (z up: x = 2 cos 0.05πt, y = 2 sin 0.05πt, z = 0.2 t, here
    # started 1 m up) taken to NED by the project's one frame map
    paper = np.zeros((t.size, 12))
    paper[:, 0], paper[:, 1], paper[:, 2] = 2 * np.cos(w * t), 2 * np.sin(w * t), 1.0 + 0.2 * t
    paper[:, 3], paper[:, 4], paper[:, 5] = -2 * w * np.sin(w * t), 2 * w * np.cos(w * t), 0.2
    ned = paper_to_ned_state(paper)
    np.testing.assert_allclose(s[:, :6], ned[:, :6], atol=1e-12)
    # i.e. counter-clockwise seen from above: from north towards west (y_e < 0 after t = 0)
    assert s[1, 1] < 0.0
    np.testing.assert_allclose(s[:, 2], -1.0 - 0.2 * t, atol=1e-12)
    assert np.all(np.diff(s[:, 2]) < 0)  # climbing: down-coordinate decreases
    # and its analytic velocity: tangential 2·0.05π m/s, vertical −0.2 m/s (up)
    np.testing.assert_allclose(np.hypot(s[:, 3], s[:, 4]), 2 * w, atol=1e-12)
    np.testing.assert_allclose(s[:, 5], -0.2, atol=1e-12)


def test_helix_start_altitude_and_centre_are_configurable() -> None:
    ref = Helix(center_ned_m=(10.0, -5.0, -3.0), radius_m=1.0)
    p = ref.sample(0.0).pos_ned_m
    np.testing.assert_allclose(p, [11.0, -5.0, -3.0])


@pytest.mark.parametrize("name", list(ALL_REFERENCES))
def test_analytic_velocity_and_acceleration_match_finite_differences(name: str) -> None:
    ref = ALL_REFERENCES[name]
    h = 1e-4
    for t in np.linspace(0.3, 9.7, 17):
        s0, sp, sm = ref.sample(t), ref.sample(t + h), ref.sample(t - h)
        np.testing.assert_allclose(
            (sp.pos_ned_m - sm.pos_ned_m) / (2 * h), s0.vel_ned_m_s, atol=1e-6
        )
        np.testing.assert_allclose(
            (sp.vel_ned_m_s - sm.vel_ned_m_s) / (2 * h), s0.acc_ned_m_s2, atol=1e-5
        )
        dyaw = float(wrap_angle(sp.yaw_rad - sm.yaw_rad)) / (2 * h)
        assert dyaw == pytest.approx(s0.yaw_rate_rad_s, abs=1e-5)


@pytest.mark.parametrize("name", list(ALL_REFERENCES))
def test_target_states_are_consistent_with_samples(name: str) -> None:
    ref = ALL_REFERENCES[name]
    assert isinstance(ref, Reference)
    t = np.linspace(0.0, 12.0, 1201)
    s = ref.target_states(t)
    assert s.shape == (1201, 12) and np.isfinite(s).all()
    for k in (0, 317, 1200):
        smp = ref.sample(float(t[k]))
        np.testing.assert_allclose(s[k, 0:3], smp.pos_ned_m)
        np.testing.assert_allclose(s[k, 3:6], smp.vel_ned_m_s)
        assert s[k, 8] == pytest.approx(smp.yaw_rad)
        assert s[k, 11] == pytest.approx(smp.yaw_rate_rad_s)
        # the target attitude points the thrust (−body z) along what the acceleration needs
        r = rotation_from_euler(*s[k, 6:9])
        need = np.array([0.0, 0.0, GRAVITY_M_S2]) - smp.acc_ned_m_s2
        np.testing.assert_allclose(r[:, 2], need / np.linalg.norm(need), atol=1e-12)
    # Euler rates are the time derivatives of the target angles (away from waypoint times,
    # where the rest-to-rest path's jerk, hence the tilt rate, jumps)
    dt = t[1] - t[0]
    d_angles = wrap_angle(np.diff(s[:, 6:9], axis=0)) / dt
    mid = 0.5 * (s[1:, 9:12] + s[:-1, 9:12])
    t_mid = 0.5 * (t[1:] + t[:-1])
    smooth = np.ones(t_mid.shape, dtype=bool)
    for tk in [w.t_s for w in WAYPOINTS] if isinstance(ref, WaypointFile) else []:
        smooth &= np.abs(t_mid - tk) > 1.5 * dt
    np.testing.assert_allclose(d_angles[smooth], mid[smooth], atol=2e-3)


def test_tilt_signs_follow_ned_frd() -> None:
    # accelerating north needs the nose down (negative pitch); east needs a right roll (positive)
    roll, pitch = tilt_from_acceleration(np.array([[1.0, 0, 0], [0, 1.0, 0]]), np.zeros(2))
    assert pitch[0] < 0 and abs(roll[0]) < 1e-12
    assert roll[1] > 0 and abs(pitch[1]) < 1e-12
    # with yaw = 90° (nose east), accelerating east is nose down again
    roll, pitch = tilt_from_acceleration(np.array([[0.0, 1.0, 0.0]]), np.array([math.pi / 2]))
    assert pitch[0] < 0 and abs(roll[0]) < 1e-12
    # hover: level
    roll, pitch = tilt_from_acceleration(np.zeros((1, 3)), np.zeros(1))
    assert roll[0] == 0.0 and pitch[0] == 0.0


def test_hover_targets_are_the_position_and_zero_motion() -> None:
    s = Hover((1.0, 2.0, -3.0), yaw_rad=0.5).target_states([0.0, 3.0])
    np.testing.assert_allclose(s[:, 0:3], [[1, 2, -3]] * 2)
    np.testing.assert_allclose(s[:, 3:6], 0.0)
    np.testing.assert_allclose(s[:, 6:8], 0.0, atol=1e-15)
    np.testing.assert_allclose(s[:, 8], 0.5)
    np.testing.assert_allclose(s[:, 9:12], 0.0, atol=1e-12)


def test_yaw_is_zero_by_default_and_tangent_on_request() -> None:
    t = np.linspace(0, 20, 11)
    np.testing.assert_array_equal(Helix().target_states(t)[:, 8], 0.0)
    s = Circle(yaw="tangent").target_states(t)
    np.testing.assert_allclose(wrap_angle(s[:, 8] - np.arctan2(s[:, 4], s[:, 3])), 0.0, atol=1e-12)
    # circle at 1 m/s on r = 2 m: constant yaw rate v/r
    np.testing.assert_allclose(s[:, 11], 0.5, atol=1e-12)


def test_figure8_peaks_at_the_configured_speed() -> None:
    ref = Figure8(size_m=3.0, peak_speed_m_s=2.0)
    t = np.linspace(0.0, 2 * math.pi / ref.omega_rad_s, 4001)
    speed = np.linalg.norm(ref.target_states(t)[:, 3:6], axis=1)
    assert speed.max() == pytest.approx(2.0, rel=1e-6)
    s = ref.target_states(t)
    assert s[:, 0].max() == pytest.approx(3.0, rel=1e-6)
    assert s[:, 1].max() == pytest.approx(1.5, rel=1e-5)


def test_circle_has_the_configured_radius_and_speed() -> None:
    s = Circle(radius_m=3.0, speed_m_s=1.5, center_ned_m=(1.0, 1.0, -2.0)).target_states(
        np.linspace(0, 30, 50)
    )
    np.testing.assert_allclose(np.hypot(s[:, 0] - 1.0, s[:, 1] - 1.0), 3.0)
    np.testing.assert_allclose(np.linalg.norm(s[:, 3:6], axis=1), 1.5)
    np.testing.assert_allclose(s[:, 2], -2.0)


def test_waypoints_are_reached_at_their_times_at_rest() -> None:
    ref = WaypointFile(WAYPOINTS)
    for wp in WAYPOINTS:
        smp = ref.sample(wp.t_s)
        np.testing.assert_allclose(smp.pos_ned_m, wp.pos_ned_m, atol=1e-12)
        np.testing.assert_allclose(smp.vel_ned_m_s, 0.0, atol=1e-12)
        np.testing.assert_allclose(smp.acc_ned_m_s2, 0.0, atol=1e-12)
        assert float(wrap_angle(smp.yaw_rad - wp.yaw_rad)) == pytest.approx(0.0, abs=1e-12)
    # before the first and after the last time the end points are held
    np.testing.assert_allclose(ref.sample(-5.0).pos_ned_m, WAYPOINTS[0].pos_ned_m)
    np.testing.assert_allclose(ref.sample(50.0).pos_ned_m, WAYPOINTS[-1].pos_ned_m)
    assert ref.end_t_s == 10.0


def test_waypoint_yaw_takes_the_shorter_arc() -> None:
    # from 3.0 rad to −3.0 rad the short way crosses ±π (0.28 rad), not 0 (6 rad)
    # (an increase of 2π − 6 rad in unwrapped yaw)
    ref = WaypointFile(WAYPOINTS)
    mid = ref.sample(9.0)
    assert abs(mid.yaw_rad) > 3.0
    assert mid.yaw_rate_rad_s > 0


def test_single_waypoint_is_a_hover() -> None:
    ref = WaypointFile((Waypoint(2.0, (1.0, 1.0, -1.0), 0.3),))
    s = ref.target_states([0.0, 2.0, 9.0])
    np.testing.assert_allclose(s[:, 0:3], [[1, 1, -1]] * 3)
    np.testing.assert_allclose(s[:, 3:6], 0.0)
    np.testing.assert_allclose(s[:, 8], 0.3)


def test_parse_waypoint_csv_with_header_comments_and_optional_yaw() -> None:
    text = """# mission
t_s, x_n_m, y_e_m, z_d_m, yaw_rad

0, 0, 0, -1, 0
5.5, 1.0, 2.0, -2.5, 1.57
9, 1.0, 2.0, -2.5
"""
    rows = parse_waypoint_csv(text)
    assert [r.t_s for r in rows] == [0.0, 5.5, 9.0]
    assert rows[1].pos_ned_m == (1.0, 2.0, -2.5) and rows[1].yaw_rad == 1.57
    assert rows[2].yaw_rad is None
    assert parse_waypoint_csv("0,0,0,-1\n1,1,0,-1\n")[1].pos_ned_m == (1.0, 0.0, -1.0)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("", "no waypoints"),
        ("# only a comment\n", "no waypoints"),
        ("0,0,0\n", "line 1: expected 4 or 5 columns"),
        ("0,0,0,-1\n1,a,0,-1\n", "line 2: not a number"),
        ("0,0,0,-1\n0,1,0,-1\n", "line 2: time 0.0 s does not increase"),
        ("0,0,0,nan\n", "line 1: non-finite"),
        ("time,x,y,z\n0,0,0,-1\n", "line 1: header"),
    ],
)
def test_parse_waypoint_csv_errors_name_the_line(text: str, match: str) -> None:
    with pytest.raises(InputError, match=match):
        parse_waypoint_csv(text)


def test_reference_from_name_builds_every_reference() -> None:
    assert set(reference_names()) == {"helix", "hover", "circle", "figure8", "waypoints"}
    helix = reference_from_name("helix", center_ned_m=[0, 0, -2], climb_m_s=0.1)  # TOML arrays
    assert isinstance(helix, Helix) and helix.center_ned_m == (0.0, 0.0, -2.0)
    assert isinstance(reference_from_name("Figure-8"), Figure8)
    assert isinstance(reference_from_name("hover", pos_ned_m=(0, 0, -5)), Hover)
    assert isinstance(reference_from_name("circle", speed_m_s=2.0), Circle)
    wp = reference_from_name("waypoints", csv_text="0,0,0,-1\n3,1,1,-1\n", yaw="tangent")
    assert isinstance(wp, WaypointFile) and len(wp.rows) == 2
    wp2 = reference_from_name("waypoints", rows=WAYPOINTS)
    assert isinstance(wp2, WaypointFile)


@pytest.mark.parametrize(
    ("name", "params", "match"),
    [
        ("spiral", {}, "unknown name 'spiral'"),
        ("helix", {"radius": 3.0}, "bad parameters"),
        ("helix", {"radius_m": 0.0}, "radius_m"),
        ("helix", {"omega_rad_s": math.nan}, "omega_rad_s"),
        ("helix", {"center_ned_m": (0, 0)}, "center_ned_m"),
        ("helix", {"yaw": "north"}, "yaw"),
        ("circle", {"speed_m_s": -1.0}, "speed_m_s"),
        ("figure8", {"peak_speed_m_s": 0}, "peak_speed_m_s"),
        ("hover", {"pos_ned_m": "here"}, "pos_ned_m"),
        ("waypoints", {}, "exactly one of"),
    ],
)
def test_bad_names_and_parameters_are_config_errors(name: str, params: dict, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        reference_from_name(name, **params)


def test_waypoint_file_rejects_bad_rows() -> None:
    with pytest.raises(ConfigError, match="non-empty"):
        WaypointFile(())
    with pytest.raises(ConfigError, match="increase strictly"):
        WaypointFile((Waypoint(1.0, (0, 0, 0)), Waypoint(1.0, (1, 0, 0))))
    with pytest.raises(ConfigError, match="t_s"):
        Waypoint(math.inf, (0, 0, 0))


def test_non_finite_times_are_input_errors() -> None:
    with pytest.raises(InputError, match="non-finite"):
        Helix().sample(math.nan)
    with pytest.raises(InputError, match="non-finite"):
        Helix().target_states([0.0, math.inf])
    with pytest.raises(InputError, match="one time"):
        Helix().sample(np.array([0.0, 1.0]))  # type: ignore[arg-type]
