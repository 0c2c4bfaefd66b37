"""The one map between the paper's z-up frames and NED/FRD, for states and torque inputs.

The paper's world and body frames (z up, body FLU) are turned 180° about x into NED / FRD:
x = x_p, y = −y_p, z = −z_p, φ = φ_p, θ = −θ_p, ψ = −ψ_p, and U1 = U1_p, U2 = U2_p, U3 = −U3_p,
U4 = −U4_p, Ω_R = −Ω_R,p. Eq. (1) keeps its form under this map. Each map is its own inverse.
"""

from __future__ import annotations

from typing import Final

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pmpc_offboard.algorithm.layout import NX
from pmpc_offboard.errors import InputError

FloatArray = NDArray[np.float64]

#: Paper-frame (z up, FLU) <-> NED/FRD sign map of S (it is its own inverse).
_STATE_SIGN_PAPER: Final = np.array([1.0, -1.0, -1.0] * 4)
_INPUT_SIGN_PAPER: Final = np.array([1.0, 1.0, -1.0, -1.0])


def paper_to_ned_state(s_paper: ArrayLike) -> FloatArray:
    """Return S (…, 12) in NED/FRD from the paper's z-up state of eq. (1).

    The paper's frames are turned 180° about x: x = x_p, y = −y_p, z = −z_p, φ = φ_p,
    θ = −θ_p, ψ = −ψ_p (and likewise for the rates). The map is its own inverse.
    """
    s = np.asarray(s_paper, dtype=float)
    if s.shape[-1] != NX:
        raise InputError(f"s_paper must end in {NX} components, got shape {s.shape}")
    return np.asarray(s * _STATE_SIGN_PAPER)


def ned_to_paper_state(s_ned: ArrayLike) -> FloatArray:
    """Return the paper's z-up state (…, 12) from S in NED/FRD (self-inverse map)."""
    return paper_to_ned_state(s_ned)


def paper_to_frd_inputs(u_paper: ArrayLike) -> FloatArray:
    """Return [U1, U2, U3, U4] (FRD) from the paper's z-up inputs: U3 = −U3_p, U4 = −U4_p.

    Also maps back (self-inverse). The rotor momentum maps as Ω_R = −Ω_R,p.
    """
    u = np.asarray(u_paper, dtype=float)
    if u.shape[-1] != 4:
        raise InputError(f"u_paper must end in 4 components, got shape {u.shape}")
    return np.asarray(u * _INPUT_SIGN_PAPER)


def frd_to_paper_inputs(u_frd: ArrayLike) -> FloatArray:
    """Return the paper's z-up inputs from FRD [U1, U2, U3, U4] (self-inverse map)."""
    return paper_to_frd_inputs(u_frd)
