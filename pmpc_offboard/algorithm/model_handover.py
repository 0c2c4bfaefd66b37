"""Which model flies each tick: the published learned model, its watchdog and its hand-backs.

The learner's fits reach the MPC as immutable :class:`Publication` records (swapped by one
reference assignment, so a fit runner may hand them over from elsewhere). :class:`Handover`
holds the one in force and decides, tick by tick, whether the MPC plans with it or with the
nominal model (paper Alg. 3 steps 14–16 on "the last published model"):

- the *trust region*: the learned model plans only while the state lies within the widened
  range of the states it was fitted on (``out_of_domain_ticks`` counts the ticks it did not);
- the *in-flight watchdog* (:meth:`Handover.watch`): the one-step errors of the learned model
  and of the nominal model on the newest transition, which no published model has seen,
  averaged since the model was published; a learned model predicting worse is revoked
  (``revocations``) until the next fit passes the gate;
- the *closed-loop supervisor* (:class:`~pmpc_offboard.algorithm.model_supervisor.ModelSupervisor`,
  judged in :meth:`Handover.supervise`): tracking worse than the nominal model did, a
  trust-region exit, a watchdog revocation or a prior-band hand-back holds the learned model off.

Pure: no clock, no I/O; times are the caller's vehicle times.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, replace
from enum import StrEnum
from typing import Final

import numpy as np
from numpy.typing import NDArray

from pmpc_offboard.algorithm.delay_compensation import DelayLinearisation
from pmpc_offboard.algorithm.gate import GateReport
from pmpc_offboard.algorithm.layout import ANGLE_INDICES, POS
from pmpc_offboard.algorithm.ltv_mpc import LinearTimeVaryingMPC
from pmpc_offboard.algorithm.model_supervisor import ModelSupervisor
from pmpc_offboard.algorithm.pmpc_config import ModelSelection, PMPCConfig
from pmpc_offboard.algorithm.quadrotor import DiscreteModel
from pmpc_offboard.algorithm.references import Reference
from pmpc_offboard.algorithm.rti import PreparedModel
from pmpc_offboard.algorithm.trust_region import in_domain

FloatArray = NDArray[np.float64]

_LOG = logging.getLogger(__name__)

_ANGLES: Final = np.array(ANGLE_INDICES)
#: One-step error scales per component (m, m/s, rad, rad/s: a 50 Hz one-step error of this size
#: counts 1), for the watchdog and the transient filter.
WATCH_SCALE: Final = np.array([1e-3] * 3 + [1e-2] * 3 + [1e-3] * 3 + [1e-2] * 3)
#: In-flight watchdog: EWMA weight, and ticks before it may revoke.
_WATCH_ALPHA: Final = 0.1
_WATCH_MIN_TICKS: Final = 5


class ModelSource(StrEnum):
    """Which model the MPC predicted with."""

    NOMINAL = "nominal"
    LEARNED = "learned"


@dataclass(frozen=True)
class Publication:
    """Immutable hand-over record: swapped atomically (one reference assignment)."""

    #: the learned model allowed to fly (None: the nominal model flies)
    model: DiscreteModel | None
    version: int
    gate: GateReport | None
    #: trust region of ``model``: (low, high) of the states it was fitted on, widened; None =
    #: no restriction (a model given from outside, e.g. a frozen one)
    domain: tuple[FloatArray, FloatArray] | None = None
    #: the MPC's per-model data for ``model``, computed by the learner (None: on first use)
    prepared: PreparedModel | None = None
    #: the fitted model whether or not the gate let it fly (None: no fit): the transient
    #: filter judges transitions by the learner's newest prediction, whichever model planned
    candidate: DiscreteModel | None = None


@dataclass(frozen=True)
class NextTick:
    """What the preparation phase chose and linearised for the next tick."""

    source: ModelSource
    version: int
    model: DiscreteModel
    #: the publication the model came from (its gate report, domain, prepared data)
    published: Publication
    #: the nominal model was chosen because the predicted state left the learned one's domain
    out_of_domain: bool
    #: [s] vehicle time the next sample is expected at (the delay linearisation's validity)
    t_expected_s: float
    #: delay compensation linearised about the predicted sample (None without a delay)
    delay: DelayLinearisation | None


class Handover:
    """The publication in force and the decisions that let a learned model fly or hand it back.

    ``Handover(config, initial)``: ``initial`` is the publication to start from (a model given
    from outside, or none).
    """

    def __init__(self, config: PMPCConfig, initial: Publication) -> None:
        self.config = config
        self.published = initial
        #: the last publication's prepared data installed in the MPC
        self._adopted: PreparedModel | None = None
        #: in-flight watchdog: running mean squared scaled one-step errors (learned, nominal)
        self._watch_err = np.zeros(2)
        self._watch_n = 0
        self._watch_model: DiscreteModel | None = None
        self._watch_revoked = False
        #: learned models the watchdog revoked
        self.revocations = 0
        #: closed-loop supervisor (gate selection only): judged in the preparation phase
        self.supervisor = ModelSupervisor(config.supervisor)
        #: the source that flew the last tick, and whether its state left the trust region
        self._last_source = ModelSource.NOMINAL
        self._left_domain = False
        #: ticks planned with the nominal model because the state left the learned model's domain
        self.out_of_domain_ticks = 0

    def revoke(self) -> None:
        """Send the MPC back to the nominal model until the next publication."""
        if self.published.model is not None:
            self.published = replace(self.published, model=None)

    def model_in_use(self, nominal: DiscreteModel) -> tuple[ModelSource, int, DiscreteModel]:
        """Return (source, version, model) the next step will plan with."""
        pub = self.published
        if pub.model is not None:
            return ModelSource.LEARNED, pub.version, pub.model
        return ModelSource.NOMINAL, 0, nominal

    def judge(self, model: DiscreteModel | None) -> DiscreteModel | None:
        """Return the model the transient filter judges a transition by.

        The learner's newest fit when there is one (what the pool teaches it: a transition it
        predicts is no transient, whichever model planned; judged by the nominal model after a
        hand-back, every transition of a vehicle that changed long ago would look new), else
        the model that planned.
        """
        cand = self.published.candidate
        return cand if cand is not None else model

    def choose(
        self, mpc: LinearTimeVaryingMPC, nominal: DiscreteModel, x_expected: FloatArray | None,
        t_s: float,
    ) -> tuple[ModelSource, int, DiscreteModel, Publication, bool]:
        """Adopt the newest publication into ``mpc`` and return the model a tick plans with.

        ``x_expected``: the state the tick is expected to start from, for the trust region
        (None: not checked here); ``t_s`` [s]: the tick's time (the supervisor's hold-off).
        Returns (source, version, model, publication, left the trust region).
        """
        pub = self.published
        if pub.prepared is not None and pub.prepared is not self._adopted:
            mpc.adopt(pub.prepared)
            self._adopted = pub.prepared
        held = (self.config.model_selection is ModelSelection.GATE
                and "watchdog" not in self.config.ablate
                and not self.supervisor.allows_learned(t_s))
        if pub.model is not None and not held and (
                x_expected is None or in_domain(pub.domain, x_expected)):
            return ModelSource.LEARNED, pub.version, pub.model, pub, False
        # outside the data the learned model was fitted on, or held off by the
        # supervisor: plan with the physics prior
        outside = pub.model is not None and not held
        return ModelSource.NOMINAL, 0, nominal, pub, outside

    def confirm(
        self, nxt: NextTick, x: FloatArray, nominal: DiscreteModel
    ) -> tuple[ModelSource, int, DiscreteModel, Publication]:
        """Return (source, version, model, publication) the tick at the measured x flies with.

        The preparation's choice, unless the learned model was revoked since (by the watchdog
        just now, or a fit that failed the gate) or x lies outside its trust region.
        """
        source, version, model, pub = nxt.source, nxt.version, nxt.model, nxt.published
        out_of_domain = nxt.out_of_domain
        if source is ModelSource.LEARNED and self.published.model is None:
            pub = self.published
            source, version, model = ModelSource.NOMINAL, 0, nominal
        if source is ModelSource.LEARNED and not in_domain(pub.domain, x):
            out_of_domain = True
            source, version, model = ModelSource.NOMINAL, 0, nominal
        if out_of_domain:
            self.out_of_domain_ticks += 1
        self._left_domain = out_of_domain
        self._last_source = source
        return source, version, model, pub

    def watch(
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
        e2 = np.sum((errs / WATCH_SCALE) ** 2, axis=1)
        self._watch_n += 1
        a = max(_WATCH_ALPHA, 1.0 / self._watch_n)
        self._watch_err = (1.0 - a) * self._watch_err + a * e2
        pub = self.published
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
            self.published = replace(pub, model=None)
            self._watch_revoked = True

    def supervise(
        self, x: FloatArray, t_s: float, reference: Reference, band_revoked: bool,
        quarantined: bool,
    ) -> None:
        """Judge the tick flown at state x and time t_s [s] (preparation phase).

        Its tracking error ‖p − p^d(t)‖ goes to ``ModelSupervisor.observe``; a learned model
        found tracking worse than the nominal one did is handed back (and held off), as is the
        learned model after a trust-region exit or a watchdog revocation (dwell) and one the
        prior band clipped on most ticks (``band_revoked``). No tracking judgement while the
        transient filter holds outliers (``quarantined``: a push is not the model's fault).
        """
        if self._left_domain or self._watch_revoked:
            self.supervisor.dwell(t_s)
            self._watch_revoked = False
        if band_revoked:  # clipped on most ticks: it wants what the prior would not do
            self.supervisor.hold(t_s, "its inputs were clipped into the prior band on most "
                                      "ticks")
            self.revoke()
            return
        if quarantined:
            return  # a push or a change under way: the tracking error is not the model's
        try:
            ref = np.asarray(reference.target_states(np.array([t_s])), dtype=float)
        except Exception:  # the reference is the caller's: no judgement this tick
            _LOG.exception("supervisor: reference unavailable")
            return
        err = float(np.linalg.norm(x[POS] - ref[0, POS]))
        learned = self._last_source is ModelSource.LEARNED
        if self.supervisor.observe(t_s, learned, err):
            self.revoke()
