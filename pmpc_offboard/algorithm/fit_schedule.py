"""When the learner fits (Alg. 3 step 13), in line or by a fit runner, and the gate on each fit.

Every ``train_every_ticks`` ticks the pool's snapshot is fitted, either

- ``mode='sync'``: in the calling thread with a fixed ``train_budget`` (bit-for-bit
  reproducible: what the in-process experiments use), or
- ``mode='worker'``: by the :class:`~pmpc_offboard.algorithm.fit_runner.FitRunner` the caller
  passes; with ``adopt_after_ticks`` = k > 0 the fit of the snapshot handed over at tick n is
  adopted at tick n + k exactly (virtual time: ``ParallelMPC``'s module docstring).

The gate (docs/design.md): a fit flies only if its one-step error on held-out transitions (the
newest ``holdout_fraction`` of the snapshot, never trained on in that fit) is below ``margin``
times the nominal model's on the same transitions, and it passed ``passes_to_fly`` fits in a
row. It is re-evaluated after every fit, so it stays in force in flight: a learned model that
becomes worse than the nominal one is dropped. The gate error is Σ_i MSE_i / var_i over the 12
state components: the mean squared one-step error of component i (angles wrapped) divided by
the variance of that component's change over the held-out transitions (floored by
``gate._GATE_STD_FLOOR``²), so position, velocity, angle and rate errors count alike.

Two further tests guard the MPC against a model that predicts well but has input gains far from
the physics prior: the MPC acts through ∂F/∂U, which one-step errors on held-out data of narrow
excitation barely check. The relative deviation of the whole input Jacobian is bounded
(``max_input_gain_deviation``), and so is each input's gain along the nominal model's direction
(``input_gain_bounds``, :func:`~pmpc_offboard.algorithm.gate.input_gain_ratios`): a learned
model that believes an input acts at half its strength makes the MPC command twice the input,
which saturates the autopilot, whose weaker response the learner then fits as a still lower
gain (measured on the 2 m/s circle and figure-8: learned gains 0.3–0.7 x the nominal's,
one-step and 20-step prediction errors 4x below the nominal's, and the vehicle flown into the
ground; on the helix 0.8–1.2).

A fit's result is a :class:`~pmpc_offboard.algorithm.model_handover.Publication`.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Protocol

from pmpc_offboard.algorithm.experience_pool import PoolSnapshot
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
from pmpc_offboard.algorithm.ltv_mpc import LinearTimeVaryingMPC
from pmpc_offboard.algorithm.model_handover import Publication
from pmpc_offboard.algorithm.pmpc_config import ModelSelection, PMPCConfig
from pmpc_offboard.algorithm.quadrotor import DiscreteModel
from pmpc_offboard.algorithm.trust_region import training_domain

_LOG = logging.getLogger(__name__)

#: the fit ``FitScheduler`` runs on a snapshot: (snapshot) -> what to publish, or None
FitFn = Callable[[PoolSnapshot], Publication | None]
#: called after every gated fit, in the thread that fitted, with (vehicle time s of the fit's
#: tick, the snapshot fitted and held out, the fitted model, the gate report): for studies of
#: the gate (``tools/eval_learner_safety.py diagnose``)
GateObserver = Callable[[float, PoolSnapshot, DiscreteModel, GateReport | None], None]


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


def _slice(snap: PoolSnapshot, start: int, stop: int) -> PoolSnapshot:
    return PoolSnapshot(
        snap.s[start:stop], snap.u[start:stop], snap.s_next[start:stop], snap.first_seq + start
    )


class FitScheduler:
    """Fits the learner on pool snapshots on schedule and gates each fit (module docstring).

    ``mpc``: the MPC whose per-model data (``LinearTimeVaryingMPC.prepare``) a fit that flies
    computes where it was fitted, not on the control tick; ``fit_runner``: where worker-mode
    fits run (None: in line).
    """

    def __init__(
        self, config: PMPCConfig, learner: Learner, mpc: LinearTimeVaryingMPC,
        fit_runner: FitRunner[Publication] | None,
    ) -> None:
        self.config = config
        self.learner = learner
        self._mpc = mpc
        self._runner = fit_runner
        self._gain_bounds = (config.gate.input_gain_bounds
                             or default_input_gain_bounds(config.mpc.interface))
        #: consecutive fits that passed the gate's tests (the fitting thread's count)
        self._gate_passes = 0
        #: fits that produced a model
        self.fits = 0
        #: ``adopt_after_ticks`` > 0: the tick at which the fit in progress is adopted
        self._adopt_at: int | None = None
        #: the last exception a fit raised (the MPC keeps flying on the last published model)
        self.training_error: BaseException | None = None
        #: called with every fit's report (``FitReport``) in the thread that fitted it
        self.fit_observer: Callable[[object], None] | None = None
        #: called after every gated fit (``GateObserver``; None: nothing)
        self.gate_observer: GateObserver | None = None

    def close(self, timeout_s: float | None = 30.0) -> None:
        """Stop the fit runner (no-op in sync mode)."""
        if self._runner is not None:
            self._runner.close(timeout_s)

    def fit_and_gate(
        self, snap: PoolSnapshot, nominal: DiscreteModel, t_s: float, once: bool = False
    ) -> Publication | None:
        """Fit on all but the newest held-out transitions, gate, and return what to publish.

        ``nominal``: the prior the gate compares with; ``t_s`` [s]: the vehicle time of the
        fit's tick (for ``gate_observer``); ``once``: judged on its own, without the
        ``passes_to_fly`` hysteresis (a warm start: a whole flight's data, fitted once).
        """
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
            return Publication(model, version, None, candidate=model)
        if cfg.model_selection is ModelSelection.NOMINAL:
            return Publication(None, version, None, candidate=model)
        domain = (None if "trust_region" in cfg.ablate
                  else training_domain(_slice(snap, 0, n_train)))
        if not use_gate:  # ablated: every fit is flown, nothing held out
            return Publication(model, version, None, domain, self._mpc.prepare(model),
                               candidate=model)
        hold = _slice(snap, n_train, n)
        e_learned = gate_error(model, hold)
        e_nominal = gate_error(nominal, hold)
        newest = slice(max(0, len(hold) - GAIN_POINTS), len(hold))
        dev = input_gain_deviation(model, nominal, hold.s[newest], hold.u[newest])
        gains = input_gain_ratios(model, nominal, hold.s[newest], hold.u[newest])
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
            self.gate_observer(t_s, snap, model, gate)
        # the terminal DARE and sparsity probe of a new model, here (the learner's thread) and
        # not on the control tick; the step adopts it
        prepared = self._mpc.prepare(model) if use else None
        return Publication(model if use else None, version, gate, domain, prepared,
                           candidate=model)

    def guarded_fit(
        self, snap: PoolSnapshot, nominal: DiscreteModel, t_s: float, once: bool = False
    ) -> Publication | None:
        """Return :meth:`fit_and_gate`, or None if the fit raised (kept in ``training_error``)."""
        try:
            return self.fit_and_gate(snap, nominal, t_s, once)
        except Exception as exc:  # the control loop keeps flying on the last published model
            _LOG.exception("learner fit failed")
            self.training_error = exc
            return None

    def adopt_due(self, tick: int) -> Publication | None:
        """Return what the fit runner finished by tick number ``tick`` (worker mode), or None.

        ``adopt_after_ticks`` = k > 0: the fit handed over at tick n is returned at tick
        n + k exactly, waiting for it if it is still running; 0: whatever fit finished since
        the last tick.
        """
        runner = self._runner
        if runner is None:
            return None
        if self.config.adopt_after_ticks > 0:
            if self._adopt_at is None or tick < self._adopt_at:
                return None
            self._adopt_at = None
            _, pub = runner.collect(wait=True)
        else:
            _, pub = runner.collect(wait=False)
        return pub

    def train(self, tick: int, pool_size: int, snapshot: Callable[[], PoolSnapshot],
              fit: FitFn) -> Publication | None:
        """Fit if tick number ``tick`` is due (Alg. 3 step 13); return what to publish now.

        ``fit``: the fit to run on the snapshot (:meth:`guarded_fit` with the caller's prior
        and time, evaluated when it runs). In line it runs here and its result is returned; a
        runner gets the snapshot (the newest wins) and its result comes from :meth:`adopt_due`.
        """
        cfg = self.config
        if (
            cfg.train_every_ticks == 0
            or tick % cfg.train_every_ticks != 0
            or pool_size < cfg.min_train_samples
        ):
            return None
        snap = snapshot()
        if self._runner is None:
            return fit(snap)
        self._runner.submit(snap, fit)
        if cfg.adopt_after_ticks > 0:
            self._adopt_at = tick + cfg.adopt_after_ticks
        return None
