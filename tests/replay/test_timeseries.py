"""Resampling, frame conversion, segmentation and transitions of ``build_series``."""

from __future__ import annotations

import numpy as np
import pytest

from pmpc_offboard.algorithm.layout import EULER, EULER_RATES, POS, VEL
from pmpc_offboard.errors import InputError, LogFormatError
from pmpc_offboard.replay.build import build_series
from pmpc_offboard.replay.timeseries import (
    Channel,
    RawLog,
    SeriesConfig,
)
from tests.replay.conftest import Truth


def make_raw(truth: Truth, t_end: float = 20.0, with_input: bool = True) -> RawLog:
    """A RawLog of the analytic flight with PX4-like topic rates and phase offsets."""
    t_pos = np.arange(0.003, t_end, 0.1)  # 10 Hz
    t_att = np.arange(0.011, t_end, 0.05)  # 20 Hz
    t_rat = np.arange(0.0, t_end, 0.02)  # 50 Hz
    raw = RawLog(source="synthetic", format="test")
    raw.pos_ned_m = Channel(t_pos, truth.pos(t_pos), "pos")
    raw.vel_ned_m_s = Channel(t_pos, truth.vel(t_pos), "vel")
    raw.q_wxyz = Channel(t_att, truth.quat(t_att), "q")
    raw.rates_frd_rad_s = Channel(t_rat, truth.body_rates(t_rat), "rates")
    if with_input:
        raw.thrust_norm = Channel(t_rat, truth.thrust(t_rat), "thrust")
        raw.att_sp_euler_rad = Channel(t_att, truth.euler(t_att), "att_sp")
    raw.airborne = Channel(np.array([0.0]), np.array([1.0]), "air")
    return raw


def test_resampling_reproduces_an_analytic_flight(truth: Truth) -> None:
    # GIVEN topics at 10, 20 and 50 Hz with different phases
    raw = make_raw(truth)
    # WHEN resampled onto 50 Hz
    s = build_series(raw, SeriesConfig(rate_hz=50.0))
    # THEN the time base is uniform and every state component matches the analytic flight
    assert np.allclose(np.diff(s.t_s), 0.02)
    assert len(s.segment_list) == 1
    t = s.t_s
    assert np.max(np.abs(s.state[:, POS] - truth.pos(t))) < 0.01  # linear interp of 10 Hz
    assert np.max(np.abs(s.state[:, VEL] - truth.vel(t))) < 0.005
    ang_err = (s.state[:, EULER] - truth.euler(t) + np.pi) % (2 * np.pi) - np.pi
    assert np.max(np.abs(ang_err)) < 1e-3
    # Euler-angle RATES, not body rates (the paper's V_a)
    assert np.max(np.abs(s.state[:, EULER_RATES] - truth.euler_rates(t))) < 2e-3
    assert np.max(np.abs(s.u[:, 0] - truth.thrust(t))) < 0.01  # held 50 Hz thrust


def test_quaternion_sign_flips_do_not_disturb_interpolation(truth: Truth) -> None:
    # GIVEN a log whose quaternions alternate between q and -q (same rotations)
    raw = make_raw(truth)
    assert raw.q_wxyz is not None
    q = raw.q_wxyz.values.copy()
    q[1::2] *= -1.0
    raw.q_wxyz = Channel(raw.q_wxyz.t_s, q, "q")
    s = build_series(raw)
    # THEN the attitude is still the analytic one
    err = (s.state[:, EULER] - truth.euler(s.t_s) + np.pi) % (2 * np.pi) - np.pi
    assert np.max(np.abs(err)) < 1e-3


def test_yaw_interpolates_the_short_way_across_pi(truth: Truth) -> None:
    # GIVEN yaw given as Euler angles at 2 Hz across the ±π wrap
    t = np.arange(0.0, 4.0, 0.5)
    raw = make_raw(truth, t_end=4.0)
    raw.q_wxyz = None
    raw.euler_rad = Channel(t, truth.euler(t), "euler")
    s = build_series(raw, SeriesConfig(min_gap_s=1.0))
    # THEN interpolated yaw never swings through zero (a long-way interpolation would)
    yaw = s.state[:, 8]
    assert np.all(np.abs(yaw) > 2.0)


def test_a_gap_in_a_state_topic_splits_segments(truth: Truth) -> None:
    # GIVEN 1 s without position samples
    raw = make_raw(truth)
    assert raw.pos_ned_m is not None
    keep = (raw.pos_ned_m.t_s < 8.0) | (raw.pos_ned_m.t_s > 9.0)
    raw.pos_ned_m = Channel(raw.pos_ned_m.t_s[keep], raw.pos_ned_m.values[keep], "pos")
    s = build_series(raw)
    # THEN two segments, none covering the gap
    segs = list(s.segments())
    assert len(segs) == 2
    assert segs[0].t_end_s < 8.0 and segs[1].t_start_s > 8.9
    assert not s.valid[(s.t_s > 8.1) & (s.t_s < 8.9)].any()


