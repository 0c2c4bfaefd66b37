import dataclasses
import math
import threading

import numpy as np
import pytest

from pmpc_offboard.algorithm.artificial_system import ArtificialSystem
from pmpc_offboard.algorithm.experience_pool import PoolSnapshot
from pmpc_offboard.algorithm.gate import GateConfig, gate_error
from pmpc_offboard.algorithm.layout import NX, YAW, Interface
from pmpc_offboard.algorithm.learner_config import LearnerConfig
from pmpc_offboard.algorithm.model_handover import ModelSource
from pmpc_offboard.algorithm.mpc_config import MPCConfig
from pmpc_offboard.algorithm.mpc_result import MPCStatus
from pmpc_offboard.algorithm.parallel_mpc import ParallelMPC
from pmpc_offboard.algorithm.pmpc_config import ModelSelection, PMPCConfig, TrainingMode
from pmpc_offboard.algorithm.quadrotor import QuadrotorParams, nominal_model
from pmpc_offboard.algorithm.references import Helix, Hover
from pmpc_offboard.algorithm.transient_filter import TransientFilterConfig
from pmpc_offboard.errors import ConfigError, InputError
from pmpc_offboard.learning.worker import ThreadedFitRunner

FAST_MPC = MPCConfig(horizon=8)
#: the gate's hand-over after a single passing fit (the product waits for three in a row:
#: ``GateConfig.passes_to_fly``); for the tests of what happens at the hand-over
ONE_FIT = GateConfig(passes_to_fly=1)


class VersionedModel:
    """A fixed model presented as a learned snapshot with a version."""

    def __init__(self, inner, version: int) -> None:
        self._inner = inner
        self.interface = inner.interface
        self.dt_s = inner.dt_s
        self.version = version

    def predict(self, x, u):
        return self._inner.predict(x, u)

    def linearize(self, x, u):
        return self._inner.linearize(x, u)

    def trim_input(self, x):
        return self._inner.trim_input(x)


class OracleLearner:
    """Learner stub whose every fit 'learns' a given model exactly (records its fits)."""

    def __init__(self, learned) -> None:
        self._learned = learned
        self.version = 0
        self.sizes: list[int] = []
        self.threads: list[str] = []

    @property
    def fitted(self) -> bool:
        return self.version > 0

    def fit(self, snapshot: PoolSnapshot, budget: int | None = None) -> object:
        self.sizes.append(len(snapshot))
        self.threads.append(threading.current_thread().name)
        self.version += 1
        return None

    def model(self) -> VersionedModel:
        return VersionedModel(self._learned, self.version)


def _fly(pmpc: ParallelMPC, plant, steps: int, x0: np.ndarray | None = None) -> list:
    x = np.zeros(NX) if x0 is None else x0.copy()
    x[2] = -1.0
    out = []
    for k in range(steps):
        st = pmpc.step(x, k * plant.dt_s)
        assert np.all(np.isfinite(st.u))
        out.append(st)
        x = plant.predict(x[None], st.u[None])[0]
    return out


def _heavy_plant():
    truth = QuadrotorParams()
    return nominal_model("attitude", dataclasses.replace(truth, mass_kg=truth.mass_kg * 1.3))


def test_gate_hands_over_to_a_better_learned_model_in_sync_mode() -> None:
    # GIVEN a plant 30 % heavier than the nominal model and a learner that learns it exactly
    plant = _heavy_plant()
    learner = OracleLearner(plant)
    cfg = PMPCConfig(mpc=FAST_MPC, pool_capacity=200, train_every_ticks=10, min_train_samples=40,
                     gate=ONE_FIT)
    pmpc = ParallelMPC(cfg, nominal_model("attitude"), learner, Hover(pos_ned_m=(0, 0, -1)))
    steps = _fly(pmpc, plant, 90)
    # THEN the MPC starts on the nominal model and hands over after the first gated fit
    assert steps[0].model_source is ModelSource.NOMINAL
    assert steps[0].model_version == 0
    assert steps[-1].model_source is ModelSource.LEARNED
    gate = steps[-1].gate
    assert gate is not None and gate.use_learned
    assert gate.learned_error < 0.9 * gate.nominal_error
    # fits at ticks 70, 80, 90 (pools of 69, 79, 89): the newest 20 are held out of each fit
    assert learner.sizes == [49, 59, 69]
    assert learner.threads == [threading.current_thread().name] * len(learner.threads)
    # with the exact model the one-step position prediction error vanishes
    assert steps[-1].onestep_pred_error_m < 1e-12
    assert math.isnan(steps[0].onestep_pred_error_m)


