"""Delay compensation: states between two samples, and the delay a setpoint takes to act.

With an input that takes effect a fraction alpha of a period after its sample, the transitions
``ParallelMPC`` learns (Alg. 3 steps 7-12) run between states interpolated to the instants the
inputs took effect, and the MPC plans from the state predicted for that instant: the one-step
prediction F(S_k, U held) (eq. 19's model), linearised ahead in the preparation phase about the
predicted next sample so the feedback phase only evaluates a first-order term.
"""

from __future__ import annotations

import logging
import math
from typing import Final

import numpy as np
from numpy.typing import NDArray

from pmpc_offboard.algorithm.layout import ANGLE_INDICES, NU, NX
from pmpc_offboard.algorithm.quadrotor import DiscreteModel
from pmpc_offboard.algorithm.rti import state_deviation, within_rti_tolerance
from pmpc_offboard.errors import InputError
from pmpc_offboard.frames import wrap_angle

FloatArray = NDArray[np.float64]
#: the one-step model linearised about a predicted sample: (x̂ (12,), u held (4,), f (12,),
#: ∂f/∂x (12, 12), ∂f/∂u (12, 4))
DelayLinearisation = tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]

_LOG = logging.getLogger(__name__)
_ANGLES: Final = np.array(ANGLE_INDICES)
#: largest input delay handled, in control periods (beyond: clipped)
MAX_DELAY_FRACTION: Final = 0.95
#: A tick farther than this fraction of dt_s from the expected time breaks the transition chain
#: (and makes what was prepared for the expected tick stale).
TICK_TOLERANCE: Final = 0.25


def interpolate_state(a: FloatArray, b: FloatArray, alpha: float) -> FloatArray:
    """Return the state alpha of the way from a to b (12,); Euler angles along the short arc.

    The delayed transitions of ``ParallelMPC.step`` (Alg. 3 steps 7-12 at the instants the
    inputs took effect) and the replay of a real-time flight (``replay.timeseries``) share it.
    """
    d = b - a
    d[_ANGLES] = wrap_angle(d[_ANGLES])
    out = np.asarray(a + alpha * d)
    out[_ANGLES] = wrap_angle(out[_ANGLES])  # like a measured state (the arc may cross ±π)
    return out


def delay_fraction(input_delay_s: float, dt_s: float, ablated: bool) -> float:
    """Return the input delay in control periods, clipped to ``MAX_DELAY_FRACTION``.

    ``ablated``: the delay compensation is switched off (0). Raises :class:`InputError` on a
    negative or non-finite delay [s].
    """
    d = float(input_delay_s)
    if not math.isfinite(d) or d < 0.0:
        raise InputError(f"input_delay_s must be finite and >= 0, got {input_delay_s!r}")
    if ablated:
        return 0.0
    return min(d / dt_s, MAX_DELAY_FRACTION)


def linearise_ahead(
    model: DiscreteModel, plan: FloatArray | None, alpha: float, u_hat: FloatArray
) -> DelayLinearisation | None:
    """Linearise the one-step prediction about the predicted next sample (preparation phase).

    The next sample falls (1 − alpha) of the way along the last plan's first step (``plan``:
    its states x_0..x_N); ``u_hat`` is the input returned for it. None without a delay, a
    plan, or a finite linearisation.
    """
    if alpha == 0.0 or plan is None:
        return None
    x_hat = interpolate_state(plan[0], plan[1], 1.0 - alpha)
    try:
        f, a, b = (np.asarray(v, dtype=float)
                   for v in model.linearize(x_hat[None], u_hat[None]))
    except Exception:
        _LOG.exception("preparation: delay linearisation failed")
        return None
    if not all(bool(np.isfinite(v).all()) for v in (f, a, b)):
        return None
    return x_hat, u_hat.copy(), f.reshape(NX), a.reshape(NX, NX), b.reshape(NX, NU)


def predict_ahead(
    x: FloatArray, u_held: FloatArray, model: DiscreteModel, lin: DelayLinearisation | None
) -> FloatArray:
    """Return the one-step prediction F(S_k, U held) (12,) for the delay compensation.

    From ``lin`` (:func:`linearise_ahead`, made for this model and tick: the caller checks)
    when S_k lies within ``RTI_TOLERANCE`` of its sample (first order:
    f + A (S_k − x̂) + B (U − û)), else evaluated. Raises what the model raises.
    """
    if lin is not None:
        x_hat, u_hat, f, a, b = lin
        dx = state_deviation(x, x_hat)
        if within_rti_tolerance(dx):
            return np.asarray(f + a @ dx + b @ (u_held - u_hat))
    return np.asarray(model.predict(x[None], u_held[None]), dtype=float).reshape(NX)
