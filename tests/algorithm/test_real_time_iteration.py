"""The real-time iteration split: preparation after the send, feedback on the measured state.

``LinearTimeVaryingMPC.prepare_next`` linearises the next QP about the predicted state;
``solve`` then only adds the measured state's term and solves. ``ParallelMPC`` trains and
selects the next model in the same preparation (``prepare_next``), inline or deferred.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pmpc_offboard.algorithm.artificial_system import ArtificialSystem
from pmpc_offboard.algorithm.layout import NX
from pmpc_offboard.algorithm.learner_config import LearnerConfig
from pmpc_offboard.algorithm.ltv_mpc import LinearTimeVaryingMPC
from pmpc_offboard.algorithm.mpc_config import MPCConfig
from pmpc_offboard.algorithm.mpc_result import MPCStatus
from pmpc_offboard.algorithm.parallel_mpc import ParallelMPC
from pmpc_offboard.algorithm.pmpc_config import PMPCConfig
from pmpc_offboard.algorithm.quadrotor import QuadrotorParams, nominal_model
from pmpc_offboard.algorithm.references import Helix
from pmpc_offboard.algorithm.rti import RTI_TOLERANCE

DT = 0.02
HELIX = Helix(center_ned_m=(0.0, 0.0, -1.0))


def _targets(t_s: float, n: int) -> np.ndarray:
    return np.asarray(HELIX.target_states(t_s + DT * np.arange(1, n + 1)))


def _start() -> np.ndarray:
    x = np.zeros(NX)
    x[:3] = np.asarray(HELIX.target_states(np.array([0.0])))[0, :3]
    return x


def _warm_mpc(
    ticks: int = 30, **cfg: object
) -> tuple[LinearTimeVaryingMPC, object, np.ndarray, float]:
    """Return an MPC that tracked the helix for a while, its model, the state and time."""
    model = nominal_model("attitude")
    mpc = LinearTimeVaryingMPC(MPCConfig(horizon=12, **cfg))  # type: ignore[arg-type]
    x = _start()
    for k in range(ticks):
        res = mpc.solve(x, _targets(k * DT, 12), model)
        x = model.predict(x[None], res.u0[None])[0]
    return mpc, model, x, ticks * DT


def test_a_step_prepared_about_the_exact_state_equals_the_cold_step():
    # GIVEN two identical MPCs mid-flight, and the state the plan predicts for the next tick
    mpc_a, model, x, t = _warm_mpc()
    mpc_b, _, _, _ = _warm_mpc()
    u_prev = model.trim_input(x)
    x_pred = mpc_a.predicted_state()
    assert x_pred is not None
    # WHEN one prepares the next step and the measured state is exactly the predicted one
    assert mpc_a.prepare_next(x_pred, model)
    a = mpc_a.solve(x_pred, _targets(t, 12), model, u_prev)
    b = mpc_b.solve(x_pred, _targets(t, 12), model, u_prev)
    # THEN it solves the same QP (linearised at the same points) as a cold step: same input
    assert a.prepared and not b.prepared
    assert a.status is b.status is MPCStatus.SOLVED
    np.testing.assert_allclose(a.u0, b.u0, atol=1e-8)
    assert a.linearize_time_s == 0.0 and a.preparation_time_s > 0.0


def test_the_measured_state_enters_the_prepared_step_to_first_order():
    # GIVEN a prepared step and a measured state off the prediction, within RTI_TOLERANCE
    # (8 mm, 0.05 m/s, 8 mrad of roll and of yaw)
    mpc_a, model, _, t = _warm_mpc()
    mpc_b, _, _, _ = _warm_mpc()
    x_pred = mpc_a.predicted_state()
    assert x_pred is not None
    dx = np.zeros(NX)
    dx[0], dx[4], dx[6], dx[8] = 0.008, 0.05, 0.008, 0.008
    x_meas = x_pred + dx
    assert mpc_a.prepare_next(x_pred, model)
    a = mpc_a.solve(x_meas, _targets(t, 12), model)
    b = mpc_b.solve(x_meas, _targets(t, 12), model)
    # (and a third that is handed the prediction instead: what ignoring the deviation gives)
    mpc_c, _, _, _ = _warm_mpc()
    assert mpc_c.prepare_next(x_pred, model)
    c = mpc_c.solve(x_pred, _targets(t, 12), model)
    # THEN the prepared input follows the cold one closely (the dynamics are nearly linear
    # over such a deviation), several times closer than ignoring the deviation
    err = float(np.max(np.abs(a.u0 - b.u0)))
    assert a.prepared and not b.prepared
    assert err < 2e-3
    assert float(np.max(np.abs(c.u0 - b.u0))) > 4 * err  # (measured: 5x)


@pytest.mark.parametrize("scale", [1.5, 10.0])
def test_beyond_the_tolerance_the_refreshed_step_equals_the_cold_step(scale):
    # GIVEN a prepared step and a measured state beyond RTI_TOLERANCE of the prediction in
    # position, velocity, roll and yaw rate (1.5x: just beyond; 10x: a push, 0.1 m, 1 m/s)
    # (solved to 1e-9: two equal QPs then agree to 1e-8; at the default 1e-5 tolerance the
    # interior-point iterates of QPs equal up to rounding differ by up to 6e-8)
    mpc_a, model, _, t = _warm_mpc(solver_tol=1e-9)
    mpc_b, _, _, _ = _warm_mpc(solver_tol=1e-9)
    x_pred = mpc_a.predicted_state()
    assert x_pred is not None
    dx = np.zeros(NX)
    for i in (0, 4, 6, 11):
        dx[i] = scale * RTI_TOLERANCE[i]
    assert mpc_a.prepare_next(x_pred, model)
    u_prev = model.trim_input(x_pred)
    a = mpc_a.solve(x_pred + dx, _targets(t, 12), model, u_prev)
    b = mpc_b.solve(x_pred + dx, _targets(t, 12), model, u_prev)
    # THEN only the first stage was linearised again, and the QP is the cold step's: a cold step
    # linearises the later stages at the same shifted plan
    assert a.prepared and a.first_stage_refreshed and not b.prepared
    assert a.status is b.status is MPCStatus.SOLVED
    np.testing.assert_allclose(a.u0, b.u0, atol=1e-8)
    np.testing.assert_allclose(a.u_plan, b.u_plan, atol=1e-8)
    assert mpc_a.preparations_unused == 0 and mpc_a.first_stage_refreshes == 1


def test_a_preparation_is_used_only_for_its_model_and_plan():
    mpc, model, _, t = _warm_mpc()
    x_pred = mpc.predicted_state()
    other = nominal_model("attitude", dataclasses.replace(QuadrotorParams(),
                                                        mass_kg=QuadrotorParams().mass_kg * 1.1))
    # another model: the step linearises itself
    assert mpc.prepare_next(x_pred, model)
    assert not mpc.solve(x_pred, _targets(t, 12), other).prepared
    # a preparation is consumed by one solve: the next one (no new preparation) is cold
    assert mpc.prepare_next(mpc.predicted_state(), model)
    assert mpc.solve(x_pred, _targets(t, 12), model).prepared
    assert not mpc.solve(x_pred, _targets(t + DT, 12), model).prepared
    # a measured state farther from the prediction than RTI_TOLERANCE: still prepared, its
    # first stage linearised again
    x_pred = mpc.predicted_state()
    assert mpc.prepare_next(x_pred, model)
    unused, refreshes = mpc.preparations_unused, mpc.first_stage_refreshes
    far = x_pred.copy()
    far[3] += 2.0 * RTI_TOLERANCE[3]  # (0.2 m/s off in north velocity)
    res = mpc.solve(far, _targets(t, 12), model)
    assert res.prepared and res.first_stage_refreshed
    assert (mpc.preparations_unused, mpc.first_stage_refreshes) == (unused, refreshes + 1)
    x_pred = mpc.predicted_state()
    assert mpc.prepare_next(x_pred, model)
    near = x_pred + 0.5 * RTI_TOLERANCE
    res = mpc.solve(near, _targets(t, 12), model)
    assert res.prepared and not res.first_stage_refreshed
    # after a reset there is no plan to prepare from
    mpc.reset()
    assert mpc.predicted_state() is None
    assert not mpc.prepare_next(x_pred, model)
    # a non-finite prediction prepares nothing (and raises nothing)
    mpc.solve(x_pred, _targets(t, 12), model)
    assert not mpc.prepare_next(np.full(NX, np.nan), model)


def _pmpc(seed: int = 0) -> ParallelMPC:
    truth = QuadrotorParams()
    nominal = nominal_model("attitude", dataclasses.replace(truth, mass_kg=truth.mass_kg * 0.8),
                            DT)
    learner = ArtificialSystem(LearnerConfig.product(seed=seed), interface="attitude", dt_s=DT,
                               nominal=nominal)
    cfg = PMPCConfig(mpc=MPCConfig(horizon=12), min_train_samples=60)
    return ParallelMPC(cfg, nominal, learner, HELIX)


def _fly(pmpc: ParallelMPC, ticks: int, *, prepare_after: bool, delay_s: float = 0.0):
    plant = nominal_model("attitude", QuadrotorParams(), DT)
    x = _start()
    out = []
    for k in range(ticks):
        cs = pmpc.step(x, k * DT, input_delay_s=delay_s)
        if prepare_after:
            pmpc.prepare_next()
        out.append(cs)
        x = plant.predict(x[None], cs.u[None])[0]
    return out


@pytest.mark.parametrize("delay_s", [0.0, 0.008])
def test_deferred_preparation_flies_bit_for_bit_like_the_inline_one(delay_s):
    # GIVEN the same learning controller with the preparation inline (in-process runs) and
    # deferred to after the step (the daemon), and one whose owner never runs it
    inline, deferred, skipped = _pmpc(), _pmpc(), _pmpc()
    deferred.defer_preparation = True
    skipped.defer_preparation = True
    try:
        a = _fly(inline, 150, prepare_after=False, delay_s=delay_s)
        b = _fly(deferred, 150, prepare_after=True, delay_s=delay_s)
        c = _fly(skipped, 150, prepare_after=False, delay_s=delay_s)
        # THEN the setpoints are identical, the learner published models, and nearly every
        # step was prepared
        for sa, sb, sc in zip(a, b, c, strict=True):
            np.testing.assert_array_equal(sa.u, sb.u)
            np.testing.assert_array_equal(sa.u, sc.u)
        assert sum(s.mpc.prepared for s in a) >= 140
        # AND nothing is learned less, and the one-step errors are the same
        assert len(deferred.pool) == len(inline.pool) == len(skipped.pool)
        np.testing.assert_array_equal(skipped.pool.snapshot().s_next, inline.pool.snapshot().s_next)
        np.testing.assert_array_equal([s.onestep_pred_error_m for s in a],
                                      [s.onestep_pred_error_m for s in b])
        # AND a skipped preparation runs at the next step's start (the last one still waits)
        skipped.prepare_next()
        assert inline.fits > 0 and inline.fits == deferred.fits == skipped.fits
    finally:
        for p in (inline, deferred, skipped):
            p.close()


def test_the_delay_prediction_from_the_preparation_matches_the_model():
    # GIVEN a controller flying with a 9 ms input delay (its preparation linearises the
    # one-step prediction about the predicted next sample)
    pmpc = _pmpc()
    pmpc.defer_preparation = True
    try:
        _fly(pmpc, 40, prepare_after=True, delay_s=0.009)
        nxt = pmpc._next
        assert nxt is not None and nxt.delay is not None
        x_hat, u_hat, _, _, _ = nxt.delay
        # WHEN the measured sample and the held input differ a little from the prediction
        x = x_hat + np.r_[0.008, -0.008, 0.005, 0.02, 0.0, -0.02, 0.008, 0.0, 0.008, 0.0, 0.02, 0.0]
        u = u_hat + np.array([0.01, 0.005, 0.0, 0.0])
        approx = pmpc._delay_prediction(x, u, nxt.model, nxt, nxt.t_expected_s)
        exact = nxt.model.predict(x[None], u[None])[0]
        # THEN the first-order prediction is within 1 mm, 1 mm/s and 1 mrad of the model's
        assert approx is not None
        np.testing.assert_allclose(approx, exact, atol=1e-3)
        # AND off its tick, or beyond RTI_TOLERANCE of the predicted sample, it is evaluated
        late = pmpc._delay_prediction(x, u, nxt.model, nxt, nxt.t_expected_s + 0.5)
        np.testing.assert_array_equal(late, exact)
        far = x_hat + 2.0 * RTI_TOLERANCE
        np.testing.assert_array_equal(
            pmpc._delay_prediction(far, u, nxt.model, nxt, nxt.t_expected_s),
            nxt.model.predict(far[None], u[None])[0])
    finally:
        pmpc.close()


class _CountingModel:
    """The nominal model, counting its one-step predictions."""

    def __init__(self) -> None:
        self._inner = nominal_model("attitude", QuadrotorParams(), DT)
        self.interface = self._inner.interface
        self.dt_s = self._inner.dt_s
        self.params = self._inner.params
        self.predictions = 0

    def predict(self, x, u):
        self.predictions += 1
        return self._inner.predict(x, u)

    def linearize(self, x, u):
        return self._inner.linearize(x, u)

    def trim_input(self, x):
        return self._inner.trim_input(x)


@pytest.mark.parametrize("delay_s", [0.0, 0.008])
def test_the_transition_check_is_evaluated_in_the_preparation_unless_its_input_changed(delay_s):
    # GIVEN a controller whose preparation is deferred, flying a few ticks
    model = _CountingModel()
    pmpc = ParallelMPC(PMPCConfig(mpc=MPCConfig(horizon=12)), model, None, HELIX)
    pmpc.defer_preparation = True
    x = _start()
    u = None
    for k in range(5):
        cs = pmpc.step(x, k * DT, u, input_delay_s=delay_s, applied_delay_s=delay_s or None)
        pmpc.prepare_next()
        u = cs.u
        x = model._inner.predict(x[None], u[None])[0]
    # WHEN the next step's transition starts from what the preparation foresaw
    before = model.predictions
    cs = pmpc.step(x, 5 * DT, u, input_delay_s=delay_s, applied_delay_s=delay_s or None)
    # THEN the step itself predicts nothing (the check's prediction was made ahead), yet the
    # transition was checked and stored
    assert model.predictions == before
    assert np.isfinite(cs.onestep_pred_error_m)
    pmpc.prepare_next()
    # AND when the owner sent another input than the step returned (a safety filter), the
    # step evaluates the check on the input flown, which the pool stores
    flown = cs.u + np.array([0.02, 0.0, 0.0, 0.0])
    x = model._inner.predict(x[None], flown[None])[0]
    before = model.predictions
    pmpc.step(x, 6 * DT, flown, input_delay_s=delay_s, applied_delay_s=delay_s or None)
    if delay_s == 0.0:
        assert model.predictions == before + 1
        np.testing.assert_array_equal(pmpc.pool.snapshot().u[-1], flown)
    else:  # the delayed transition completing now started one tick earlier: foreseen
        assert model.predictions == before
