"""Parallel MPC (paper Sec. 3.4, Alg. 3): the artificial system learns while the MPC flies.

One :meth:`ParallelMPC.step` per control tick:

1. store the last transition (S_{k−1}, U_{k−1}, S_k) in the experience pool (Alg. 3 steps 7–12)
   and measure the one-step prediction error of the model that planned it;
2. let the learner train on the pool (Alg. 3 step 13), either
   - ``mode='sync'``: in the calling thread every ``train_every_ticks`` ticks with a fixed
     ``train_budget`` (bit-for-bit reproducible: what the in-process experiments use), or
   - ``mode='worker'``: by the ``FitRunner`` the caller passes (``fit_runner``, e.g.
     ``pmpc_offboard.learning.worker.ThreadedFitRunner``: a thread), fed with pool snapshots
     every ``train_every_ticks`` ticks; the control thread collects the immutable model
     snapshots it produces in the preparation phase (training never blocks a tick). With
     ``adopt_after_ticks`` = k > 0 the fit of the snapshot handed over at tick n is adopted at
     tick n + k exactly, the step waiting for it if it is still running: for virtual time (the
     simulator's lockstep), where waiting costs no vehicle time and the flight becomes
     reproducible;
3. run the MPC (Alg. 2, ``ltv_mpc``) on the last *published* model and return the
   first input (Alg. 3 steps 14–17).

The gate (docs/design.md): the MPC starts on the nominal model and hands over to the learned one
when, after a fit, the learned model's one-step prediction error on held-out transitions (the
newest ``holdout_fraction`` of the pool, never trained on in that fit) is below ``margin`` times
the nominal model's error on the same transitions. The gate is re-evaluated after every fit, so
it stays in force in flight: a learned model that becomes worse than the nominal one is dropped.

Two further tests guard the MPC against a model that predicts well but has input gains far from
the physics prior: the MPC acts through ∂F/∂U, which one-step errors on held-out data of narrow
excitation barely check. The relative deviation of the whole input Jacobian is bounded
(``max_input_gain_deviation``), and so is each input's gain along the nominal model's direction
(``input_gain_bounds``, :func:`input_gain_ratios`): a learned model that believes an input acts
at half its strength makes the MPC command twice the input, which saturates the autopilot, whose
weaker response the learner then fits as a still lower gain (measured on the 2 m/s circle and
figure-8: learned gains 0.3–0.7 x the nominal's, one-step and 20-step prediction errors 4x
below the nominal's, and the vehicle flown into the ground; on the helix 0.8–1.2).

Between fits an in-flight watchdog compares, tick by tick, the one-step errors of the learned model
in use and of the nominal model on the newest transition (which no published model has seen) and
sends the MPC back to the nominal model as soon as the learned one predicts worse (``revocations``
counts it); the next fit that passes the gate hands over again.

Two further guards keep the learned model honest where Alg. 3 is silent (measured: docs/design.md):

- the *transient filter* (``transient_filter``) holds back transitions whose one-step error
  jumps far above the recent level; if the jump is over soon (a push, a gust) they never reach
  the pool, if it lasts the dynamics changed: they are admitted and the older transitions
  forgotten, so the next fits learn the vehicle as it now is;
- the *trust region*: a learned model is used only while the measured state (velocity, roll,
  pitch, Euler rates) lies within the widened range of the states it was fitted on; outside it
  the MPC plans with the nominal model for that tick (``out_of_domain_ticks``).

The gate error is Σ_i MSE_i / var_i over the 12 state components: the mean squared one-step error
of component i (angles wrapped) divided by the variance of that component's change over the
held-out transitions (floored by ``_GATE_STD_FLOOR``²), so position, velocity, angle and rate
errors count alike.

No clock is read here: ticks are counted, times come from the caller (vehicle time ``t_s``).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from enum import StrEnum
from typing import Final, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pmpc_offboard.algorithm.delay_compensation import MAX_DELAY_FRACTION, interpolate_state
from pmpc_offboard.algorithm.experience_pool import ExperiencePool, PoolSnapshot
from pmpc_offboard.algorithm.fit_runner import FitRunner
from pmpc_offboard.algorithm.gate import (
    GAIN_POINTS,
    GateReport,
    default_input_gain_bounds,
    gains_within,
    gate_error,
    input_gain_deviation,
    input_gain_ratios,
)
from pmpc_offboard.algorithm.layout import ANGLE_INDICES, NU, NX, POS, Interface
from pmpc_offboard.algorithm.ltv_mpc import LinearTimeVaryingMPC
from pmpc_offboard.algorithm.model_supervisor import ModelSupervisor
from pmpc_offboard.algorithm.mpc_config import MPCConfig
from pmpc_offboard.algorithm.mpc_result import MPCResult, MPCStatus
from pmpc_offboard.algorithm.pmpc_config import (
    ModelSelection,
    PMPCConfig,
    TrainingMode,
)
from pmpc_offboard.algorithm.prior_band import PriorBand
from pmpc_offboard.algorithm.qp_backends import QPBackend
from pmpc_offboard.algorithm.quadrotor import DiscreteModel, nominal_model
from pmpc_offboard.algorithm.references import Reference
from pmpc_offboard.algorithm.rti import PreparedModel, state_deviation, within_rti_tolerance
from pmpc_offboard.algorithm.transient_filter import (
    TransientFilter,
    velocity_residual,
)
from pmpc_offboard.algorithm.trust_region import in_domain, training_domain
from pmpc_offboard.errors import ConfigError, InputError

FloatArray = NDArray[np.float64]

_LOG = logging.getLogger(__name__)

_ANGLES: Final = np.array(ANGLE_INDICES)
#: In-flight watchdog: error scales per component (m, m/s, rad, rad/s: a 50 Hz one-step error
#: of this size counts 1), EWMA weight, and ticks before it may revoke.
_WATCH_SCALE: Final = np.array([1e-3] * 3 + [1e-2] * 3 + [1e-3] * 3 + [1e-2] * 3)
_WATCH_ALPHA: Final = 0.1
_WATCH_MIN_TICKS: Final = 5
#: A tick farther than this fraction of dt_s from the expected time breaks the transition chain.
_TICK_TOLERANCE: Final = 0.25
class ModelSource(StrEnum):
    """Which model the MPC predicted with."""

    NOMINAL = "nominal"
    LEARNED = "learned"


class Learner(Protocol):
    """What ParallelMPC needs of ``artificial_system.ArtificialSystem``."""

    @property
    def fitted(self) -> bool:
        """Return True once a model has been published."""
        ...

    def fit(self, snapshot: PoolSnapshot, budget: int | None = None) -> object:
        """Train on a snapshot and publish a new model (returns a FitReport)."""
        ...

    def model(self) -> DiscreteModel:
        """Return the last published (immutable) model."""
        ...


@dataclass(frozen=True)
class _Published:
    """Immutable hand-over record: swapped atomically (one reference assignment)."""

    model: DiscreteModel | None
    version: int
    gate: GateReport | None
    #: trust region of ``model`` over ``_DOMAIN_IDX``: (low, high) of the states it was fitted on,
    #: widened; None = no restriction (a model given from outside, e.g. a frozen one)
    domain: tuple[FloatArray, FloatArray] | None = None
    #: the MPC's per-model data for ``model``, computed by the learner (None: on first use)
    prepared: PreparedModel | None = None
    #: the fitted model whether or not the gate let it fly (None: no fit): the transient
    #: filter judges transitions by the learner's newest prediction, whichever model planned
    candidate: DiscreteModel | None = None


@dataclass(frozen=True)
class _NextTick:
    """What the preparation phase chose and linearised for the next tick (``prepare_next``)."""

    source: ModelSource
    version: int
    model: DiscreteModel
    #: the publication the model came from (its gate report, domain, prepared data)
    published: _Published
    #: the nominal model was chosen because the predicted state left the learned one's domain
    out_of_domain: bool
    #: [s] vehicle time the next sample is expected at (the delay linearisation's validity)
    t_expected_s: float
    #: delay compensation linearised about the predicted sample: (x̂ (12,), u held (4,),
    #: f (12,), ∂f/∂x (12, 12), ∂f/∂u (12, 4)) of the one-step model; None without a delay
    delay: tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray] | None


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


def _slice(snap: PoolSnapshot, start: int, stop: int) -> PoolSnapshot:
    return PoolSnapshot(
        snap.s[start:stop], snap.u[start:stop], snap.s_next[start:stop], snap.first_seq + start
    )


class ParallelMPC:
    """Alg. 3: owns the experience pool, the learner (in a worker or in line) and the MPC.

    ``ParallelMPC(config, nominal_model, learner, reference)``: ``nominal_model`` is the prior
    (:func:`quadrotor.nominal_model`, perturbed or not, or the true model for the oracle
    baseline); ``learner`` an ``ArtificialSystem`` (None: nominal MPC only); ``reference`` gives
    the targets S^d; ``qp_backend`` the MPC's QP solver (None: the one ``config.mpc``
    selects). Call :meth:`close` (or use ``with``) to stop a worker.
    """

    def __init__(
        self,
        config: PMPCConfig | None,
        nominal_model: DiscreteModel,
        learner: Learner | None,
        reference: Reference,
        fit_runner: FitRunner[_Published] | None = None,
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
        #: the prior band's shadow: the nominal MPC planning alongside a learned model
        band_on = (cfg.prior_band.enabled and "prior_band" not in cfg.ablate
                   and learner is not None and cfg.model_selection is ModelSelection.GATE)
        self.shadow_mpc = LinearTimeVaryingMPC(cfg.mpc) if band_on else None
        assert cfg.mpc.u_min is not None and cfg.mpc.u_max is not None
        assert cfg.mpc.input_scale is not None
        self.prior_band = PriorBand(cfg.prior_band, cfg.mpc.u_min, cfg.mpc.u_max,
                                    cfg.mpc.input_scale)
        #: the shadow planned the last tick (its stored plan is the one to shift)
        self._shadow_warm = False
        #: the shadow's input for the tick it was planned for: (vehicle time s, U (4,))
        self._shadow_u: tuple[float, FloatArray] | None = None
        self._band_revoked = False
        self.pool = ExperiencePool(cfg.pool_capacity, NX, NU)
        self._gain_bounds = (cfg.gate.input_gain_bounds
                             or default_input_gain_bounds(cfg.mpc.interface))
        #: consecutive fits that passed the gate's tests (the fitting thread's count)
        self._gate_passes = 0
        self._ticks = 0
        self._prev: tuple[FloatArray, FloatArray, float] | None = None
        self._prev_model: DiscreteModel | None = None
        #: input delay of the previous tick, in periods
        self._prev_alpha = 0.0
        #: the tick before the previous one (state, applied input, delay, model), if regular
        self._prev2: tuple[FloatArray, FloatArray, float, DiscreteModel | None] | None = None
        #: the caller's ground-contact flags of the previous two samples (S_{k-1}, S_{k-2})
        self._contact_prev = (False, False)
        #: in-flight watchdog: running mean squared scaled one-step errors (learned, nominal)
        self._watch_err = np.zeros(2)
        self._watch_n = 0
        self._watch_model: DiscreteModel | None = None
        self.revocations = 0
        #: closed-loop supervisor (gate selection only): judged in the preparation phase
        self.supervisor = ModelSupervisor(cfg.supervisor)
        #: the source that flew the last tick, and whether its state left the trust region
        self._last_source = ModelSource.NOMINAL
        self._left_domain = False
        self._watch_revoked = False
        #: keeps transients out of the pool (``transient_filter``)
        self.transient_filter = TransientFilter(cfg.transient_filter, dt)
        self._t_now = math.nan
        #: ticks planned with the nominal model because the state left the learned model's domain
        self.out_of_domain_ticks = 0
        #: one-step predictions that raised (the step went on without the error figure)
        self.prediction_failures = 0
        #: transitions refused because the state did not change at all (a frozen estimator)
        self.frozen_rejected = 0
        self._last_yaw = 0.0
        self.skipped_transitions = 0
        self.fits = 0
        initial: DiscreteModel | None = None
        version = 0
        if (
            learner is not None
            and cfg.model_selection is ModelSelection.LEARNED
            and learner.fitted
        ):
            initial = learner.model()
            version = int(getattr(initial, "version", 0))
        self._published = _Published(initial, version, None)
        self._adopted: PreparedModel | None = None
        #: called with every fit's report (``FitReport``) in the thread that fitted it
        self.fit_observer: Callable[[object], None] | None = None
        #: True: :meth:`step` returns after the feedback phase and the owner calls
        #: :meth:`prepare_next` once the setpoint is out (the daemon); False: step runs both
        self.defer_preparation = False
        #: a step ran since the last preparation
        self._owed = False
        #: predictions of the next transition made by the preparation (``_foresee_transition``):
        #: (start state, input, model, nominal model, prediction, nominal prediction, the
        #: transient filter's judge model, its prediction)
        self._pred_cache: tuple[FloatArray, FloatArray, DiscreteModel | None, DiscreteModel,
                                FloatArray | None, FloatArray | None, DiscreteModel | None,
                                FloatArray | None] | None = None
        self._next: _NextTick | None = None
        #: ``adopt_after_ticks`` > 0: the tick at which the fit in progress is adopted
        self._adopt_at: int | None = None
        #: the last exception a fit raised (the MPC keeps flying on the last published model)
        self.training_error: BaseException | None = None
        #: called after every gated fit, in the thread that fitted, with (vehicle time s of the
        #: fit's tick, the snapshot fitted and held out, the fitted model, the gate report):
        #: for studies of the gate (``tools/eval_learner_safety.py diagnose``); None: nothing
        self.gate_observer: Callable[[float, PoolSnapshot, DiscreteModel, GateReport | None],
                                    None] | None = None
        self._runner: FitRunner[_Published] | None = None
        if cfg.mode is TrainingMode.WORKER and learner is not None and cfg.train_every_ticks > 0:
            if fit_runner is None:
                raise ConfigError("mode 'worker' trains away from the tick: pass a fit runner "
                                  "(pmpc_offboard.learning.worker.ThreadedFitRunner), or use "
                                  "mode 'sync'")
            self._runner = fit_runner

    # -- lifecycle ---------------------------------------------------------------------------
    def close(self, timeout_s: float | None = 30.0) -> None:
        """Stop the fit runner (no-op in sync mode)."""
        if self._runner is not None:
            self._runner.close(timeout_s)

    def counters(self) -> dict[str, int]:
        """Return what happened to the transitions and models so far (summary.json)."""
        return {
            "fits": self.fits,
            "pool_size": len(self.pool),
            "skipped_transitions": self.skipped_transitions,
            "transients_dropped": self.transients_dropped,
            "changes_admitted": self.changes_admitted,
            "frozen_rejected": self.frozen_rejected,
            "out_of_domain_ticks": self.out_of_domain_ticks,
            "revocations": self.revocations,
            "supervisor_revocations": self.supervisor.revocations,
            "supervisor_held_ticks": self.supervisor.held_ticks,
            "band_clipped_ticks": self.prior_band.clipped_ticks,
            "band_revocations": self.prior_band.revocations,
            "prediction_failures": self.prediction_failures,
            "preparations_unused": self.mpc.preparations_unused,
            "first_stage_refreshes": self.mpc.first_stage_refreshes,
            **{f"pool_rejected_{k}": int(v) for k, v in self.pool.rejected.items()},
        }

    @property
    def transients_dropped(self) -> int:
        """Return the transitions the transient filter dropped as transients."""
        return self.transient_filter.transients_dropped

    @property
    def changes_admitted(self) -> int:
        """Return the dynamics changes the transient filter admitted."""
        return self.transient_filter.changes_admitted

    @property
    def filter_events(self) -> list[tuple[float, str, int]]:
        """Return the transient filter's decisions: (vehicle time s, kind, transitions)."""
        return self.transient_filter.events

    @property
    def last_gate(self) -> GateReport | None:
        """Return the last gate evaluation (None before the first gated fit)."""
        return self._published.gate

    @property
    def worker_error(self) -> BaseException | None:
        """Return the last exception a fit raised (alias of ``training_error``)."""
        return self.training_error

    def __enter__(self) -> ParallelMPC:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- training ----------------------------------------------------------------------------
    def _fit_and_gate(self, snap: PoolSnapshot, once: bool = False) -> _Published | None:
        """Fit on all but the newest held-out transitions, gate, and return what to publish.

        ``once``: judged on its own, without the ``passes_to_fly`` hysteresis (a warm start:
        a whole flight's data, fitted once).
        """
        assert self.learner is not None
        cfg = self.config
        n = len(snap)
        n_hold = max(cfg.gate.min_holdout, round(cfg.gate.holdout_fraction * n))
        use_gate = cfg.model_selection is ModelSelection.GATE and "gate" not in cfg.ablate
        n_train = n - n_hold if use_gate else n
        if n_train < cfg.min_train_samples:
            return None
        report = self.learner.fit(_slice(snap, 0, n_train), cfg.train_budget)
        if getattr(report, "skipped", None):
            _LOG.debug("fit skipped: %s", getattr(report, "skipped", ""))
            return None
        self.fits += 1
        if self.fit_observer is not None:
            self.fit_observer(report)
        model = self.learner.model()
        version = int(getattr(model, "version", self.fits))
        if cfg.model_selection is ModelSelection.LEARNED:
            return _Published(model, version, None, candidate=model)
        if cfg.model_selection is ModelSelection.NOMINAL:
            return _Published(None, version, None, candidate=model)
        domain = (None if "trust_region" in cfg.ablate
                  else training_domain(_slice(snap, 0, n_train)))
        if not use_gate:  # ablated: every fit is flown, nothing held out
            return _Published(model, version, None, domain, self.mpc.prepare(model),
                              candidate=model)
        hold = _slice(snap, n_train, n)
        e_learned = gate_error(model, hold)
        e_nominal = gate_error(self.nominal, hold)
        newest = slice(max(0, len(hold) - GAIN_POINTS), len(hold))
        dev = input_gain_deviation(model, self.nominal, hold.s[newest], hold.u[newest])
        gains = input_gain_ratios(model, self.nominal, hold.s[newest], hold.u[newest])
        passed = (e_learned < cfg.gate.margin * e_nominal
                  and dev <= cfg.gate.max_input_gain_deviation
                  and gains_within(gains, self._gain_bounds))
        self._gate_passes = self._gate_passes + 1 if passed else 0
        use = passed and (once or self._gate_passes >= cfg.gate.passes_to_fly)
        gate = GateReport(version, e_learned, e_nominal, len(hold), bool(use), dev,
                          tuple(float(g) for g in gains), self._gate_passes)
        _LOG.debug("gate v%d: learned %.4g vs nominal %.4g -> %s", version, e_learned,
                   e_nominal, "learned" if use else "nominal")
        if self.gate_observer is not None:
            self.gate_observer(self._t_now, snap, model, gate)
        # the terminal DARE and sparsity probe of a new model, here (the learner's thread) and
        # not on the control tick; the step adopts it
        prepared = self.mpc.prepare(model) if use else None
        return _Published(model if use else None, version, gate, domain, prepared,
                          candidate=model)

    def _guarded_fit(self, snap: PoolSnapshot, once: bool = False) -> _Published | None:
        try:
            return self._fit_and_gate(snap, once)
        except Exception as exc:  # the control loop keeps flying on the last published model
            _LOG.exception("learner fit failed")
            self.training_error = exc
            return None

    def _adopt_due_fit(self) -> None:
        """Publish what the fit runner finished (worker mode).

        ``adopt_after_ticks`` = k > 0: the fit handed over at tick n is published at tick
        n + k exactly, waiting for it if it is still running (virtual time only: module
        docstring); 0: whatever fit finished since the last tick.
        """
        runner = self._runner
        if runner is None:
            return
        if self.config.adopt_after_ticks > 0:
            if self._adopt_at is None or self._ticks < self._adopt_at:
                return
            self._adopt_at = None
            _, pub = runner.collect(wait=True)
        else:
            _, pub = runner.collect(wait=False)
        if pub is not None:
            self._published = pub

    def _maybe_train(self) -> None:
        cfg = self.config
        if (
            self.learner is None
            or cfg.train_every_ticks == 0
            or self._ticks % cfg.train_every_ticks != 0
            or len(self.pool) < cfg.min_train_samples
        ):
            return
        snap = self.pool.snapshot()
        if self._runner is None:
            pub = self._guarded_fit(snap)
            if pub is not None:
                self._published = pub
        else:
            self._runner.submit(snap, self._guarded_fit)  # the newest snapshot wins
            if cfg.adopt_after_ticks > 0:
                self._adopt_at = self._ticks + cfg.adopt_after_ticks

    # -- control -----------------------------------------------------------------------------
    @property
    def model_in_use(self) -> tuple[ModelSource, int, DiscreteModel]:
        """Return (source, version, model) the next step will plan with."""
        pub = self._published
        if pub.model is not None:
            return ModelSource.LEARNED, pub.version, pub.model
        return ModelSource.NOMINAL, 0, self.nominal

    def _watch(
        self, pred: FloatArray, nom: FloatArray, x: FloatArray, model: DiscreteModel | None
    ) -> None:
        """In-flight gate: revoke the learned model when it predicts worse than the nominal.

        Each tick the newest transition, which no published model has trained on, is predicted
        by the learned model in use (``pred``) and by the nominal one (``nom``) from its start;
        the scaled squared errors are averaged over the ticks since that model was published
        (exponentially, window ≈ 1/α). After ``_WATCH_MIN_TICKS`` ticks, a learned mean above
        the nominal's / margin sends the MPC back to the nominal model until the next fit
        passes the gate.
        """
        if model is not self._watch_model:
            self._watch_model = model
            self._watch_err[:] = 0.0
            self._watch_n = 0
        errs = np.stack([pred - x, nom - x])
        errs[:, _ANGLES] = (errs[:, _ANGLES] + math.pi) % (2.0 * math.pi) - math.pi
        e2 = np.sum((errs / _WATCH_SCALE) ** 2, axis=1)
        self._watch_n += 1
        a = max(_WATCH_ALPHA, 1.0 / self._watch_n)
        self._watch_err = (1.0 - a) * self._watch_err + a * e2
        pub = self._published
        if (
            self._watch_n >= _WATCH_MIN_TICKS
            and pub.model is model
            and self._watch_err[0] > self._watch_err[1] / self.config.gate.margin
        ):
            self.revocations += 1
            _LOG.info(
                "learned model v%d revoked in flight (one-step error %.3g vs nominal %.3g)",
                pub.version, self._watch_err[0], self._watch_err[1],
            )
            self._published = replace(pub, model=None)
            self._watch_revoked = True

    def _store(
        self, s_prev: FloatArray, u_last: FloatArray, x: FloatArray, pred: FloatArray | None
    ) -> None:
        """Add a transition to the pool unless the transient filter holds it back."""
        if np.array_equal(s_prev, x):
            # A real vehicle's estimate never repeats bit for bit over a control period (there is
            # always noise, and gravity): a frozen estimator, not dynamics. Never learn from it.
            self.frozen_rejected += 1
            return
        tf = self.config.transient_filter
        if (not tf.enabled or "transient_filter" in self.config.ablate or pred is None
                or self.learner is None):
            self.pool.add(s_prev, u_last, x)
            return
        err = pred - x
        err[_ANGLES] = (err[_ANGLES] + math.pi) % (2.0 * math.pi) - math.pi
        e2 = float(np.sum((err / _WATCH_SCALE) ** 2))
        decision = self.transient_filter.offer(
            self._t_now, (s_prev, u_last, x), e2, velocity_residual(pred, x))
        if decision.clear_pool:
            self.pool.forget()
        for tr in decision.store:
            self.pool.add(*tr)

    def _delay_fraction(self, input_delay_s: float) -> float:
        d = float(input_delay_s)
        if not math.isfinite(d) or d < 0.0:
            raise InputError(f"input_delay_s must be finite and >= 0, got {input_delay_s!r}")
        if "delay_compensation" in self.config.ablate:
            return 0.0
        return min(d / self.dt_s, MAX_DELAY_FRACTION)

    def touches_ground(self, s_prev: FloatArray, x: FloatArray, flagged: bool) -> bool:
        """Return True if a transition from s_prev to x touches the ground (the pool guard).

        ``flagged``: the caller reported ground contact for one of its samples. Else a state
        lower than ``pool_ground_height_m`` above the NED origin counts (NED down z > −h).
        Always False with ``pool_ground_guard`` off (the paper's Alg. 3 stores everything).
        """
        cfg = self.config
        if not cfg.pool_ground_guard:
            return False
        z_max = -cfg.pool_ground_height_m
        return flagged or bool(s_prev[2] > z_max or x[2] > z_max)

    def _learn_transition(
        self, s_prev: FloatArray, u_last: FloatArray, x: FloatArray, model: DiscreteModel | None,
        contact: bool = False,
    ) -> float:
        """Check a transition against the model that planned it, then store it (Alg. 3 7–12).

        Returns the position error [m] of that model's one-step prediction (NaN if none). The
        predictions come from the preparation when it foresaw this transition's start, input
        and models exactly (``_foresee_transition``), else they are evaluated here. A
        transition that touches the ground (``touches_ground``; ``contact``: the caller's flag)
        is counted by the pool and neither stored nor shown to the watchdog or the transient
        filter: the ground is not dynamics.
        """
        cache, self._pred_cache = self._pred_cache, None
        judge = self._judge(model)
        if (cache is not None and cache[2] is model and cache[3] is self.nominal
                and cache[6] is judge
                and np.array_equal(cache[0], s_prev) and np.array_equal(cache[1], u_last)):
            pred, nom, jud = cache[4], cache[5], cache[7]
        else:
            try:
                pred, nom, jud = self._transition_predictions(s_prev, u_last, model, judge)
            except Exception:  # a broken model must not take the step down with it
                _LOG.exception("one-step prediction failed; no error recorded this tick")
                self.prediction_failures += 1
                pred = nom = jud = None
        pred_err = math.nan
        if pred is not None:
            pred_err = float(np.linalg.norm(pred[POS] - x[POS]))
        if self.touches_ground(s_prev, x, contact):
            self.pool.add(s_prev, u_last, x, ground_contact=True)
            return pred_err
        if pred is not None and nom is not None:
            self._watch(pred, nom, x, model)
        self._store(s_prev, u_last, x, jud)
        return pred_err

    def _judge(self, model: DiscreteModel | None) -> DiscreteModel | None:
        """Return the model the transient filter judges a transition by.

        The learner's newest fit when there is one (what the pool teaches it: a transition it
        predicts is no transient, whichever model planned; judged by the nominal model after a
        hand-back, every transition of a vehicle that changed long ago would look new), else
        the model that planned.
        """
        cand = self._published.candidate
        return cand if cand is not None else model

    def _transition_predictions(
        self, s: FloatArray, u: FloatArray, model: DiscreteModel | None,
        judge: DiscreteModel | None,
    ) -> tuple[FloatArray | None, FloatArray | None, FloatArray | None]:
        """Return the predictions (12,) of a transition's end from (s, u).

        By the model that planned it (None without one), for the watchdog by the nominal
        model (None unless that model is a learned one under the gate), and for the transient
        filter by ``judge`` (``_judge``). Raises what a model raises.
        """
        if model is None:
            return None, None, None
        pred = np.asarray(model.predict(s[None], u[None]), dtype=float).reshape(NX)
        nom = None
        if (model is not self.nominal and self.config.model_selection is ModelSelection.GATE
                and "watchdog" not in self.config.ablate):
            nom = np.asarray(self.nominal.predict(s[None], u[None]), dtype=float).reshape(NX)
        if judge is None or judge is model:
            jud = pred
        elif judge is self.nominal and nom is not None:
            jud = nom
        else:
            jud = np.asarray(judge.predict(s[None], u[None]), dtype=float).reshape(NX)
        return pred, nom, jud

    def _foresee_transition(self) -> None:
        """Evaluate the predictions the next step's transition will need, ahead (preparation).

        The transition the next sample completes starts from a state and an input already
        known: (S_k, U_k) without delay (U_k as returned: if the owner sends another, the step
        evaluates again), else the interpolated state at which U_{k-1} took effect. The step
        uses the result only if start, input and models are exactly these.
        """
        self._pred_cache = None
        prev, prev2 = self._prev, self._prev2
        if prev is None:
            return
        if self._prev_alpha == 0.0 and (prev2 is None or prev2[2] == 0.0):
            s, u, model = prev[0], prev[1], self._prev_model
        elif prev2 is not None:
            s, u, model = interpolate_state(prev2[0], prev[0], prev2[2]), prev2[1], prev2[3]
        else:
            return
        judge = self._judge(model)
        try:
            pred, nom, jud = self._transition_predictions(s, u, model, judge)
        except Exception:  # the step evaluates it again, and counts the failure
            return
        self._pred_cache = (s, u, model, self.nominal, pred, nom, judge, jud)

    def warm_start(self, snapshot: PoolSnapshot) -> GateReport | None:
        """Seed the experience pool with earlier experience and fit on it at once.

        ``snapshot``: transitions of an earlier flight of this vehicle (e.g. the pool of a
        ``replay --mode fit`` checkpoint), oldest first. The learner is fitted on all of it
        (a whole flight covers more states than 𝒩 ticks), gated like any other fit, so a
        checkpoint that does not predict this vehicle better than the nominal model is not
        used; the pool then keeps its newest 𝒩 transitions. Returns the gate's report (None:
        no learner, too little data, or the fit failed).
        """
        pub = self._guarded_fit(snapshot, once=True) if self.learner is not None else None
        for s, u, s_next in zip(snapshot.s, snapshot.u, snapshot.s_next, strict=True):
            self.pool.add(s, u, s_next)
        if pub is None:
            return None
        self._published = pub
        return pub.gate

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
        self._prev = None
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
        return replace(cs, gate=self._published.gate)  # a fit in the preparation: its gate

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
        u_prev: FloatArray | None = None
        if applied_delay_s is not None and self._prev is not None:
            self._prev_alpha = self._delay_fraction(applied_delay_s)
        prev, prev2 = self._prev, self._prev2
        self._prev2 = None
        c1, c2 = self._contact_prev
        self._contact_prev = (contact, c1)
        pred_err = math.nan
        if prev is not None:
            s_prev, u_last, t_prev = prev
            if u_applied is not None:
                ua = np.asarray(u_applied, dtype=float).reshape(-1)
                if ua.shape == (NU,) and np.all(np.isfinite(ua)):
                    u_last = ua.copy()
            gap = t_s - t_prev
            if abs(gap - self.dt_s) <= _TICK_TOLERANCE * self.dt_s:
                u_prev = u_last
                # the tick before, for the delayed transition: (S, U applied, alpha, model)
                self._prev2 = (s_prev, u_last, self._prev_alpha, self._prev_model)
                touched = contact or c1
                if self._prev_alpha == 0.0 and (prev2 is None or prev2[2] == 0.0):
                    # inputs act at the sample instants: (S_{k-1}, U_{k-1}) -> S_k
                    tr = (s_prev, u_last, x, self._prev_model)
                elif prev2 is not None:
                    # inputs act alpha periods after each sample: the transition between the
                    # (interpolated) states at the instants U_{k-2} and U_{k-1} took effect
                    s_a = interpolate_state(prev2[0], s_prev, prev2[2])
                    s_b = interpolate_state(s_prev, x, self._prev_alpha)
                    tr = (s_a, prev2[1], s_b, prev2[3])
                    touched = touched or c2
                else:
                    tr = None
                if tr is not None:
                    pred_err = self._learn_transition(*tr, touched)
            else:
                self.skipped_transitions += 1
                _LOG.debug("tick gap %.4f s (dt %.4f s): transition not stored", gap, self.dt_s)
        nxt, self._next = self._next, None
        if nxt is None:
            nxt = self._select(x, t_s, for_next_tick=False)
        source, version, model, pub = nxt.source, nxt.version, nxt.model, nxt.published
        out_of_domain = nxt.out_of_domain
        if source is ModelSource.LEARNED and self._published.model is None:
            # revoked by the watchdog just now (or a fit since the preparation failed the gate)
            pub = self._published
            source, version, model = ModelSource.NOMINAL, 0, self.nominal
        if source is ModelSource.LEARNED and not in_domain(pub.domain, x):
            out_of_domain = True
            source, version, model = ModelSource.NOMINAL, 0, self.nominal
        if out_of_domain:
            self.out_of_domain_ticks += 1
        self._left_domain = out_of_domain
        self._last_source = source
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
            u0 = self._banded(x0, targets, u_prev, res, t_s)
        else:
            self._shadow_warm = False
        self._prev = (x, u0.copy(), t_s)
        self._prev_model = model
        self._prev_alpha = alpha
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

    def _banded(self, x0: FloatArray, targets: FloatArray, u_prev: FloatArray | None,
                res: MPCResult, t_s: float) -> FloatArray:
        """Return the learned plan's u_0 clipped into the prior band (``prior_band``).

        The band's centre is the shadow nominal MPC's input for this tick, planned in the last
        preparation from the predicted state (:meth:`_plan_shadow`); without one (no
        preparation ran) the shadow solves here, from the measured state. Without a solved
        shadow plan the learned input is sent as planned.
        """
        if self.shadow_mpc is None or res.status is not MPCStatus.SOLVED:
            return res.u0
        planned, self._shadow_u = self._shadow_u, None
        if planned is not None and abs(planned[0] - t_s) <= _TICK_TOLERANCE * self.dt_s:
            u_nom: FloatArray | None = planned[1]
        else:
            u_nom = self._solve_shadow(x0, targets, u_prev)
        if u_nom is None:
            return res.u0
        u, _ = self.prior_band.apply(res.u0, u_nom)
        if self.prior_band.should_revoke():
            self._band_revoked = True
        return u

    def _solve_shadow(self, x0: FloatArray, targets: FloatArray,
                      u_prev: FloatArray | None) -> FloatArray | None:
        """Solve the shadow nominal MPC; return its u_0 (4,), or None if it did not solve."""
        shadow = self.shadow_mpc
        assert shadow is not None
        if not self._shadow_warm:
            shadow.reset()  # its stored plan is from before the nominal model last flew
        nom = shadow.solve(x0, targets, self.nominal, u_prev)
        self._shadow_warm = nom.status is MPCStatus.SOLVED
        return nom.u0.copy() if self._shadow_warm else None

    def _horizon_targets(self, t_s: float, delay_s: float) -> FloatArray:
        """Return S^d (N, 12) for x_1..x_N at ``t_s`` [s], the inputs acting ``delay_s`` late."""
        n = self.config.mpc.horizon
        return np.asarray(
            self.reference.target_states(t_s + delay_s + self.dt_s * np.arange(1, n + 1)),
            dtype=float)

    def _plan_shadow(self, x_pred: FloatArray | None, nxt: _NextTick) -> None:
        """Preparation phase: plan the next tick's band centre with the nominal model.

        From the state the learned plan predicts for the next sample, against the next tick's
        targets (shifted by this tick's input delay), with the input just sent as u_prev.
        """
        self._shadow_u = None
        if (self.shadow_mpc is None or nxt.source is not ModelSource.LEARNED
                or x_pred is None or self._prev is None):
            return
        _, u_sent, t_prev = self._prev
        t_next = t_prev + self.dt_s
        try:
            targets = self._horizon_targets(t_next, self._prev_alpha * self.dt_s)
        except Exception:  # the reference is the caller's: the feedback plans the shadow
            _LOG.exception("prior band: reference unavailable in the preparation")
            return
        u_nom = self._solve_shadow(np.asarray(x_pred, dtype=float), targets, u_sent)
        if u_nom is not None:
            self._shadow_u = (t_next, u_nom)

    def _delay_prediction(
        self, x: FloatArray, u_held: FloatArray, model: DiscreteModel, nxt: _NextTick,
        t_s: float,
    ) -> FloatArray | None:
        """Return the one-step prediction F(S_k, U held) (12,) for the delay compensation.

        From the preparation's linearisation about the predicted sample when it was made for
        this model and tick and S_k lies within ``RTI_TOLERANCE`` of that prediction (first
        order: f + A (S_k − x̂) + B (U − û)), else evaluated.
        """
        lin = nxt.delay
        if (lin is not None and nxt.model is model
                and abs(t_s - nxt.t_expected_s) <= _TICK_TOLERANCE * self.dt_s):
            x_hat, u_hat, f, a, b = lin
            dx = state_deviation(x, x_hat)
            if within_rti_tolerance(dx):
                return np.asarray(f + a @ dx + b @ (u_held - u_hat))
        try:
            return np.asarray(model.predict(x[None], u_held[None]), dtype=float).reshape(NX)
        except Exception:
            _LOG.exception("delay compensation: prediction failed; planning from S_k")
            self.prediction_failures += 1
            return None

    def _select(
        self, x_expected: FloatArray | None, t_s: float, for_next_tick: bool
    ) -> _NextTick:
        """Adopt the newest publication and return the model the next tick plans with.

        ``x_expected``: the state the tick is expected to start from, for the trust region
        (the feedback checks the measured state again); None: not checked here. ``t_s`` [s]:
        the tick's time (the supervisor's hold-off). ``for_next_tick``: chosen in the
        preparation, with the delay compensation linearised for the next sample (else for the
        tick at hand, nothing prepared).
        """
        pub = self._published
        if pub.prepared is not None and pub.prepared is not self._adopted:
            self.mpc.adopt(pub.prepared)
            self._adopted = pub.prepared
        outside = False
        held = (self.config.model_selection is ModelSelection.GATE
                and "watchdog" not in self.config.ablate
                and not self.supervisor.allows_learned(t_s))
        if pub.model is not None and not held and (
                x_expected is None or in_domain(pub.domain, x_expected)):
            source, version, model = ModelSource.LEARNED, pub.version, pub.model
        else:
            # outside the data the learned model was fitted on, or held off by the
            # supervisor: plan with the physics prior
            outside = pub.model is not None and not held
            source, version, model = ModelSource.NOMINAL, 0, self.nominal
        prev = self._prev if for_next_tick else None
        if prev is None:
            return _NextTick(source, version, model, pub, outside, math.nan, None)
        return _NextTick(source, version, model, pub, outside, prev[2] + self.dt_s,
                         self._delay_linearisation(model, prev[1]))

    def _delay_linearisation(
        self, model: DiscreteModel, u_hat: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray] | None:
        """Linearise the one-step prediction about the predicted next sample (``_NextTick``).

        The next sample falls (1 − alpha) of the way along the last plan's first step; ``u_hat``
        is the input returned for it. None without a delay, a plan, or a finite linearisation.
        """
        plan = self.mpc.last_plan()
        if self._prev_alpha == 0.0 or plan is None:
            return None
        x_hat = interpolate_state(plan[0], plan[1], 1.0 - self._prev_alpha)
        try:
            f, a, b = (np.asarray(v, dtype=float)
                       for v in model.linearize(x_hat[None], u_hat[None]))
        except Exception:
            _LOG.exception("preparation: delay linearisation failed")
            return None
        if not all(bool(np.isfinite(v).all()) for v in (f, a, b)):
            return None
        return x_hat, u_hat.copy(), f.reshape(NX), a.reshape(NX, NX), b.reshape(NX, NU)

    def _supervise(self) -> None:
        """Judge the tick just flown (preparation phase): the closed-loop supervisor.

        Its tracking error ‖p − p^d(t)‖ goes to ``ModelSupervisor.observe``; a learned model it
        finds tracking worse than the nominal one did is handed back (and held off), as is the
        learned model after a trust-region exit (dwell). Not while the transient filter holds
        outliers (a push is not the model's fault). Gate selection with a learner only.
        """
        prev = self._prev
        if (prev is None or self.learner is None or "watchdog" in self.config.ablate
                or self.config.model_selection is not ModelSelection.GATE):
            return
        x, _, t_s = prev
        if self._left_domain or self._watch_revoked:
            self.supervisor.dwell(t_s)
            self._watch_revoked = False
        if self._band_revoked:  # clipped on most ticks: it wants what the prior would not do
            self._band_revoked = False
            self.supervisor.hold(t_s, "its inputs were clipped into the prior band on most "
                                      "ticks")
            if self._published.model is not None:
                self._published = replace(self._published, model=None)
            return
        if self.transient_filter.quarantined:
            return  # a push or a change under way: the tracking error is not the model's
        try:
            ref = np.asarray(self.reference.target_states(np.array([t_s])), dtype=float)
        except Exception:  # the reference is the caller's: no judgement this tick
            _LOG.exception("supervisor: reference unavailable")
            return
        err = float(np.linalg.norm(x[POS] - ref[0, POS]))
        learned = self._last_source is ModelSource.LEARNED
        if self.supervisor.observe(t_s, learned, err):
            pub = self._published
            if pub.model is not None:
                self._published = replace(pub, model=None)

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
        self._adopt_due_fit()
        self._maybe_train()  # Alg. 3 step 13
        self._foresee_transition()
        x_pred = self.mpc.predicted_state()
        t_next = self._prev[2] + self.dt_s if self._prev is not None else math.nan
        nxt = self._select(x_pred, t_next, for_next_tick=True)
        self._next = nxt
        if x_pred is not None:
            self.mpc.prepare_next(x_pred, nxt.model)
        self._plan_shadow(x_pred, nxt)


def nominal_parallel_mpc(
    interface: Interface | str, reference: Reference, config: PMPCConfig | None = None
) -> ParallelMPC:
    """Return a ParallelMPC on the default nominal model of an interface with no learner."""
    iface = Interface(interface)
    cfg = config if config is not None else PMPCConfig(mpc=MPCConfig(interface=iface))
    return ParallelMPC(cfg, nominal_model(iface), None, reference)
