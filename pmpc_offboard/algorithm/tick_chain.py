"""The chain of control ticks: which transition (S, U, S') each new sample completes.

Alg. 3 steps 7–12 store (S_{k−1}, U_{k−1}, S_k). Two things make that less simple on a vehicle:

- a tick that comes more than ``TICK_TOLERANCE`` periods off its expected time (a stall, a
  hover fallback) breaks the chain: no transition spans the gap (``skipped_transitions``);
- with an input delay of alpha periods the inputs act over [t_k + d, t_k+1 + d]: the
  transition runs between the states interpolated to the instants U_{k−2} and U_{k−1} took
  effect, one tick later (``delay_compensation``).

:class:`TickChain` remembers the last two ticks (state, input applied, delay, planning model)
and the caller's ground-contact flags of their samples. Pure: times are the caller's.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pmpc_offboard.algorithm.delay_compensation import TICK_TOLERANCE, interpolate_state
from pmpc_offboard.algorithm.layout import NU
from pmpc_offboard.algorithm.quadrotor import DiscreteModel

FloatArray = NDArray[np.float64]

_LOG = logging.getLogger(__name__)


@dataclass(frozen=True)
class Transition:
    """A transition to learn: from s under u to s_next, planned by ``model``."""

    s: FloatArray
    u: FloatArray
    s_next: FloatArray
    model: DiscreteModel | None
    #: one of its samples was flagged on the ground by the caller
    contact: bool


class TickChain:
    """The last two ticks and the transition each new sample completes (module docstring)."""

    def __init__(self, dt_s: float) -> None:
        self._dt_s = dt_s
        #: the previous tick: (state, input returned, vehicle time s)
        self.prev: tuple[FloatArray, FloatArray, float] | None = None
        #: the model that planned the previous tick
        self.model: DiscreteModel | None = None
        #: input delay of the previous tick, in periods
        self.alpha = 0.0
        #: the tick before the previous one (state, applied input, delay, model), if regular
        self._prev2: tuple[FloatArray, FloatArray, float, DiscreteModel | None] | None = None
        #: the caller's ground-contact flags of the previous two samples (S_{k-1}, S_{k-2})
        self._contact_prev = (False, False)
        #: ticks whose gap to the previous one broke the chain
        self.skipped_transitions = 0

    def break_chain(self) -> None:
        """Store no transition across the gap to the next tick (a hover fallback was sent)."""
        self.prev = None

    def advance(
        self, x: FloatArray, t_s: float, u_applied: ArrayLike | None, contact: bool
    ) -> tuple[FloatArray | None, Transition | None]:
        """Take sample x at t_s [s]; return (U applied since the previous tick, the transition).

        ``u_applied``: the input the vehicle received since the previous tick when it differs
        from the one returned (None or non-finite: the returned one); ``contact``: the
        caller's ground flag of x. U is None when the chain is broken (no previous tick, or a
        gap), the transition None also while a delayed chain fills.
        """
        prev, prev2 = self.prev, self._prev2
        self._prev2 = None
        c1, c2 = self._contact_prev
        self._contact_prev = (contact, c1)
        if prev is None:
            return None, None
        s_prev, u_last, t_prev = prev
        if u_applied is not None:
            ua = np.asarray(u_applied, dtype=float).reshape(-1)
            if ua.shape == (NU,) and np.all(np.isfinite(ua)):
                u_last = ua.copy()
        gap = t_s - t_prev
        if abs(gap - self._dt_s) > TICK_TOLERANCE * self._dt_s:
            self.skipped_transitions += 1
            _LOG.debug("tick gap %.4f s (dt %.4f s): transition not stored", gap, self._dt_s)
            return None, None
        # the tick before, for the delayed transition: (S, U applied, alpha, model)
        self._prev2 = (s_prev, u_last, self.alpha, self.model)
        touched = contact or c1
        if self.alpha == 0.0 and (prev2 is None or prev2[2] == 0.0):
            # inputs act at the sample instants: (S_{k-1}, U_{k-1}) -> S_k
            return u_last, Transition(s_prev, u_last, x, self.model, touched)
        if prev2 is not None:
            # inputs act alpha periods after each sample: the transition between the
            # (interpolated) states at the instants U_{k-2} and U_{k-1} took effect
            s_a = interpolate_state(prev2[0], s_prev, prev2[2])
            s_b = interpolate_state(s_prev, x, self.alpha)
            return u_last, Transition(s_a, prev2[1], s_b, prev2[3], touched or c2)
        return u_last, None

    def record(self, x: FloatArray, u: FloatArray, t_s: float, model: DiscreteModel,
               alpha: float) -> None:
        """Remember the tick just planned: state, input returned, time [s], model, delay."""
        self.prev = (x, u.copy(), t_s)
        self.model = model
        self.alpha = alpha

    def next_start(self) -> tuple[FloatArray, FloatArray, DiscreteModel | None] | None:
        """Return (start state, input, model) of the transition the next sample completes.

        Known before the sample: (S_k, U_k) without delay, else the interpolated state at
        which U_{k-1} took effect; None when the next sample completes none.
        """
        prev, prev2 = self.prev, self._prev2
        if prev is None:
            return None
        if self.alpha == 0.0 and (prev2 is None or prev2[2] == 0.0):
            return prev[0], prev[1], self.model
        if prev2 is not None:
            return interpolate_state(prev2[0], prev[0], prev2[2]), prev2[1], prev2[3]
        return None