def test_gate_keeps_the_nominal_model_when_the_learned_one_is_worse() -> None:
    # GIVEN a learner that "learns" a badly wrong model (thrust 40 % off)
    truth = QuadrotorParams()
    wrong = nominal_model(
        "attitude",
        dataclasses.replace(truth, thrust_max_n=truth.thrust_max_n * 1.4),
    )
    cfg = PMPCConfig(mpc=FAST_MPC, pool_capacity=200, train_every_ticks=10, min_train_samples=40)
    pmpc = ParallelMPC(cfg, nominal_model("attitude"), OracleLearner(wrong), Hover())
    steps = _fly(pmpc, nominal_model("attitude"), 80)
    # THEN every gate says no and the nominal model flies
    assert all(s.model_source is ModelSource.NOMINAL for s in steps)
    assert steps[-1].gate is not None and not steps[-1].gate.use_learned


def test_watchdog_revokes_a_learned_model_that_goes_wrong_in_flight() -> None:
    # GIVEN a learner that learned the vehicle exactly, then the vehicle gets 30 % heavier
    light, heavy = nominal_model("attitude"), _heavy_plant()
    cfg = PMPCConfig(mpc=FAST_MPC, pool_capacity=200, train_every_ticks=60, min_train_samples=30,
                     gate=ONE_FIT)
    learned = OracleLearner(nominal_model("attitude", QuadrotorParams().perturbed(
        np.random.default_rng(1), 0.0)))
    pmpc = ParallelMPC(cfg, nominal_model("attitude", QuadrotorParams().perturbed(
        np.random.default_rng(2))), learned, Hover())
    x = np.zeros(NX)
    x[2] = -1.0
    sources = []
    for k in range(110):
        st = pmpc.step(x, k * 0.02)
        sources.append(st.model_source)
        x = (light if k < 70 else heavy).predict(x[None], st.u[None])[0]
    # THEN the learned model flies after the fit at tick 60 and is revoked soon after the
    # change, long before the next fit (tick 120)
    assert sources[65] is ModelSource.LEARNED
    assert pmpc.counters()["revocations"] >= 1
    assert sources[-1] is ModelSource.NOMINAL
    assert ModelSource.NOMINAL in sources[72:85]


def test_real_learner_sync_is_reproducible_bit_for_bit() -> None:
    # GIVEN the real artificial system (residual on a 5 % perturbed nominal) in sync mode
    def run() -> list:
        nominal = nominal_model("attitude", QuadrotorParams().perturbed(np.random.default_rng(3)))
        learner = ArtificialSystem(
            LearnerConfig(target="residual", hidden_units=32),
            interface=Interface.ATTITUDE,
            dt_s=0.02,
            nominal=nominal,
        )
        cfg = PMPCConfig(
            mpc=FAST_MPC, pool_capacity=150, train_every_ticks=15, min_train_samples=40
        )
        return _fly(ParallelMPC(cfg, nominal, learner, Helix()), _heavy_plant(), 100)

    a, b = run(), run()
    # THEN two runs give identical set-points, model versions and sources
    for sa, sb in zip(a, b, strict=True):
        np.testing.assert_array_equal(sa.u, sb.u)
        assert (sa.model_source, sa.model_version) == (sb.model_source, sb.model_version)
    assert a[-1].gate is not None
    assert a[-1].pool_size == 99


