"""The prior band's shadow: a nominal MPC planning beside the learned one, and the clip about it.

While a learned model flies, a second :class:`~pmpc_offboard.algorithm.ltv_mpc.LinearTimeVaryingMPC`
plans with the physics prior from the same state and targets (eq. 19–25), and the learned
plan's first input is clipped into the band about the shadow's
(:class:`~pmpc_offboard.algorithm.prior_band.PriorBand`). The shadow plans the next tick's band
centre in the preparation phase, from the state the learned plan predicts; the feedback phase
then only clips (it solves the shadow itself when no preparation ran for its tick).
"""

from __future__ import annotations

import logging
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from pmpc_offboard.algorithm.delay_compensation import TICK_TOLERANCE
from pmpc_offboard.algorithm.ltv_mpc import LinearTimeVaryingMPC
from pmpc_offboard.algorithm.mpc_config import MPCConfig
from pmpc_offboard.algorithm.mpc_result import MPCResult, MPCStatus
from pmpc_offboard.algorithm.prior_band import PriorBand, PriorBandConfig
from pmpc_offboard.algorithm.quadrotor import DiscreteModel

FloatArray = NDArray[np.float64]

_LOG = logging.getLogger(__name__)

#: S^d (N, 12) for x_1..x_N at (tick time s, input delay s)
TargetsFn = Callable[[float, float], FloatArray]


class ShadowPlanner:
    """The shadow nominal MPC and the prior band (module docstring).

    ``ShadowPlanner(band_config, mpc_config, enabled, dt_s, targets)``: ``enabled`` False
    (no learner, another model selection than the gate, or the band ablated or off) plans
    nothing and clips nothing; ``targets`` gives the horizon's targets for a tick.
    """

    def __init__(self, band_config: PriorBandConfig, mpc_config: MPCConfig, enabled: bool,
                 dt_s: float, targets: TargetsFn) -> None:
        self.mpc = LinearTimeVaryingMPC(mpc_config) if enabled else None
        assert mpc_config.u_min is not None and mpc_config.u_max is not None
        assert mpc_config.input_scale is not None
        self.band = PriorBand(band_config, mpc_config.u_min, mpc_config.u_max,
                              mpc_config.input_scale)
        self._dt_s = dt_s
        self._targets = targets
        #: the shadow planned the last tick (its stored plan is the one to shift)
        self._warm = False
        #: the shadow's input for the tick it was planned for: (vehicle time s, U (4,))
        self._planned: tuple[float, FloatArray] | None = None
        #: the band asked for the learned model to be handed back (``PriorBand.should_revoke``)
        self._revoked = False

    def idle(self) -> None:
        """Note a tick the nominal model flew (the shadow's stored plan goes stale)."""
        self._warm = False

    def take_revoked(self) -> bool:
        """Return True once after the band asked for the learned model to be handed back."""
        revoked, self._revoked = self._revoked, False
        return revoked

    def banded(self, x0: FloatArray, targets: FloatArray, u_prev: FloatArray | None,
               res: MPCResult, t_s: float, nominal: DiscreteModel) -> FloatArray:
        """Return the learned plan's u_0 clipped into the prior band (``prior_band``).

        The band's centre is the shadow's input for this tick, planned in the last
        preparation from the predicted state (:meth:`plan_next`); without one (no preparation
        ran) the shadow solves here, from x0. Without a solved shadow plan the learned input is
        sent as planned.
        """
        if self.mpc is None or res.status is not MPCStatus.SOLVED:
            return res.u0
        planned, self._planned = self._planned, None
        if planned is not None and abs(planned[0] - t_s) <= TICK_TOLERANCE * self._dt_s:
            u_nom: FloatArray | None = planned[1]
        else:
            u_nom = self._solve(x0, targets, u_prev, nominal)
        if u_nom is None:
            return res.u0
        u, _ = self.band.apply(res.u0, u_nom)
        if self.band.should_revoke():
            self._revoked = True
        return u

    def plan_next(self, x_pred: FloatArray | None, learned_next: bool,
                  sent: tuple[FloatArray, float] | None, delay_s: float,
                  nominal: DiscreteModel) -> None:
        """Preparation phase: plan the next tick's band centre with the nominal model.

        From the state the learned plan predicts for the next sample (``x_pred``), against
        the next tick's targets (shifted by ``delay_s``, this tick's input delay [s]), with
        the input just sent as u_prev (``sent``: (that input, this tick's time s)).
        ``learned_next``: the learned model plans the next tick (else nothing to centre).
        """
        self._planned = None
        if self.mpc is None or not learned_next or x_pred is None or sent is None:
            return
        u_sent, t_prev = sent
        t_next = t_prev + self._dt_s
        try:
            targets = self._targets(t_next, delay_s)
        except Exception:  # the reference is the caller's: the feedback plans the shadow
            _LOG.exception("prior band: reference unavailable in the preparation")
            return
        u_nom = self._solve(np.asarray(x_pred, dtype=float), targets, u_sent, nominal)
        if u_nom is not None:
            self._planned = (t_next, u_nom)

    def _solve(self, x0: FloatArray, targets: FloatArray, u_prev: FloatArray | None,
               nominal: DiscreteModel) -> FloatArray | None:
        """Solve the shadow nominal MPC; return its u_0 (4,), or None if it did not solve."""
        shadow = self.mpc
        assert shadow is not None
        if not self._warm:
            shadow.reset()  # its stored plan is from before the nominal model last flew
        nom = shadow.solve(x0, targets, nominal, u_prev)
        self._warm = nom.status is MPCStatus.SOLVED
        return nom.u0.copy() if self._warm else None
