"""Why a gradient-trained artificial system learns slowly: the conditioning of eq. (10).

The gradient rule (10) descends E_m (eq. 9), a quadratic in the output weights Ŵ with Hessian
G = ΨᵀΨ/𝒩 (Ψ the features Ψ(Φ(T_i)) of the pool, one row per transition). Along an eigenvector
of G with eigenvalue λ the error of Ŵ shrinks by (1 − l_m λ) per step, so directions with
l_m λ ≪ 1 are learned only after ~1/(l_m λ) steps. ``conditioning`` measures this for one fit:
the condition number of G on the directions the pool excites, what the same network reaches
at the exact minimiser of E_m (the point (10) descends to), and what predicting "no change"
(S_{k+1} = S_k) achieves — the first thing a state target (eq. 6) must re-learn.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

#: eigenvalues of G below this fraction of the largest count as not excited by the pool
EXCITED_FRACTION = 1e-10


@dataclass(frozen=True)
class Conditioning:
    """Conditioning of one gradient fit (all errors are E_m of eq. 9, normalised units)."""

    #: λ_max / λ_min of G = ΨᵀΨ/𝒩 over its excited eigenvalues (> 1e-10 λ_max)
    gram_condition: float
    #: [-] number of excited eigen-directions (of the p features)
    excited_directions: int
    #: largest eigenvalue of G: l_m λ_max < 2 keeps (10) stable
    gram_eigen_max: float
    #: E_m at the least-squares minimiser in the same features (what (10) converges to)
    optimal_train_error: float
    #: E_m of the no-change prediction Ŝ_{k+1} = S_k
    hold_train_error: float


def conditioning(psi: FloatArray, y: FloatArray, y_hold: FloatArray) -> Conditioning:
    """Return the conditioning of fitting targets ``y`` (N, ny) on features ``psi`` (N, p).

    ``y_hold`` (N, ny): the no-change prediction in the same (normalised target) units.
    """
    n = psi.shape[0]
    lam = np.linalg.eigvalsh(psi.T @ psi / n)
    top = float(lam[-1]) if lam.size else 0.0
    excited = lam[lam > EXCITED_FRACTION * top] if top > 0.0 else lam[:0]
    w = np.linalg.lstsq(psi, y, rcond=None)[0]
    cond = float(excited[-1] / excited[0]) if excited.size else math.inf
    return Conditioning(
        gram_condition=cond,
        excited_directions=int(excited.size),
        gram_eigen_max=top,
        optimal_train_error=_em(psi @ w - y),
        hold_train_error=_em(y_hold - y),
    )


def _em(err: FloatArray) -> float:
    """Return E_m of eq. (9): 1/(2𝒩) Σ S̃ᵀS̃."""
    return float(0.5 * np.mean(np.sum(err * err, axis=1)))