def test_worker_mode_trains_in_a_thread_and_publishes() -> None:
    plant = _heavy_plant()
    learner = OracleLearner(plant)
    cfg = PMPCConfig(
        mpc=FAST_MPC,
        pool_capacity=200,
        train_every_ticks=10,
        min_train_samples=40,
        mode=TrainingMode.WORKER,
    )
    runner = ThreadedFitRunner()
    with ParallelMPC(cfg, nominal_model("attitude"), learner, Hover(), runner) as pmpc:
        x = np.zeros(NX)
        source = ModelSource.NOMINAL
        for k in range(400):
            st = pmpc.step(x, k * 0.02)
            x = plant.predict(x[None], st.u[None])[0]
            source = st.model_source
            if source is ModelSource.LEARNED:
                break
        thread = runner.thread
        assert thread is not None and thread.is_alive()
    # THEN a fit ran in the worker thread, its model was used, and close() joined the thread
    assert source is ModelSource.LEARNED
    assert learner.threads and set(learner.threads) == {"pmpc-learner"}
    assert not thread.is_alive()
    assert pmpc.training_error is None


class SlowOracleLearner(OracleLearner):
    """An OracleLearner whose fits take ``delay_s`` of wall time (a loaded machine)."""

    def __init__(self, learned, delay_s: float) -> None:
        super().__init__(learned)
        self.delay_s = delay_s

    def fit(self, snapshot: PoolSnapshot, budget: int | None = None) -> object:
        import time

        time.sleep(self.delay_s)
        return super().fit(snapshot, budget)


@pytest.mark.parametrize("delay_s", [0.0, 0.05])
def test_worker_adopts_each_fit_exactly_k_ticks_after_its_hand_over(delay_s) -> None:
    # GIVEN worker training with adopt_after_ticks = 3, a fit every 10 ticks, and fits that
    # are instant or take 2.5 periods of wall time
    plant = _heavy_plant()
    learner = SlowOracleLearner(plant, delay_s)
    cfg = PMPCConfig(mpc=FAST_MPC, pool_capacity=200, train_every_ticks=10,
                     min_train_samples=40, mode=TrainingMode.WORKER, adopt_after_ticks=3,
                     gate=ONE_FIT)
    with ParallelMPC(cfg, nominal_model("attitude"), learner, Hover(),
                     ThreadedFitRunner()) as pmpc:
        steps = _fly(pmpc, plant, 100)
    # the first step that planned with each version (the watchdog may send single ticks back
    # to the nominal model in between)
    first_use = {}
    for i, s in enumerate(steps):
        if s.model_source is ModelSource.LEARNED:
            first_use.setdefault(s.model_version, i)
    # THEN the first fit (tick 70: 50 transitions to train on beside the 20 held out) plans
    # from step 73 on, the next from 83 and 93, whatever the fit's duration: the flight does not
    # depend on the wall clock
    assert learner.threads and set(learner.threads) == {"pmpc-learner"}
    assert first_use == {1: 73, 2: 83, 3: 93}, first_use


def test_worker_with_fixed_adoption_is_reproducible_bit_for_bit() -> None:
    # GIVEN the real artificial system trained in the worker thread, adopted 2 ticks later
    def run() -> list:
        nominal = nominal_model("attitude", QuadrotorParams().perturbed(np.random.default_rng(3)))
        learner = ArtificialSystem(LearnerConfig.product(), interface=Interface.ATTITUDE,
                                   dt_s=0.02, nominal=nominal)
        cfg = PMPCConfig(mpc=FAST_MPC, pool_capacity=150, train_every_ticks=10,
                         min_train_samples=40, mode=TrainingMode.WORKER, adopt_after_ticks=2)
        with ParallelMPC(cfg, nominal, learner, Hover(), ThreadedFitRunner()) as pmpc:
            return _fly(pmpc, _heavy_plant(), 100)

    a, b = run(), run()
    # THEN two runs agree bit for bit (a fit adopted on wall time would not)
    assert any(s.model_source is ModelSource.LEARNED for s in a)
    for sa, sb in zip(a, b, strict=True):
        np.testing.assert_array_equal(sa.u, sb.u)
        assert (sa.model_source, sa.model_version) == (sb.model_source, sb.model_version)


