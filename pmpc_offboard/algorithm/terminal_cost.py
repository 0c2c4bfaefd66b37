"""Terminal cost of the LTV-MPC on e_N: the infinite-horizon LQ cost-to-go, rotated to the yaw.

The horizon is short (N = 20 steps of 20 ms = 0.4 s) for the rate-limited rotational dynamics;
without a cost-to-go the plan is myopic (measured: it builds up speed it cannot shed within the
rate limits, and with the torque interface it leaves the yaw uncontrolled). The default is the
solution P of the discrete Riccati equation of the model linearised at hover (stage weights R of
eq. 20, input weights Q), computed once per model and rotated to the reference yaw;
``terminal_cost='scaled'`` uses R × a factor instead.
"""

from __future__ import annotations

import logging
import math

import numpy as np
import scipy.linalg as sla
from numpy.typing import NDArray

from pmpc_offboard.algorithm.layout import NU, NX
from pmpc_offboard.algorithm.qp_layout import QPLayout
from pmpc_offboard.algorithm.quadrotor import DiscreteModel

FloatArray = NDArray[np.float64]
_LOG = logging.getLogger(__name__)


def lqr_terminal(model: DiscreteModel, state_weights: tuple[float, ...],
                 layout: QPLayout) -> FloatArray:
    """Return the DARE cost-to-go P0 (12, 12) of the model linearised at hover, yaw 0.

    Stage weights R = diag(``state_weights``), input weights the layout's wq + wr (per unit of
    input, after the scaling σ). A model that is not stabilisable there gets the scaled stage
    weight (logged).
    """
    x_h = np.zeros(NX)
    try:
        u_h = np.asarray(model.trim_input(x_h), dtype=float).reshape(NU)
        _, a, b = (np.asarray(v, dtype=float) for v in model.linearize(x_h[None], u_h[None]))
        q_x = np.diag(np.asarray(state_weights)) + 1e-9 * np.eye(NX)
        r_u = np.diag(layout.wq + layout.wr + 1e-9)
        p0 = np.asarray(sla.solve_discrete_are(a.reshape(NX, NX), b.reshape(NX, NU), q_x, r_u))
        p0 = 0.5 * (p0 + p0.T)
        if not np.all(np.isfinite(p0)) or np.min(np.linalg.eigvalsh(p0)) < -1e-9:
            raise np.linalg.LinAlgError("DARE solution not finite / not PSD")
        return np.asarray(p0, dtype=np.float64)
    except Exception as exc:  # a learned model may not be stabilisable: fall back, log
        _LOG.warning("LQR terminal cost unavailable (%s); using the scaled stage weight", exc)
        return layout.p_scaled.copy()


def rotated_terminal(p0: FloatArray, yaw_rad: float) -> FloatArray:
    """Return P(ψ) = Tᵀ P0 T, T rotating the north/east position and velocity errors by −ψ.

    (The models are yaw-equivariant, so the cost-to-go at yaw ψ is P0's in the body-yaw frame.)
    """
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    t = np.eye(NX)
    for i in (0, 3):  # rows: body-yaw frame components = Rz(−ψ) · NED components
        t[i, i], t[i, i + 1] = c, s
        t[i + 1, i], t[i + 1, i + 1] = -s, c
    return np.asarray(t.T @ p0 @ t)
