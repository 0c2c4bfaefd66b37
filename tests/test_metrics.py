import math

import numpy as np
import pytest

from pmpc_offboard.errors import InputError
from pmpc_offboard.metrics import (
    PhaseSchedule,
    constraint_violation,
    convergence_time_s,
    percentiles_ms,
    recovery_time_s,
    tracking_metrics,
)


def _run(err_fn, t_end=40.0, dt=0.02):
    t = np.arange(0.0, t_end + 1e-9, dt)
    ref = np.zeros((t.size, 3))
    pos = np.zeros((t.size, 3))
    pos[:, 0] = [err_fn(x) for x in t]
    return t, pos, ref


def test_phase_rmse_matches_hand_computed_values():
    # GIVEN an error of 0.05 m before the change, 0.2 m after it and 0.1 m after the disturbance
    def err(t):
        if t < 10:
            return 0.05
        if t < 20:
            return 0.2
        return 0.1

    t, pos, ref = _run(err)
    m = tracking_metrics(t, pos, ref)
    assert m["rmse_m"]["pre_change"] == pytest.approx(0.05)
    assert m["rmse_m"]["post_change"] == pytest.approx(0.2)
    assert m["rmse_m"]["post_disturbance"] == pytest.approx(0.1)
    full = t >= 5
    expected = math.sqrt(np.mean(pos[full, 0] ** 2))
    assert m["rmse_m"]["full"] == pytest.approx(expected)
    assert m["max_err_m"] == pytest.approx(0.2)


def test_convergence_time_is_start_of_first_two_second_hold_below_threshold():
    t = np.arange(0, 20, 0.01)
    err = np.where(t < 3.0, 1.0, 0.05)
    err[(t > 4.0) & (t < 4.5)] = 0.5  # a relapse: convergence only after it
    assert convergence_time_s(t, err) == pytest.approx(4.5, abs=0.011)
    assert convergence_time_s(t, np.ones_like(t)) is None


def test_recovery_time_measures_return_below_threshold():
    t = np.arange(0, 30, 0.01)
    err = np.full_like(t, 0.05)
    err[(t >= 10) & (t < 12)] = 1.0
    rec = recovery_time_s(t, err, 10.0, 30.0)
    # rolling 1 s mean falls back within 20 % of 0.05 m about 1 s after the error drops at 12 s
    assert 2.9 < rec < 3.05
    assert recovery_time_s(t, np.full_like(t, 0.05), 10.0, 30.0) == 0.0
    never = np.where(t >= 10, 1.0, 0.05)
    assert recovery_time_s(t, never, 10.0, 30.0) is None


def test_schedule_without_events_has_only_full_and_pre_change():
    w = PhaseSchedule(change_t_s=None, disturbance_t_s=None).windows(30.0)
    assert set(w) == {"full", "pre_change"}


def test_constraint_violation_and_percentiles():
    s = np.zeros((3, 12))
    s[1, 4] = -1.5
    s[2, 10] = 0.5
    u = np.array([[0.5, 0, 0, 0], [1.2, 0, 0, 0], [0.5, 0, 0, 0]])
    v = constraint_violation(s, u, 1.0, math.pi / 15, [0, -1, -1, -1], [1, 1, 1, 1])
    assert v["velocity_m_s"] == pytest.approx(0.5)
    assert v["euler_rate_rad_s"] == pytest.approx(0.5 - math.pi / 15)
    assert v["input"] == pytest.approx(0.2)
    p = percentiles_ms([0.001, 0.002, 0.003])
    assert p["p50"] == pytest.approx(2.0)
    assert p["max"] == pytest.approx(3.0)


def test_bad_input_is_rejected_with_a_clear_error():
    t = np.arange(5.0)
    with pytest.raises(InputError, match="non-finite"):
        tracking_metrics(t, np.full((5, 3), np.nan), np.zeros((5, 3)))
    with pytest.raises(InputError, match="positions"):
        tracking_metrics(t, np.zeros((5, 2)), np.zeros((5, 2)))


def test_recovery_is_measured_against_the_pre_event_level_however_small():
    # GIVEN millimetre tracking (4 mm) before an event that costs 2 cm for 1.5 s
    t = np.arange(0, 30, 0.02)
    err = np.full_like(t, 0.004)
    err[(t >= 10) & (t < 11.5)] = 0.02
    # THEN that is a recovery of 1.5 s plus the rolling window, not 0 (no 0.1 m floor)
    rec = recovery_time_s(t, err, 10.0, 20.0)
    assert rec is not None and 2.4 < rec < 2.6
    # AND a controller that settles at 6 mm after it (1.5x its level before) never recovers
    worse = np.where(t >= 10, 0.006, 0.004)
    assert recovery_time_s(t, worse, 10.0, 20.0) is None


def test_transient_windows_and_events_beyond_the_run():
    # GIVEN an error of 0.3 m in the 2 s after the change and 0.4 m in the 3 s after the push
    def err(t):
        return 0.3 if 10 <= t < 12 else (0.4 if 20 <= t < 23 else 0.01)

    t, pos, ref = _run(err)
    m = tracking_metrics(t, pos, ref)
    assert m["rmse_m"]["change_transient"] == pytest.approx(0.3)
    assert m["rmse_m"]["disturbance_transient"] == pytest.approx(0.4)
    assert m["rmse_m"]["post_change"] == pytest.approx(0.01)
    # AND a 16 s run has no disturbance figures: no window, no recovery key
    short = t <= 16.0
    m = tracking_metrics(t[short], pos[short], ref[short])
    assert m["rmse_m"]["disturbance_transient"] is None
    assert "disturbance" not in m["recovery_time_s"] and "change" in m["recovery_time_s"]


def test_divergence_is_the_first_lost_sample_ground_contact_or_a_stopped_simulation():
    from pmpc_offboard.metrics import divergence

    t = np.arange(0.0, 10.0, 0.02)
    err = np.full_like(t, 0.1)
    ground = np.zeros_like(t, dtype=bool)
    assert divergence(t, err, ground) == {"diverged": False, "diverged_at_s": None,
                                          "divergence_reason": None}
    err[t >= 6.0] = 3.5  # lost at 6 s
    assert divergence(t, err, ground)["diverged_at_s"] == pytest.approx(6.0)
    ground[t >= 4.0] = True  # on the ground first, at 4 s
    d = divergence(t, err, ground)
    assert d["diverged"] and d["divergence_reason"] == "ground_contact"
    assert d["diverged_at_s"] == pytest.approx(4.0)
    ok = np.full_like(t[:100], 0.1)
    d = divergence(t[:100], ok, np.zeros(100, dtype=bool), sim_failure="plant diverged")
    assert d["divergence_reason"] == "simulation" and d["diverged_at_s"] == pytest.approx(1.98)