@pytest.mark.parametrize("kw,match", [
    ({"adopt_after_ticks": 11, "train_every_ticks": 10}, "exceeds train_every_ticks"),
    ({"adopt_after_ticks": -1}, "adopt_after_ticks must be an integer >= 0"),
])
def test_adopt_after_ticks_is_validated(kw, match) -> None:
    with pytest.raises(ConfigError, match=match):
        PMPCConfig(**kw)


def test_nominal_selection_trains_in_shadow_but_flies_nominal() -> None:
    learner = OracleLearner(_heavy_plant())
    cfg = PMPCConfig(
        mpc=FAST_MPC,
        pool_capacity=100,
        train_every_ticks=10,
        min_train_samples=30,
        model_selection=ModelSelection.NOMINAL,
    )
    pmpc = ParallelMPC(cfg, nominal_model("attitude"), learner, Hover())
    steps = _fly(pmpc, _heavy_plant(), 60)
    assert learner.version > 0
    assert all(s.model_source is ModelSource.NOMINAL for s in steps)


def test_learned_selection_uses_a_pretrained_model_from_the_start() -> None:
    # the 'frozen NN' baseline: a fitted learner, no training, learned model from tick 0
    learner = OracleLearner(_heavy_plant())
    learner.version = 7
    cfg = PMPCConfig(
        mpc=FAST_MPC, train_every_ticks=0, model_selection=ModelSelection.LEARNED
    )
    pmpc = ParallelMPC(cfg, nominal_model("attitude"), learner, Hover())
    st = pmpc.step(np.zeros(NX), 0.0)
    assert (st.model_source, st.model_version) == (ModelSource.LEARNED, 7)
    assert learner.sizes == []


def test_non_finite_state_raises_and_hover_setpoint_is_safe() -> None:
    pmpc = ParallelMPC(PMPCConfig(mpc=FAST_MPC), nominal_model("attitude"), None, Hover())
    x = np.zeros(NX)
    x[YAW] = 0.4
    pmpc.step(x, 0.0)
    bad = x.copy()
    bad[0] = np.nan
    with pytest.raises(InputError, match="state12"):
        pmpc.step(bad, 0.02)
    with pytest.raises(InputError, match="t_s"):
        pmpc.step(x, math.inf)
    # the hover fallback never raises and never gives NaN; the yaw of the last good state holds
    u = pmpc.hover_setpoint(np.full(NX, np.nan))
    assert np.all(np.isfinite(u))
    assert u[0] == pytest.approx(QuadrotorParams().hover_thrust_norm)
    assert u[3] == pytest.approx(0.4)
    np.testing.assert_array_equal(u[1:3], [0.0, 0.0])
    # and the next step stores no transition across the gap
    pmpc.step(x, 0.04)
    assert len(pmpc.pool) == 0


def test_tick_gaps_break_the_transition_chain() -> None:
    pmpc = ParallelMPC(PMPCConfig(mpc=FAST_MPC), nominal_model("attitude"), None, Hover())

    def x(k: int) -> np.ndarray:  # a slowly sinking vehicle (a state that really changes)
        s = np.zeros(NX)
        s[2], s[5] = -1.0 + 1e-3 * k, 0.05
        return s

    pmpc.step(x(0), 0.0)
    pmpc.step(x(1), 0.02)
    assert len(pmpc.pool) == 1
    pmpc.step(x(5), 0.10)  # 4 ticks later: the input applied in between is unknown
    assert len(pmpc.pool) == 1
    assert pmpc.counters()["skipped_transitions"] == 1
    st = pmpc.step(x(6), 0.12)
    assert st.pool_size == 2
    assert st.status is MPCStatus.SOLVED


