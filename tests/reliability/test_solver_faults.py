"""Injected QP faults and over-budget solves fall back within the same tick."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pmpc_offboard.algorithm.mpc_result import MPCStatus
from pmpc_offboard.reliability.faults.cases import (
    SLOW_BUDGET_S,
    SLOW_DELAY_S,
    InProcessCase,
    run_inprocess_case,
)
from pmpc_offboard.reliability.faults.clock import FaultWindow
from pmpc_offboard.reliability.faults.qp import QPFault

#: control period of the in-process runs [s] (50 Hz)
PERIOD_S = 0.02
#: a short fault (the shifted previous plan covers it: < N-1 = 19 ticks) and a long one (hover)
SHORT = (FaultWindow(1.0, 1.2),)
LONG = (FaultWindow(1.0, 1.6),)
FALLBACKS = {MPCStatus.FALLBACK_PREVIOUS.value, MPCStatus.FALLBACK_HOVER.value}


@pytest.fixture(scope="module")
def clean():
    return run_inprocess_case(InProcessCase("clean", duration_s=2.0))


def _check_every_tick_has_a_finite_setpoint(res, duration_s: float) -> None:
    n = round(duration_s / PERIOD_S)
    assert len(res.log.u) == n
    u = res.log.u_array()
    assert np.all(np.isfinite(u))
    assert res.outcome.non_finite_setpoints == 0


@pytest.mark.parametrize(("kind", "windows"), [
    (QPFault.INFEASIBLE, SHORT), (QPFault.FAILED, SHORT), (QPFault.NAN, SHORT),
    (QPFault.RAISE, SHORT), (QPFault.INFEASIBLE, LONG), (QPFault.RAISE, LONG),
], ids=["infeasible-short", "failed-short", "nan-short", "raise-short", "infeasible-long",
        "raise-long"])
def test_qp_fault_falls_back_in_the_same_tick_and_tracking_recovers(clean, kind, windows):
    # GIVEN the nominal MPC flying the helix, WHEN its QP fails for 0.2 s or 0.6 s
    res = run_inprocess_case(InProcessCase(f"qp_{kind}", "qp", kind, windows, duration_s=2.0),
                             clean.outcome.rmse_m)
    # THEN every tick still produced a finite setpoint (no gap, no NaN)
    _check_every_tick_has_a_finite_setpoint(res, 2.0)
    st = np.array(res.log.status)
    active = np.array(res.log.active)
    assert res.outcome.faults_injected >= active.sum() > 0
    # AND every faulted tick is a fallback, decided in that tick
    assert set(st[active]) <= FALLBACKS
    # AND the shifted plan is used first, the hover input once it is exhausted (N-1 ticks)
    assert st[active][0] == MPCStatus.FALLBACK_PREVIOUS.value
    if windows is LONG:
        assert MPCStatus.FALLBACK_HOVER.value in set(st[active])
    else:
        assert set(st[active]) == {MPCStatus.FALLBACK_PREVIOUS.value}
    # AND the MPC solves again right after the fault
    after = np.flatnonzero(~active & (np.array(res.log.t_s) >= windows[0].stop_s))
    assert st[after[0]] == MPCStatus.SOLVED.value
    # AND tracking stays bounded and recovers
    assert res.outcome.worst_error_during_m < 0.5
    assert res.outcome.rmse_m < clean.outcome.rmse_m + 0.15


def test_genuine_time_limit_overrun_falls_back_within_the_budget():
    # GIVEN a solver budget far below what a solve needs (Clarabel's own time_limit trips)
    res = run_inprocess_case(InProcessCase("budget", solver_time_limit_s=1e-6, duration_s=0.6))
    # THEN every tick is a fallback (MaxTime) with a finite setpoint
    _check_every_tick_has_a_finite_setpoint(res, 0.6)
    assert set(res.log.status) <= FALLBACKS
    # (the tick's own compute is NOT bounded by the budget: see the xfail test below)


def test_slow_solve_reported_over_budget_falls_back():
    # GIVEN a 100 ms budget and solves injected 150 ms slow for 0.2 s
    res = run_inprocess_case(InProcessCase("slow", "qp", QPFault.SLOW, SHORT, duration_s=1.5,
                                           solver_time_limit_s=SLOW_BUDGET_S,
                                           delay_s=SLOW_DELAY_S))
    _check_every_tick_has_a_finite_setpoint(res, 1.5)
    active = np.array(res.log.active)
    st = np.array(res.log.status)
    # THEN the over-budget ticks fall back, the others solve
    assert set(st[active]) <= FALLBACKS
    assert (st[~active] == MPCStatus.SOLVED.value).mean() > 0.9
    assert res.outcome.worst_error_during_m < 0.5


@pytest.mark.xfail(strict=True, reason="LinearTimeVaryingMPC enforces its budget only inside "
                   "Clarabel's iterations: a tick whose total compute (linearisation + QP set-up "
                   "+ a stalled solve) exceeds solver_time_limit_s returns late, not a fallback")
def test_total_step_time_is_bounded_by_the_budget_even_if_the_solver_stalls():
    # GIVEN a 100 ms budget and a solver that stalls 150 ms before it starts iterating
    res = run_inprocess_case(InProcessCase("stall", "qp", QPFault.SLOW, SHORT, duration_s=1.5,
                                           solver_time_limit_s=SLOW_BUDGET_S,
                                           delay_s=SLOW_DELAY_S))
    # THEN no tick takes longer than the budget (the fallback is decided in time)
    active = np.array(res.log.active)
    assert float(np.max(res.record.step_time_s[active])) < SLOW_BUDGET_S




@pytest.mark.parametrize("kind", ["nan", "inf", "raise"])
def test_broken_nominal_model_falls_back_to_a_finite_hover(kind):
    # GIVEN the MPC's own model returns NaN / inf or raises for 0.2 s (trim input included)
    res = run_inprocess_case(InProcessCase(f"model_{kind}", "model", kind, SHORT, duration_s=1.6))
    _check_every_tick_has_a_finite_setpoint(res, 1.6)
    active = np.array(res.log.active)
    assert set(np.array(res.log.status)[active]) <= FALLBACKS
    assert res.outcome.worst_error_during_m < 0.5
    assert math.isfinite(res.outcome.worst_error_after_m) and res.outcome.worst_error_after_m < 0.5
