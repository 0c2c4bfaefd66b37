"""A poisoned pool and a diverging network: the gate and the fallbacks hold.

The runs learn online (Alg. 3, first fit after 1 s, a fit every 0.2 s) on a vehicle carrying a
30 % payload the nominal model does not know. The gate margin is permissive (3) so that a learned
model is in use before the fault: the fault then hits the model the MPC flies with.
"""

from __future__ import annotations

import numpy as np
import pytest

from pmpc_offboard.algorithm.layout import POS
from pmpc_offboard.algorithm.mpc_result import MPCStatus
from pmpc_offboard.reliability.faults.cases import InProcessCase, run_inprocess_case
from pmpc_offboard.reliability.faults.clock import FaultWindow

WINDOW = (FaultWindow(2.0, 2.6),)
#: a fit every 10 ticks: the gate must drop a bad model within one training period (+1 tick)
GATE_LAG_S = 0.22
COMMON = dict(duration_s=3.4, learning=True, mass_factor=1.3, gate_margin=3.0)


@pytest.fixture(scope="module")
def clean():
    return run_inprocess_case(InProcessCase("clean", **COMMON))


def test_clean_run_hands_over_to_the_learned_model(clean):
    # the precondition of the learner-fault tests: a learned model flies before t = 2 s
    src = np.array(clean.log.source)
    t = np.array(clean.log.t_s)
    assert (src[(t > 1.0) & (t < 2.0)] == "learned").any()
    assert clean.outcome.non_finite_setpoints == 0


@pytest.mark.parametrize("kind", ["diverge", "nan"])
def test_diverging_or_nan_network_is_dropped_by_the_gate(clean, kind):
    # GIVEN the learned model in use, WHEN the network diverges (or outputs NaN) at t = 2 s
    res = run_inprocess_case(InProcessCase(f"learner_{kind}", "learner", kind, WINDOW, **COMMON),
                             clean.outcome.rmse_m)
    t = np.array(res.log.t_s)
    src = np.array(res.log.source)
    st = np.array(res.log.status)
    assert res.outcome.faults_injected > 0
    # every gate decision on a model fitted while the network was broken rejected it
    gates = list(zip(res.log.gate, t, strict=True))
    v0 = max((g.version for g, tt in gates if g is not None and tt < 2.0), default=0)
    during = [g for g, tt in gates if g is not None and g.version > v0 and tt < 2.6]
    assert during and not any(g.use_learned for g in during)
    # THEN no setpoint is ever non-finite (a NaN model: the MPC falls back in the same tick)
    assert res.outcome.non_finite_setpoints == 0
    assert np.all(np.isfinite(res.log.u_array()))
    if kind == "nan":
        # (the tick at t = 2.0 s may solve the QP its preparation linearised at 1.98 s, before
        # the fault: the real-time iteration; from the next tick on the NaN model is met at once)
        bad = (t > 2.0 + 0.5 * 0.02) & (src == "learned") & (t < 2.6)
        assert set(st[bad]) <= {MPCStatus.FALLBACK_PREVIOUS.value, MPCStatus.FALLBACK_HOVER.value}
    # AND within one training period the gate is back on the nominal model until the fault ends
    late = (t >= 2.0 + GATE_LAG_S) & (t < 2.6)
    assert late.any() and set(src[late]) == {"nominal"}
    # AND tracking stays bounded
    assert res.outcome.worst_error_during_m < 0.5
    assert res.outcome.worst_error_after_m < 0.5


def test_nan_sensor_state_is_rejected_and_held(clean):
    # GIVEN a state estimate with a NaN component for 0.6 s
    res = run_inprocess_case(InProcessCase("state_nan", "state", "nan", WINDOW, **COMMON),
                             clean.outcome.rmse_m)
    active = np.array(res.log.active)
    # THEN each such tick takes the hover fallback in the same tick, with a finite setpoint
    assert set(np.array(res.log.status)[active]) == {"hover_bad_state"}
    assert res.outcome.non_finite_setpoints == 0
    # AND no NaN ever reaches the experience pool (eq. 7)
    snap = res.controller.pmpc.pool.snapshot()
    assert np.all(np.isfinite(snap.s)) and np.all(np.isfinite(snap.s_next))
    # AND tracking stays bounded (hover in place while the helix moves on at ~0.6 m/s)
    assert res.outcome.worst_error_during_m < 1.0


def test_outliers_and_frozen_sensor_keep_setpoints_finite_and_bounded(clean):
    for kind, bound_m in (("outlier", 0.5), ("frozen", 2.0)):
        res = run_inprocess_case(InProcessCase(f"state_{kind}", "state", kind, WINDOW, **COMMON),
                                 clean.outcome.rmse_m)
        assert res.outcome.faults_injected > 0
        assert res.outcome.non_finite_setpoints == 0
        assert res.outcome.worst_error_during_m < bound_m, (kind, res.outcome)


def test_outlier_transitions_are_kept_out_of_the_pool(clean):
    # GIVEN position outliers of 5 m (250 m/s in one tick) on 20 % of the ticks for 0.6 s
    res = run_inprocess_case(InProcessCase("state_outlier", "state", "outlier", WINDOW, **COMMON))
    pm = res.controller.pmpc
    snap = pm.pool.snapshot()
    jump = np.linalg.norm(snap.s_next[:, POS] - snap.s[:, POS], axis=1)
    # THEN none reaches the pool (the transient filter drops them) ...
    assert float(jump.max()) < 1.0  # 1 m in 20 ms = 50 m/s: impossible for this airframe
    assert pm.counters()["transients_dropped"] > 0
    assert res.outcome.worst_error_during_m < 0.5


def test_a_long_frozen_sensor_does_not_poison_the_pool(clean):
    # GIVEN the state estimate frozen for 1.5 s (longer than the filter's persist_s)
    win = (FaultWindow(1.2, 2.7),)
    res = run_inprocess_case(InProcessCase("state_frozen_long", "state", "frozen", win,
                                           **{**COMMON, "duration_s": 3.0}))
    snap = res.controller.pmpc.pool.snapshot()
    frozen = np.all(snap.s_next == snap.s, axis=1)
    # THEN no transition with a bit-for-bit unchanged state is in the pool
    assert int(frozen.sum()) == 0