def test_a_frozen_state_estimate_is_never_learned_from() -> None:
    # GIVEN an estimator that repeats the same state bit for bit (frozen sensor)
    pmpc = ParallelMPC(PMPCConfig(mpc=FAST_MPC), nominal_model("attitude"), None, Hover())
    x = np.zeros(NX)
    x[2] = -1.0
    for k in range(5):
        pmpc.step(x, 0.02 * k)
    # THEN no transition reaches the pool, and each refusal is counted
    assert len(pmpc.pool) == 0
    assert pmpc.counters()["frozen_rejected"] == 4


def test_a_model_whose_prediction_raises_does_not_stop_the_step() -> None:
    class Broken(VersionedModel):
        def predict(self, x, u):
            raise RuntimeError("broken learned model")

    # GIVEN the model that planned the last step raises when asked to predict
    pmpc = ParallelMPC(PMPCConfig(mpc=FAST_MPC), nominal_model("attitude"), None, Hover())
    x = np.zeros(NX)
    x[2] = -1.0
    pmpc.step(x, 0.0)
    pmpc.chain.model = Broken(nominal_model("attitude"), 1)
    x2 = x.copy()
    x2[5] = 0.01
    # WHEN the next step measures the one-step error
    st = pmpc.step(x2, 0.02)
    # THEN the step still returns a finite setpoint; the failure is counted, the error unknown
    assert np.all(np.isfinite(st.u))
    assert math.isnan(st.onestep_pred_error_m)
    assert pmpc.counters()["prediction_failures"] == 1


