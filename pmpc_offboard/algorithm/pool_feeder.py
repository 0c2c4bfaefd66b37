"""Feeds the experience pool (Alg. 3 steps 7–12): one-step checks, ground guard, transients.

Each transition (S_{k−1}, U_{k−1}, S_k) is first predicted from its start by the model that
planned it (the one-step error ``ControlStep`` reports), by the nominal model (for the in-flight
watchdog) and by the model the transient filter judges with. Then:

- a transition that touches the ground (``pool_ground_guard``) is counted by the pool and
  stored nowhere: the ground is not dynamics;
- a transition whose state did not change at all (a frozen estimator) is refused;
- the *transient filter* (``transient_filter``) holds back transitions whose one-step error
  jumps far above the recent level; if the jump is over soon (a push, a gust) they never reach
  the pool, if it lasts the dynamics changed: they are admitted and the older transitions
  forgotten, so the next fits learn the vehicle as it now is.

The predictions can be made ahead, in the preparation phase (:meth:`PoolFeeder.foresee`), and
are used only if the transition's start, input and models are exactly the ones foreseen.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Final

import numpy as np
from numpy.typing import NDArray

from pmpc_offboard.algorithm.experience_pool import ExperiencePool
from pmpc_offboard.algorithm.layout import ANGLE_INDICES, NU, NX, POS
from pmpc_offboard.algorithm.model_handover import WATCH_SCALE
from pmpc_offboard.algorithm.pmpc_config import ModelSelection, PMPCConfig
from pmpc_offboard.algorithm.quadrotor import DiscreteModel
from pmpc_offboard.algorithm.transient_filter import TransientFilter, velocity_residual

FloatArray = NDArray[np.float64]

_LOG = logging.getLogger(__name__)
_ANGLES: Final = np.array(ANGLE_INDICES)

#: (end state predicted by the model that planned, by the nominal model, by the judge)
Predictions = tuple[FloatArray | None, FloatArray | None, FloatArray | None]


@dataclass(frozen=True)
class _Foreseen:
    """Predictions made ahead for a transition from (s, u) with these models."""

    s: FloatArray
    u: FloatArray
    model: DiscreteModel | None
    nominal: DiscreteModel
    judge: DiscreteModel | None
    predictions: Predictions


@dataclass(frozen=True)
class Learned:
    """What checking a transition found (:meth:`PoolFeeder.learn`)."""

    #: [m] position error of the planning model's one-step prediction (NaN: none)
    pred_err_m: float
    #: the planning model's and the nominal model's predictions for the watchdog (None: the
    #: transition is not to be watched: no learned model, a failed prediction, the ground)
    pred: FloatArray | None
    nom: FloatArray | None


class PoolFeeder:
    """Owns the experience pool and the transient filter; decides what the pool learns.

    ``PoolFeeder(config, dt_s, has_learner)``: without a learner (``has_learner`` False) the
    transient filter is not consulted (nothing learns from the pool).
    """

    def __init__(self, config: PMPCConfig, dt_s: float, has_learner: bool) -> None:
        self.config = config
        self._has_learner = has_learner
        self.pool = ExperiencePool(config.pool_capacity, NX, NU)
        #: keeps transients out of the pool (``transient_filter``)
        self.transient_filter = TransientFilter(config.transient_filter, dt_s)
        #: transitions refused because the state did not change at all (a frozen estimator)
        self.frozen_rejected = 0
        #: one-step predictions that raised (the step went on without the error figure)
        self.prediction_failures = 0
        self._foreseen: _Foreseen | None = None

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

    def predictions(
        self, s: FloatArray, u: FloatArray, model: DiscreteModel | None, nominal: DiscreteModel,
        judge: DiscreteModel | None,
    ) -> Predictions:
        """Return the predictions (12,) of a transition's end from (s, u).

        By the model that planned it (None without one), for the watchdog by the nominal
        model (None unless that model is a learned one under the gate), and for the transient
        filter by ``judge`` (``Handover.judge``). Raises what a model raises.
        """
        if model is None:
            return None, None, None
        pred = np.asarray(model.predict(s[None], u[None]), dtype=float).reshape(NX)
        nom = None
        if (model is not nominal and self.config.model_selection is ModelSelection.GATE
                and "watchdog" not in self.config.ablate):
            nom = np.asarray(nominal.predict(s[None], u[None]), dtype=float).reshape(NX)
        if judge is None or judge is model:
            jud = pred
        elif judge is nominal and nom is not None:
            jud = nom
        else:
            jud = np.asarray(judge.predict(s[None], u[None]), dtype=float).reshape(NX)
        return pred, nom, jud

    def forget_foreseen(self) -> None:
        """Drop predictions made ahead (the next transition is not the one foreseen)."""
        self._foreseen = None

    def foresee(
        self, s: FloatArray, u: FloatArray, model: DiscreteModel | None, nominal: DiscreteModel,
        judge: DiscreteModel | None,
    ) -> None:
        """Make the predictions of the next transition, from (s, u), ahead (preparation)."""
        self._foreseen = None
        try:
            pred = self.predictions(s, u, model, nominal, judge)
        except Exception:  # the step evaluates it again, and counts the failure
            return
        self._foreseen = _Foreseen(s, u, model, nominal, judge, pred)

    def learn(
        self, s_prev: FloatArray, u_last: FloatArray, x: FloatArray, model: DiscreteModel | None,
        nominal: DiscreteModel, judge: DiscreteModel | None, contact: bool, t_s: float,
    ) -> Learned:
        """Check a transition against the model that planned it, then store it (Alg. 3 7–12).

        The predictions come from :meth:`foresee` when it foresaw this transition's start,
        input and models exactly, else they are evaluated here. A transition that touches the
        ground (``touches_ground``; ``contact``: the caller's flag) is counted by the pool and
        neither stored nor shown to the transient filter (nor, by the caller, to the watchdog).
        ``t_s`` [s]: the tick's vehicle time (the transient filter's events).
        """
        seen, self._foreseen = self._foreseen, None
        if (seen is not None and seen.model is model and seen.nominal is nominal
                and seen.judge is judge
                and np.array_equal(seen.s, s_prev) and np.array_equal(seen.u, u_last)):
            pred, nom, jud = seen.predictions
        else:
            try:
                pred, nom, jud = self.predictions(s_prev, u_last, model, nominal, judge)
            except Exception:  # a broken model must not take the step down with it
                _LOG.exception("one-step prediction failed; no error recorded this tick")
                self.prediction_failures += 1
                pred = nom = jud = None
        pred_err = math.nan
        if pred is not None:
            pred_err = float(np.linalg.norm(pred[POS] - x[POS]))
        if self.touches_ground(s_prev, x, contact):
            self.pool.add(s_prev, u_last, x, ground_contact=True)
            return Learned(pred_err, None, None)
        self._store(s_prev, u_last, x, jud, t_s)
        return Learned(pred_err, pred, nom)

    def _store(
        self, s_prev: FloatArray, u_last: FloatArray, x: FloatArray, pred: FloatArray | None,
        t_s: float,
    ) -> None:
        """Add a transition to the pool unless the transient filter holds it back."""
        if np.array_equal(s_prev, x):
            # A real vehicle's estimate never repeats bit for bit over a control period (there is
            # always noise, and gravity): a frozen estimator, not dynamics. Never learn from it.
            self.frozen_rejected += 1
            return
        tf = self.config.transient_filter
        if (not tf.enabled or "transient_filter" in self.config.ablate or pred is None
                or not self._has_learner):
            self.pool.add(s_prev, u_last, x)
            return
        err = pred - x
        err[_ANGLES] = (err[_ANGLES] + math.pi) % (2.0 * math.pi) - math.pi
        e2 = float(np.sum((err / WATCH_SCALE) ** 2))
        decision = self.transient_filter.offer(
            t_s, (s_prev, u_last, x), e2, velocity_residual(pred, x))
        if decision.clear_pool:
            self.pool.forget()
        for tr in decision.store:
            self.pool.add(*tr)
