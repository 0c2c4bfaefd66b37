"""Real-time iteration data (paper Alg. 2 steps 3–6): the preparation phase and per-model caches.

A real-time iteration splits a step into a *preparation* (linearise about the shifted plan from
the predicted state, build the constraint data) that runs after the setpoint went out, and a
*feedback* phase (:meth:`ltv_mpc.LinearTimeVaryingMPC.solve`) that completes the QP with the
measured state and solves it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Final

import numpy as np
from numpy.typing import NDArray

from pmpc_offboard.algorithm.layout import ANGLE_INDICES
from pmpc_offboard.algorithm.quadrotor import (
    AttitudeLoopModel,
    DiscreteModel,
    RatesLoopModel,
    TorqueModel,
)
from pmpc_offboard.frames import wrap_angle

FloatArray = NDArray[np.float64]

_ANGLES: Final = np.array(ANGLE_INDICES)

#: A step uses its preparation as it is only if the measured state is this close to the predicted
#: one in every component (m, m/s, rad, rad/s): farther, the first-order initial-state term no
#: longer stands for relinearising, and the first stage is linearised again at the measured state
#: (measured on the paper helix: p99 of the deviation 0.6 mm, 0.06 m/s, 0.4 mrad, 0.03 rad/s; on
#: a 2 m/s figure-8 beyond the velocity limit, p50 0.09–0.27 m/s and 0.1–0.2 rad/s, where the
#: prepared steps tracked worse: CHANGELOG.md).
RTI_TOLERANCE: Final = np.array([0.01] * 3 + [0.1] * 3 + [0.01] * 3 + [0.1] * 3)


def state_deviation(x: FloatArray, x_ref: FloatArray) -> FloatArray:
    """Return x − x_ref (12,) with the Euler-angle components wrapped to [−π, π)."""
    d = np.asarray(x - x_ref, dtype=float)
    d[_ANGLES] = wrap_angle(d[_ANGLES])
    return d


def within_rti_tolerance(deviation: FloatArray) -> bool:
    """Return True if a state deviation (12,) lies within ``RTI_TOLERANCE`` in every component."""
    return bool(np.all(np.abs(deviation) <= RTI_TOLERANCE))


def model_key(model: DiscreteModel) -> object:
    """Return a cache key: equal for nominal models of equal parameters, else the object itself.

    (A caller may rebuild an equal nominal model every tick, e.g. the oracle baseline; the
    per-model caches, terminal weight and sparsity pattern, must not be recomputed then.)
    """
    if isinstance(model, TorqueModel | AttitudeLoopModel | RatesLoopModel):
        return (type(model), model.params, model.dt_s, model.substeps)
    return _Identity(model)


class _Identity:
    """Wraps an object so that == compares identity (learned models are immutable snapshots)."""

    __slots__ = ("obj",)

    def __init__(self, obj: object) -> None:
        self.obj = obj

    def __eq__(self, other: object) -> bool:
        return isinstance(other, _Identity) and other.obj is self.obj

    def __hash__(self) -> int:
        return id(self.obj)



#: models whose per-model caches (terminal weight, sparsity) a LinearTimeVaryingMPC keeps
MODEL_CACHE_SIZE: Final = 4


def remember(cache: dict[Any, Any], key: object, value: Any) -> None:
    """Put key -> value as the newest entry of a small per-model cache (oldest evicted)."""
    cache.pop(key, None)
    cache[key] = value
    while len(cache) > MODEL_CACHE_SIZE:
        del cache[next(iter(cache))]


@dataclass(frozen=True)
class PreparedModel:
    """Per-model solve data computed off the control tick (:meth:`LinearTimeVaryingMPC.prepare`)."""

    #: cache key of the model (``model_key``)
    key: object
    #: 'lqr' terminal cost-to-go P0 (12, 12) at hover, yaw 0; None with the 'scaled' terminal
    terminal_p0: FloatArray | None
    #: structural sparsity of ∂f/∂x (12, 12) and ∂f/∂u (12, 4)
    a_mask: NDArray[np.bool_]
    b_mask: NDArray[np.bool_]


@dataclass(frozen=True)
class Preparation:
    """The preparation phase of one real-time iteration: the next QP up to its initial state.

    Linearised about the previous plan shifted by one step, its first point the *predicted*
    state x̂_0 (the plan's x_1): f_k, A_k, B_k of eq. (19) at (x̄_k, ū_k), the constraint data
    and b_eq without the initial-state term. The feedback phase (:meth:`LinearTimeVaryingMPC.
    solve`) adds A_0 (x_0 − x̂_0) for the measured x_0 (initial-value embedding: exact to first
    order in the prediction error, as the cold linearisation about x_0 is to first order in the
    plan's), builds q from the targets and solves.
    """

    #: ``model_key`` of the model linearised
    key: object
    #: ``_plan_serial`` of the plan it was shifted from (a newer plan makes it stale)
    plan_serial: int
    #: ``_QPLayout.pattern_version`` the constraint data were built for
    pattern_version: int
    x_bar: FloatArray
    u_bar: FloatArray
    f: FloatArray
    a: FloatArray
    b: FloatArray
    m_data: FloatArray
    #: the Jacobian terms of b_eq (``_structure``)
    beq_jac: FloatArray
    #: [s] time the preparation took
    time_s: float


