"""Trust region of a learned model: used only within the states it was fitted on.

A learned model plans only while the measured state (velocity, roll, pitch, Euler rates; not
position or yaw, which the features leave out) lies within the range of the states of its
training snapshot, widened on each side; outside it the MPC plans with the nominal model.
"""

from __future__ import annotations

from typing import Final

import numpy as np
from numpy.typing import NDArray

from pmpc_offboard.algorithm.experience_pool import PoolSnapshot

FloatArray = NDArray[np.float64]

#: (low, high) of the trust-region components, or None for no restriction
Domain = tuple[FloatArray, FloatArray] | None

#: Trust region of a learned model: the state components checked (velocity, roll, pitch, Euler
#: rates; not position or yaw, which the features leave out), the fraction of the training range
#: added on each side, and a floor per component (m/s, rad, rad/s) for narrow data.
DOMAIN_IDX: Final = np.array([3, 4, 5, 6, 7, 9, 10, 11])
_DOMAIN_MARGIN: Final = 0.25
_DOMAIN_FLOOR: Final = np.array([0.1, 0.1, 0.1, 0.03, 0.03, 0.05, 0.05, 0.05])


def in_domain(domain: Domain, x: FloatArray) -> bool:
    """Return True if state x (12,) lies in the trust region (always, for None)."""
    if domain is None:
        return True
    lo, hi = domain
    xd = x[DOMAIN_IDX]
    return bool(np.all(xd >= lo) and np.all(xd <= hi))


def training_domain(snap: PoolSnapshot) -> tuple[FloatArray, FloatArray]:
    """Return the widened range of the trust-region components over a training snapshot."""
    states = np.concatenate([snap.s[:, DOMAIN_IDX], snap.s_next[:, DOMAIN_IDX]])
    lo, hi = states.min(axis=0), states.max(axis=0)
    pad = _DOMAIN_MARGIN * (hi - lo) + _DOMAIN_FLOOR
    return lo - pad, hi + pad