def test_estimator_reset_and_position_jump_split_segments(truth: Truth) -> None:
    # GIVEN an estimator reset at 6 s and an unreported 4 m position step at 14 s
    raw = make_raw(truth)
    raw.reset_t_s = [6.0]
    assert raw.pos_ned_m is not None
    p = raw.pos_ned_m.values.copy()
    p[raw.pos_ned_m.t_s > 14.0, 0] += 4.0
    raw.pos_ned_m = Channel(raw.pos_ned_m.t_s, p, "pos")
    s = build_series(raw)
    # THEN three segments split at the reset and the jump
    segs = list(s.segments())
    assert len(segs) == 3
    assert abs(segs[1].t_start_s - 6.0) < 0.03
    assert 13.9 < segs[2].t_start_s < 14.2
    # AND no transition straddles a split: every S is the next S_prev within a segment
    for seg in segs:
        sp, _, sn = s.transitions(seg)
        assert sp.shape[0] == seg.n - 1
        assert np.array_equal(sp[1:], sn[:-1])
        assert np.max(np.abs(sn[:, 0] - sp[:, 0])) < 0.1


def test_transitions_are_what_alg3_stores(truth: Truth) -> None:
    s = build_series(make_raw(truth))
    seg = s.segment_list[0]
    sp, up, sn = s.transitions(seg)
    # S_{k-1}, U_{k-1}, S_k on consecutive ticks of the uniform base
    assert np.array_equal(sp, s.state[seg.start : seg.stop - 1])
    assert np.array_equal(sn, s.state[seg.start + 1 : seg.stop])
    assert np.array_equal(up, s.u[seg.start : seg.stop - 1])
    # U is the setpoint in force (zero-order hold: latest sample at or before t)
    raw = make_raw(truth)
    assert raw.att_sp_euler_rad is not None
    k = seg.start + 7
    idx = np.searchsorted(raw.att_sp_euler_rad.t_s, s.t_s[k], side="right") - 1
    assert np.allclose(s.u[k, 1:], raw.att_sp_euler_rad.values[idx])


def test_ground_time_is_left_out_unless_asked(truth: Truth) -> None:
    # GIVEN a land detector saying landed until 5 s and after 15 s
    raw = make_raw(truth)
    raw.airborne = Channel(np.array([0.0, 5.0, 15.0]), np.array([0.0, 1.0, 0.0]), "air")
    s = build_series(raw)
    segs = list(s.segments())
    assert len(segs) == 1
    assert 4.99 <= segs[0].t_start_s <= 5.03 and segs[0].t_end_s < 15.0
    # WHEN ground time is asked for THEN the whole flight is one segment
    s_all = build_series(raw, SeriesConfig(include_ground=True))
    assert len(s_all.segment_list) == 1 and s_all.segment_list[0].t_start_s < 1.0


def test_without_land_detector_airborne_is_height_above_arming(truth: Truth) -> None:
    raw = make_raw(truth)
    raw.airborne = None
    assert raw.pos_ned_m is not None
    t = raw.pos_ned_m.t_s
    z = np.where(t < 5.0, 0.0, -5.0)  # on the ground (z = 0) until 5 s, then at 5 m
    p = raw.pos_ned_m.values.copy()
    p[:, 2] = z
    raw.pos_ned_m = Channel(t, p, "pos")
    raw.vel_ned_m_s = None  # the step would be a jump otherwise
    raw.armed = Channel(np.array([1.0]), np.array([1.0]), "armed")
    s = build_series(raw, SeriesConfig(jump_m=100.0))
    assert s.segment_list[0].t_start_s > 4.8
    assert any("no land detector" in w for w in s.warnings)


def test_missing_state_is_a_clear_error(truth: Truth) -> None:
    raw = make_raw(truth)
    raw.q_wxyz = None
    raw.missing_hint = {"attitude": "vehicle_attitude q"}
    msg = r"missing attitude \(vehicle_attitude q\).*No replay mode"
    with pytest.raises(LogFormatError, match=msg):
        build_series(raw)


def test_missing_input_leaves_shadow_and_report(truth: Truth) -> None:
    s = build_series(make_raw(truth, with_input=False))
    assert s.available_modes == ("shadow", "report")
    s.require("shadow")
    msg = r"'fit' is not possible.*commanded input.*shadow, report"
    with pytest.raises(LogFormatError, match=msg):
        s.require("fit")
    sp, up, _ = s.transitions(0)
    assert sp.shape[0] == 0 and up.shape == (0, 4)


def test_config_is_validated() -> None:
    with pytest.raises(InputError, match="rate_hz"):
        SeriesConfig(rate_hz=0.0)
    with pytest.raises(InputError, match="jump_m"):
        SeriesConfig(jump_m=float("nan"))


def test_channel_sorts_and_drops_duplicate_stamps() -> None:
    ch = Channel(np.array([2.0, 1.0, 1.0, np.nan]), np.array([20.0, 10.0, 11.0, 0.0]), "x")
    assert np.array_equal(ch.t_s, [1.0, 2.0])
    assert np.array_equal(ch.values[:, 0], [10.0, 20.0])
