"""Parallel MPC (paper Sec. 3.4, Alg. 3): the artificial system learns while the MPC flies.

One :meth:`ParallelMPC.step` per control tick:

1. store the last transition (S_{k−1}, U_{k−1}, S_k) in the experience pool (Alg. 3 steps 7–12)
   and measure the one-step prediction error of the model that planned it
   (:mod:`~pmpc_offboard.algorithm.pool_feeder`: the ground guard and the transient filter);
2. let the learner train on the pool (Alg. 3 step 13,
   :mod:`~pmpc_offboard.algorithm.fit_schedule`): ``mode='sync'`` in the calling thread every
   ``train_every_ticks`` ticks (bit-for-bit reproducible: what the in-process experiments use),
   or ``mode='worker'`` by the ``FitRunner`` the caller passes (``fit_runner``, e.g.
   ``pmpc_offboard.learning.worker.ThreadedFitRunner``: a thread), whose immutable models the
   preparation phase collects (training never blocks a tick; ``adopt_after_ticks`` > 0 adopts
   each fit a fixed number of ticks after its snapshot, for the simulator's virtual time);
3. run the MPC (Alg. 2, ``ltv_mpc``) on the last *published* model and return the
   first input (Alg. 3 steps 14–17).

The gate (docs/design.md, :mod:`~pmpc_offboard.algorithm.fit_schedule`): the MPC starts on
the nominal model and hands over to the learned one when a fit predicts held-out transitions
better than the nominal model and its input gains lie near the physics prior. Which model flies
each tick (:mod:`~pmpc_offboard.algorithm.model_handover`): the learned model only within its
trust region, until the in-flight watchdog or the closed-loop supervisor hands it back; while it
flies, its inputs are clipped into the *prior band* about a shadow nominal MPC's
(:mod:`~pmpc_offboard.algorithm.shadow_planner`). The transition each sample completes, across
gaps and input delays, is the :mod:`~pmpc_offboard.algorithm.tick_chain`'s.

No clock is read here: ticks are counted, times come from the caller (vehicle time ``t_s``).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pmpc_offboard.algorithm.delay_compensation import (
    TICK_TOLERANCE,
    delay_fraction,
    interpolate_state,
    linearise_ahead,
    predict_ahead,
)
from pmpc_offboard.algorithm.experience_pool import ExperiencePool, PoolSnapshot
from pmpc_offboard.algorithm.fit_runner import FitRunner
from pmpc_offboard.algorithm.fit_schedule import FitScheduler, GateObserver, Learner
from pmpc_offboard.algorithm.gate import GateReport
from pmpc_offboard.algorithm.layout import NX, Interface
from pmpc_offboard.algorithm.ltv_mpc import LinearTimeVaryingMPC
from pmpc_offboard.algorithm.model_handover import Handover, ModelSource, NextTick, Publication
from pmpc_offboard.algorithm.mpc_config import MPCConfig
from pmpc_offboard.algorithm.mpc_result import MPCResult, MPCStatus
from pmpc_offboard.algorithm.pmpc_config import ModelSelection, PMPCConfig, TrainingMode
from pmpc_offboard.algorithm.pool_feeder import PoolFeeder
from pmpc_offboard.algorithm.qp_backends import QPBackend
from pmpc_offboard.algorithm.quadrotor import DiscreteModel, nominal_model
from pmpc_offboard.algorithm.references import Reference
from pmpc_offboard.algorithm.shadow_planner import ShadowPlanner
from pmpc_offboard.algorithm.tick_chain import TickChain, Transition
from pmpc_offboard.errors import ConfigError, InputError

FloatArray = NDArray[np.float64]

_LOG = logging.getLogger(__name__)


@dataclass(frozen=True)
class ControlStep:
    """What one tick produced: the setpoint and how it came about."""

    #: input to apply (4,), in the interface's units; never NaN
    u: FloatArray
    #: how the MPC obtained u
    status: MPCStatus
    #: which model the MPC predicted with
    model_source: ModelSource
    #: learned-model version used (0 = nominal)
    model_version: int
    #: the MPC step in full (plan, timings, violations)
    mpc: MPCResult
    #: [m] position error of the one-step prediction of this state by the model that planned
    #: the previous tick (NaN when there was no previous tick)
    onestep_pred_error_m: float
    #: transitions in the experience pool
    pool_size: int
    #: [s] the tick's time as given
    t_s: float
    #: the last gate evaluation (None before the first fit)
    gate: GateReport | None = None


class ParallelMPC:
    """Alg. 3: owns the experience pool, the learner (in a worker or in line) and the MPC.

    ``ParallelMPC(config, nominal_model, learner, reference)``: ``nominal_model`` is the prior
    (:func:`quadrotor.nominal_model`, perturbed or not, or the true model for the oracle
    baseline; it may be replaced between steps); ``learner`` an ``ArtificialSystem`` (None:
    nominal MPC only); ``reference`` gives the targets S^d; ``qp_backend`` the MPC's QP solver
    (None: the one ``config.mpc`` selects). Call :meth:`close` (or use ``with``) to stop a
    worker.

    The step's collaborators: :class:`PoolFeeder` (what the pool learns), :class:`FitScheduler`
    (when the learner fits, and the gate), :class:`Handover` (which model flies) and
    :class:`ShadowPlanner` (the prior band). This class keeps the tick chain (the previous
    ticks' states, inputs, delays and models) and runs the feedback and preparation phases.
    """

    def __init__(
        self,
        config: PMPCConfig | None,
        nominal_model: DiscreteModel,
        learner: Learner | None,
        reference: Reference,
        fit_runner: FitRunner[Publication] | None = None,
        qp_backend: QPBackend | None = None,
    ) -> None:
        self.config = cfg = config if config is not None else PMPCConfig()
        if Interface(nominal_model.interface) is not cfg.mpc.interface:
            raise ConfigError(
                f"nominal_model.interface {nominal_model.interface!r} does not match "
                f"mpc.interface {cfg.mpc.interface.value!r}"
            )
        dt = float(nominal_model.dt_s)
        if not (math.isfinite(dt) and dt > 0.0):
            raise ConfigError(f"nominal_model.dt_s must be > 0, got {dt!r}")
        self.dt_s = dt
        self.nominal = nominal_model
        self.learner = learner
        self.reference = reference
        self.mpc = LinearTimeVaryingMPC(cfg.mpc, backend=qp_backend)
        band_on = (cfg.prior_band.enabled and "prior_band" not in cfg.ablate
                   and learner is not None and cfg.model_selection is ModelSelection.GATE)
        #: the prior band's shadow: the nominal MPC planning alongside a learned model
        self.shadow = ShadowPlanner(cfg.prior_band, cfg.mpc, band_on, dt, self._horizon_targets)
        self.feeder = PoolFeeder(cfg, dt, learner is not None)
        initial: DiscreteModel | None = None
        version = 0
        if (
            learner is not None
            and cfg.model_selection is ModelSelection.LEARNED
            and learner.fitted
        ):
            initial = learner.model()
            version = int(getattr(initial, "version", 0))
        self.handover = Handover(cfg, Publication(initial, version, None))
        runner: FitRunner[Publication] | None = None
        if cfg.mode is TrainingMode.WORKER and learner is not None and cfg.train_every_ticks > 0:
            if fit_runner is None:
                raise ConfigError("mode 'worker' trains away from the tick: pass a fit runner "
                                  "(pmpc_offboard.learning.worker.ThreadedFitRunner), or use "
                                  "mode 'sync'")
            runner = fit_runner
        self.fitting = (FitScheduler(cfg, learner, self.mpc, runner)
                        if learner is not None else None)
        self._ticks = 0
        self._t_now = math.nan
        self._last_yaw = 0.0
        #: the previous ticks, and the transition each sample completes
        self.chain = TickChain(dt)
        #: delay-compensation predictions that raised (the tick planned from S_k)
        self._delay_failures = 0
        #: True: :meth:`step` returns after the feedback phase and the owner calls
        #: :meth:`prepare_next` once the setpoint is out (the daemon); False: step runs both
        self.defer_preparation = False
        #: a step ran since the last preparation
        self._owed = False
        self._next: NextTick | None = None

    # -- lifecycle and figures ---------------------------------------------------------------
    def close(self, timeout_s: float | None = 30.0) -> None:
        """Stop the fit runner (no-op in sync mode)."""
        if self.fitting is not None:
            self.fitting.close(timeout_s)

    def __enter__(self) -> ParallelMPC:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def counters(self) -> dict[str, int]:
        """Return what happened to the transitions and models so far (summary.json)."""
        feeder, handover, band = self.feeder, self.handover, self.shadow.band
        return {
            "fits": self.fits,
            "pool_size": len(self.pool),
            "skipped_transitions": self.chain.skipped_transitions,
            "transients_dropped": feeder.transient_filter.transients_dropped,
            "changes_admitted": feeder.transient_filter.changes_admitted,
            "frozen_rejected": feeder.frozen_rejected,
            "out_of_domain_ticks": handover.out_of_domain_ticks,
            "revocations": handover.revocations,
            "supervisor_revocations": handover.supervisor.revocations,
            "supervisor_held_ticks": handover.supervisor.held_ticks,
            "band_clipped_ticks": band.clipped_ticks,
            "band_revocations": band.revocations,
            "prediction_failures": feeder.prediction_failures + self._delay_failures,
            "preparations_unused": self.mpc.preparations_unused,
            "first_stage_refreshes": self.mpc.first_stage_refreshes,
            **{f"pool_rejected_{k}": int(v) for k, v in self.pool.rejected.items()},
        }

    @property
    def pool(self) -> ExperiencePool:
        """Return the experience pool (Alg. 3's 𝒩 newest transitions)."""
        return self.feeder.pool

    @property
    def fits(self) -> int:
        """Return the fits that produced a model."""
        return self.fitting.fits if self.fitting is not None else 0

    @property
    def last_gate(self) -> GateReport | None:
        """Return the last gate evaluation (None before the first gated fit)."""
        return self.handover.published.gate

    @property
    def training_error(self) -> BaseException | None:
        """Return the last exception a fit raised (the MPC flies on the last published model)."""
        return self.fitting.training_error if self.fitting is not None else None

    @property
    def worker_error(self) -> BaseException | None:
        """Return the last exception a fit raised (alias of ``training_error``)."""
        return self.training_error

    @property
    def fit_observer(self) -> Callable[[object], None] | None:
        """Return what is called with every fit's report, in the thread that fitted it."""
        return self.fitting.fit_observer if self.fitting is not None else None

    @fit_observer.setter
    def fit_observer(self, fn: Callable[[object], None] | None) -> None:
        if self.fitting is not None:
            self.fitting.fit_observer = fn

    @property
    def gate_observer(self) -> GateObserver | None:
        """Return what is called after every gated fit (``FitScheduler.gate_observer``)."""
        return self.fitting.gate_observer if self.fitting is not None else None

    @gate_observer.setter
    def gate_observer(self, fn: GateObserver | None) -> None:
        if self.fitting is not None:
            self.fitting.gate_observer = fn

    @property
    def model_in_use(self) -> tuple[ModelSource, int, DiscreteModel]:
        """Return (source, version, model) the next step will plan with."""
        return self.handover.model_in_use(self.nominal)

    # -- training ----------------------------------------------------------------------------
    def _fit_now(self, snap: PoolSnapshot, once: bool = False) -> Publication | None:
        """Fit and gate a snapshot against the prior and tick time current when it runs."""
        assert self.fitting is not None
        return self.fitting.guarded_fit(snap, self.nominal, self._t_now, once)

    def _train(self) -> None:
        """Publish what a fit finished, and fit if this tick is due (Alg. 3 step 13)."""
        if self.fitting is None:
            return
        pub = self.fitting.adopt_due(self._ticks)
        if pub is not None:
            self.handover.published = pub
        pub = self.fitting.train(self._ticks, len(self.pool), self.pool.snapshot, self._fit_now)
        if pub is not None:
            self.handover.published = pub

    def warm_start(self, snapshot: PoolSnapshot) -> GateReport | None:
        """Seed the experience pool with earlier experience and fit on it at once.

        ``snapshot``: transitions of an earlier flight of this vehicle (e.g. the pool of a
        ``replay --mode fit`` checkpoint), oldest first. The learner is fitted on all of it
        (a whole flight covers more states than 𝒩 ticks), gated like any other fit, so a
        checkpoint that does not predict this vehicle better than the nominal model is not
        used; the pool then keeps its newest 𝒩 transitions. Returns the gate's report (None:
        no learner, too little data, or the fit failed).
        """
        pub = self._fit_now(snapshot, once=True) if self.fitting is not None else None
        for s, u, s_next in zip(snapshot.s, snapshot.u, snapshot.s_next, strict=True):
            self.pool.add(s, u, s_next)
        if pub is None:
            return None
        self.handover.published = pub
        return pub.gate

    # -- control -----------------------------------------------------------------------------
    def _delay_fraction(self, input_delay_s: float) -> float:
        return delay_fraction(input_delay_s, self.dt_s,
                              "delay_compensation" in self.config.ablate)

    def _horizon_targets(self, t_s: float, delay_s: float) -> FloatArray:
        """Return S^d (N, 12) for x_1..x_N at ``t_s`` [s], the inputs acting ``delay_s`` late."""
        n = self.config.mpc.horizon
        return np.asarray(
            self.reference.target_states(t_s + delay_s + self.dt_s * np.arange(1, n + 1)),
            dtype=float)

    def hover_setpoint(self, state12: ArrayLike | None = None) -> FloatArray:
        """Return the nominal hover input (4,) at a state: what to send on a stale or bad state.

        Never raises on a non-finite state (the yaw of the last good state is held). The
        transition chain is broken: the next step stores no transition across this gap.
        """
        x = np.zeros(NX)
        x[8] = self._last_yaw
        if state12 is not None:
            s = np.asarray(state12, dtype=float).reshape(-1)
            if s.shape == (NX,):
                x = np.where(np.isfinite(s), s, x)
        self.chain.break_chain()
        self.mpc.reset()
        return self.mpc.hover_input(x, self.nominal)

    def step(
        self,
        state12: ArrayLike,
        t_s: float,
        u_applied: ArrayLike | None = None,
        input_delay_s: float = 0.0,
        applied_delay_s: float | None = None,
        ground_contact: bool = False,
    ) -> ControlStep:
        """Return the setpoint for measured state S_k (12,) at vehicle time t_s (s) (Alg. 3).

        ``u_applied`` (4,): the input the vehicle actually received since the previous step,
        when that differs from what the previous step returned: the setpoint after the
        safety filter, or the plan's input that replaced a late step. The transition
        (S_{k-1}, U_{k-1}, S_k) of Alg. 3 steps 7–12 and the MPC's input-rate cost use it,
        so the pool never learns from an input that was not flown. None (or non-finite): the
        previous step's own u.

        ``input_delay_s`` [s], in [0, dt): how long after the sample S_k the returned input
        takes effect (telemetry transport + this step + setpoint transport; the daemon
        measures it, 0 in lockstep and in the in-process experiment). With a delay d the
        inputs do not act over [t_k, t_k+1] but over [t_k + d, t_k+1 + d]: the pool stores the
        transitions between states interpolated to those instants (Alg. 3 steps 7–12, one
        tick later), and the MPC plans from the state predicted for t_k + d under the input
        still applied, against targets shifted by d (eq. 19 from the right initial state).
        A delay the model ignores biases the learned input gains (measured: a 5–12 ms delay
        made the learned model lose the helix after a hover; docs/design.md). Larger values are
        clipped to 0.95 dt. ``applied_delay_s`` [s]: the delay with which ``u_applied``
        actually took effect after the previous sample, when it differs from that step's
        ``input_delay_s`` (a setpoint sent late, at the step's budget); None: as expected.
        ``ground_contact``: the caller knows the vehicle touches the ground at S_k (a land
        detector); no transition with this sample enters the pool (``pool_ground_guard``).
        """
        x = np.asarray(state12, dtype=float)
        if x.shape != (NX,):
            raise InputError(f"state12 must have shape ({NX},), got {x.shape}")
        if not np.all(np.isfinite(x)):
            raise InputError(f"state12 must be finite, got {x.tolist()}")
        if not math.isfinite(t_s):
            raise InputError(f"t_s must be finite, got {t_s!r}")
        alpha = self._delay_fraction(input_delay_s)
        if self._owed:
            # the owner did not run the deferred preparation: nothing may be skipped
            self.prepare_next()
        cs = self._feedback(x.copy(), float(t_s), u_applied, alpha, applied_delay_s,
                            bool(ground_contact))
        self._owed = True
        if self.defer_preparation:
            return cs
        self.prepare_next()
        return replace(cs, gate=self.handover.published.gate)  # a fit in the preparation: its gate
    def _feedback(
        self,
        x: FloatArray,
        t_s: float,
        u_applied: ArrayLike | None,
        alpha: float,
        applied_delay_s: float | None,
        contact: bool = False,
    ) -> ControlStep:
        """Feedback phase of :meth:`step`: from the measured state to the setpoint.

        What needs S_k: the transition it completes is learned first (Alg. 3 steps 7–12: the
        in-flight watchdog checks the model in use before it plans again, and revokes it in
        this tick), then the delay compensation, the targets and the QP (prepared, if the
        preparation ran, about the predicted state: ``LinearTimeVaryingMPC.prepare_next``).
        """
        self._last_yaw = float(x[8])
        self._ticks += 1
        self._t_now = t_s
        chain = self.chain
        if applied_delay_s is not None and chain.prev is not None:
            chain.alpha = self._delay_fraction(applied_delay_s)
        u_prev, tr = chain.advance(x, t_s, u_applied, contact)
        pred_err = math.nan
        if tr is not None:
            pred_err = self._learn_transition(tr)
        nxt, self._next = self._next, None
        if nxt is None:
            nxt = self._select(x, t_s, for_next_tick=False)
        source, version, model, pub = self.handover.confirm(nxt, x, self.nominal)
        delay = alpha * self.dt_s
        x0 = x
        if alpha > 0.0 and u_prev is not None:
            # delay compensation: plan from the state at which u_0 will take effect, reached
            # under the input still applied (the model's one-step prediction, interpolated)
            ahead = self._delay_prediction(x, u_prev, model, nxt, t_s)
            if ahead is not None and np.all(np.isfinite(ahead)):
                x0 = interpolate_state(x, ahead, alpha)
        targets = self._horizon_targets(t_s, delay)
        res = self.mpc.solve(x0, targets, model, u_prev)  # Alg. 3 steps 14–16
        u0 = res.u0
        if source is ModelSource.LEARNED:
            u0 = self.shadow.banded(x0, targets, u_prev, res, t_s, self.nominal)
        else:
            self.shadow.idle()
        chain.record(x, u0, t_s, model, alpha)
        return ControlStep(
            u=u0,
            status=res.status,
            model_source=source,
            model_version=version,
            mpc=res,
            onestep_pred_error_m=pred_err,
            pool_size=len(self.pool),
            t_s=t_s,
            gate=pub.gate,
        )

    def _learn_transition(self, tr: Transition) -> float:
        """Learn a transition (``PoolFeeder.learn``) and show it to the watchdog; its error [m].

        The watchdog checks the model in use before it plans again, and revokes it this tick.
        """
        learned = self.feeder.learn(tr.s, tr.u, tr.s_next, tr.model, self.nominal,
                                    self.handover.judge(tr.model), tr.contact, self._t_now)
        if learned.pred is not None and learned.nom is not None:
            self.handover.watch(learned.pred, learned.nom, tr.s_next, tr.model)
        return learned.pred_err_m

    def _delay_prediction(
        self, x: FloatArray, u_held: FloatArray, model: DiscreteModel, nxt: NextTick,
        t_s: float,
    ) -> FloatArray | None:
        """Return the one-step prediction F(S_k, U held) (12,) for the delay compensation.

        From the preparation's linearisation about the predicted sample when it was made for
        this model and tick (``delay_compensation.predict_ahead``), else evaluated; None if the
        model raised.
        """
        lin = nxt.delay
        if not (lin is not None and nxt.model is model
                and abs(t_s - nxt.t_expected_s) <= TICK_TOLERANCE * self.dt_s):
            lin = None
        try:
            return predict_ahead(x, u_held, model, lin)
        except Exception:
            _LOG.exception("delay compensation: prediction failed; planning from S_k")
            self._delay_failures += 1
            return None

    def _select(
        self, x_expected: FloatArray | None, t_s: float, for_next_tick: bool
    ) -> NextTick:
        """Adopt the newest publication and return the model the next tick plans with.

        ``x_expected``: the state the tick is expected to start from, for the trust region
        (the feedback checks the measured state again); None: not checked here. ``t_s`` [s]:
        the tick's time (the supervisor's hold-off). ``for_next_tick``: chosen in the
        preparation, with the delay compensation linearised for the next sample (else for the
        tick at hand, nothing prepared).
        """
        source, version, model, pub, outside = self.handover.choose(
            self.mpc, self.nominal, x_expected, t_s)
        prev = self.chain.prev if for_next_tick else None
        if prev is None:
            return NextTick(source, version, model, pub, outside, math.nan, None)
        return NextTick(source, version, model, pub, outside, prev[2] + self.dt_s,
                        linearise_ahead(model, self.mpc.last_plan(), self.chain.alpha, prev[1]))

    def _foresee_transition(self) -> None:
        """Evaluate the predictions the next step's transition will need, ahead (preparation).

        The step uses them only if start, input and models are exactly these
        (``TickChain.next_start``; U_k as returned: if the owner sends another, the step
        evaluates again).
        """
        self.feeder.forget_foreseen()
        start = self.chain.next_start()
        if start is not None:
            s, u, model = start
            self.feeder.foresee(s, u, model, self.nominal, self.handover.judge(model))

    def _supervise(self) -> None:
        """Judge the tick just flown (preparation phase): ``Handover.supervise``.

        Gate selection with a learner only, and not with the watchdog ablated.
        """
        prev = self.chain.prev
        if (prev is None or self.learner is None or "watchdog" in self.config.ablate
                or self.config.model_selection is not ModelSelection.GATE):
            return
        x, _, t_s = prev
        self.handover.supervise(x, t_s, self.reference, self.shadow.take_revoked(),
                                self.feeder.transient_filter.quarantined)

    def prepare_next(self) -> None:
        """Preparation phase (after the setpoint went out): all the next tick can do ahead.

        Trains (Alg. 3 step 13; in ``worker`` mode only hands the worker a snapshot), adopts
        the newest published model (trust region checked on the predicted state), and
        linearises it about the plan shifted by one step from the predicted state (the
        real-time iteration's preparation, ``LinearTimeVaryingMPC.prepare_next``) and about the
        predicted next sample for the delay compensation. The next :meth:`step` then learns
        its transition, which the watchdog needs before the model plans again, and only
        completes and solves the QP (measured: docs/performance.md). Called by :meth:`step`
        itself unless ``defer_preparation``; a preparation the owner skipped is run at the
        next step's start.
        """
        self._owed = False
        self._supervise()
        self._train()  # Alg. 3 step 13
        self._foresee_transition()
        x_pred = self.mpc.predicted_state()
        prev = self.chain.prev
        t_next = prev[2] + self.dt_s if prev is not None else math.nan
        nxt = self._select(x_pred, t_next, for_next_tick=True)
        self._next = nxt
        if x_pred is not None:
            self.mpc.prepare_next(x_pred, nxt.model)
        self.shadow.plan_next(x_pred, nxt.source is ModelSource.LEARNED,
                              (prev[1], prev[2]) if prev is not None else None,
                              self.chain.alpha * self.dt_s, self.nominal)


def nominal_parallel_mpc(
    interface: Interface | str, reference: Reference, config: PMPCConfig | None = None
) -> ParallelMPC:
    """Return a ParallelMPC on the default nominal model of an interface with no learner."""
    iface = Interface(interface)
    cfg = config if config is not None else PMPCConfig(mpc=MPCConfig(interface=iface))
    return ParallelMPC(cfg, nominal_model(iface), None, reference)