def test_gate_error_is_zero_for_the_true_model() -> None:
    plant = _heavy_plant()
    rng = np.random.default_rng(0)
    s = rng.normal(size=(30, NX)) * 0.1
    u = np.tile(plant.trim_input(np.zeros(NX)), (30, 1)) + rng.normal(size=(30, 4)) * 0.01
    snap = PoolSnapshot(s, u, plant.predict(s, u))
    assert gate_error(plant, snap) == 0.0
    assert gate_error(nominal_model("attitude"), snap) > 1.0


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"pool_capacity": 0}, "pool_capacity"),
        ({"train_every_ticks": -1}, "train_every_ticks"),
        ({"train_budget": 0}, "train_budget"),
        ({"min_train_samples": 1000, "pool_capacity": 100}, "min_train_samples"),
        ({"mode": "async"}, "mode"),
        ({"model_selection": "best"}, "model_selection"),
        ({"mpc": "fast"}, "mpc"),
    ],
)
def test_config_rejects_bad_values_naming_the_field(kwargs: dict, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        PMPCConfig(**kwargs)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"holdout_fraction": 1.0}, "holdout_fraction"),
        ({"margin": -0.5}, "margin"),
        ({"min_holdout": 0}, "min_holdout"),
    ],
)
def test_gate_config_rejects_bad_values(kwargs: dict, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        GateConfig(**kwargs)


class FailingLearner(OracleLearner):
    def fit(self, snapshot: PoolSnapshot, budget: int | None = None) -> object:
        raise RuntimeError("diverged")


def test_a_failing_fit_is_logged_and_the_nominal_model_keeps_flying() -> None:
    cfg = PMPCConfig(mpc=FAST_MPC, pool_capacity=100, train_every_ticks=10, min_train_samples=30)
    pmpc = ParallelMPC(cfg, nominal_model("attitude"), FailingLearner(None), Hover())
    steps = _fly(pmpc, nominal_model("attitude"), 60)
    assert isinstance(pmpc.training_error, RuntimeError)
    assert all(s.model_source is ModelSource.NOMINAL for s in steps)
    assert steps[-1].status is MPCStatus.SOLVED


def test_interface_mismatch_is_rejected() -> None:
    with pytest.raises(ConfigError, match="interface"):
        ParallelMPC(PMPCConfig(), nominal_model("torque"), None, Hover())


def _pushed(plant, x, u, push_n_accel):
    """One step of ``plant`` plus an external north acceleration (m/s²) over the period."""
    nxt = plant.predict(x[None], u[None])[0]
    dt = plant.dt_s
    nxt[0] += 0.5 * push_n_accel * dt * dt
    nxt[3] += push_n_accel * dt
    return nxt


def _fly_with_push(cfg, push_ticks: range, plant_after=None, n: int = 200):
    plant = nominal_model("attitude")
    pmpc = ParallelMPC(cfg, nominal_model("attitude"), OracleLearner(plant), Hover())
    x = np.zeros(NX)
    x[2] = -1.0
    for k in range(n):
        st = pmpc.step(x, k * 0.02)
        p = plant if plant_after is None or k < push_ticks.start else plant_after
        x = _pushed(p, x, st.u, 3.0 if k in push_ticks else 0.0)
    return pmpc


def test_transient_filter_keeps_a_short_push_out_of_the_pool() -> None:
    # GIVEN a vehicle pushed for 0.3 s (15 ticks) while hovering
    cfg = PMPCConfig(mpc=FAST_MPC, pool_capacity=300, train_every_ticks=0, min_train_samples=30)
    pmpc = _fly_with_push(cfg, range(100, 115))
    # THEN the push's transitions were quarantined and dropped, not learned from
    assert 10 <= pmpc.counters()["transients_dropped"] <= 16
    assert pmpc.counters()["changes_admitted"] == 0
    assert len(pmpc.pool) == 199 - pmpc.counters()["transients_dropped"]
    # AND with the filter off every transition is stored (Alg. 3 as written)
    off = dataclasses.replace(cfg, transient_filter=TransientFilterConfig(enabled=False))
    assert len(_fly_with_push(off, range(100, 115)).pool) == 199


def test_transient_filter_admits_a_lasting_change_and_forgets_the_old_dynamics() -> None:
    # GIVEN a vehicle that becomes 30 % heavier at tick 100 and stays so
    cfg = PMPCConfig(mpc=FAST_MPC, pool_capacity=300, train_every_ticks=0, min_train_samples=30)
    pmpc = _fly_with_push(cfg, range(100, 101), plant_after=_heavy_plant())
    # THEN after persist_s the outliers count as a dynamics change: they and all later
    # transitions are learned, and the transitions from before the change are forgotten
    assert pmpc.counters()["changes_admitted"] == 1
    assert pmpc.counters()["transients_dropped"] == 0
    assert len(pmpc.pool) <= 100
    keep = dataclasses.replace(
        cfg, transient_filter=TransientFilterConfig(forget_on_change=False))
    assert len(_fly_with_push(keep, range(100, 101), plant_after=_heavy_plant()).pool) == 199


def test_learned_model_is_not_trusted_outside_the_states_it_was_fitted_on() -> None:
    # GIVEN a learned model (better than the nominal one) fitted on hover data only
    plant = _heavy_plant()
    cfg = PMPCConfig(mpc=FAST_MPC, pool_capacity=200, train_every_ticks=10, min_train_samples=40,
                     gate=ONE_FIT)
    pmpc = ParallelMPC(cfg, nominal_model("attitude"), OracleLearner(plant), Hover())
    steps = _fly(pmpc, plant, 90)
    assert steps[-1].model_source is ModelSource.LEARNED
    before = pmpc.counters()["out_of_domain_ticks"]
    # WHEN the state leaves that domain (2 m/s north, never seen)
    x = np.zeros(NX)
    x[2], x[3] = -1.0, 2.0
    st = pmpc.step(x, 90 * 0.02)
    # THEN the MPC plans with the nominal model for that tick, and counts it
    assert st.model_source is ModelSource.NOMINAL
    assert pmpc.counters()["out_of_domain_ticks"] == before + 1


def test_transient_filter_config_rejects_bad_values() -> None:
    with pytest.raises(ConfigError, match=r"transient_filter\.persist_s"):
        TransientFilterConfig(persist_s=0.0)
    with pytest.raises(ConfigError, match=r"transient_filter\.alpha"):
        TransientFilterConfig(alpha=1.5)
