"""Three fitters of the output weights Ŵ of eq. (6): the paper's rule (10), least squares, RLS.

Each takes the features Ψ(Φ(z)) (N, p) and the normalised targets (N, ny) of a pool snapshot and
returns the new weights with (iterations, E_m of eq. 9, the stop-test value (11), converged).
The fourth fitter, the MLP trained with Adam, is ``mlp.train_mlp``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from pmpc_offboard.algorithm.learning_law import stop_test_value, training_error

FloatArray = NDArray[np.float64]

#: (iterations, E_m of eq. 9 after the fit, left side of eq. 11, converged)
FitResult = tuple[int, float, float, bool]


def ls_solve(psi: FloatArray, yn: FloatArray, ridge: float) -> FloatArray:
    """Return argmin_W ‖Ψ W − Y‖² + ridge·N·‖W‖² (plain least squares for ridge 0)."""
    lam = ridge * psi.shape[0]
    if lam > 0.0:
        gram = psi.T @ psi + lam * np.eye(psi.shape[1])
        return np.asarray(np.linalg.solve(gram, psi.T @ yn))
    return np.asarray(np.linalg.lstsq(psi, yn, rcond=None)[0])


def fit_lstsq(
    psi: FloatArray, yn: FloatArray, w_prev: FloatArray, ridge: float
) -> tuple[FloatArray, FitResult]:
    """Closed-form minimiser of E_m (eq. 9) over Ŵ: the fixed point eq. (10) descends to."""
    w = ls_solve(psi, yn, ridge)
    err = psi @ w - yn
    return w, (1, training_error(err), stop_test_value(w_prev, w, err), True)


def fit_paper_gd(
    psi: FloatArray, yn: FloatArray, w: FloatArray, learning_rate: float, zeta: float,
    budget: int,
) -> tuple[FloatArray, FitResult]:
    """Alg. 1: iterate eq. (10) from ``w`` until the stop test (11) ≤ ζ or ``budget`` steps.

    Eq. (10) in Gram form: (1/𝒩) Σ Ψ_i S̃_iᵀ = G Ŵ − C with G = ΨᵀΨ/𝒩, C = ΨᵀY/𝒩, and
    mean ‖S̃‖² = tr(ŴᵀGŴ) − 2 tr(ŴᵀC) + mean ‖Y‖²: identical iterates at O(p²·ny) per step.
    """
    n = psi.shape[0]
    gram = psi.T @ psi / n
    cross = psi.T @ yn / n
    y2 = float(np.sum(yn * yn) / n)
    stop = math.inf
    converged = False
    it = 0
    for it in range(1, budget + 1):  # noqa: B007 - the count is reported
        gw = gram @ w
        grad = gw - cross
        # training error (8) of the current weights, then the update (10), then test (11)
        mse = max(float(np.sum(w * gw) - 2.0 * np.sum(w * cross)) + y2, 0.0)
        step = learning_rate * grad
        w = w - step
        stop = float(np.sum(step * step)) + mse
        if stop <= zeta:
            converged = True
            break
    err = psi @ w - yn
    return w, (it, training_error(err), stop, converged)


@dataclass
class RlsState:
    """Recursive least squares in information form, kept across fits."""

    info: FloatArray  # (p, p) information matrix R = P⁻¹ (discounted Σ ΨΨᵀ + prior)
    cross: FloatArray  # (p, ny) discounted Σ Ψ Sᵀ
    next_seq: int = 0  # sequence number of the first transition not yet absorbed


def fit_rls(
    state: RlsState, psi: FloatArray, yn: FloatArray, first_seq: int, budget: int | None,
    forgetting_factor: float, prior: FloatArray, w_prev: FloatArray,
) -> tuple[FloatArray, FitResult]:
    """Absorb the rows of the snapshot not yet in ``state`` (at most ``budget``); solve Ŵ.

    Information form (R = P⁻¹, r = Σ λ^age Ψ_i S_iᵀ): each transition adds Ψ_iΨ_iᵀ (O(p²)),
    older information is discounted by λ per transition, and the prior I/v is never forgotten
    (regularised forgetting: no covariance wind-up when the data stop exciting a direction, so
    the well-excited directions keep adapting). The rows of one fit are absorbed in one weighted
    product, identical to absorbing them one by one; Ŵ = R⁻¹r is solved once per fit (O(p³)).
    With λ = 1 this is ridge regression with ridge 1/v. ``first_seq``: the sequence number of
    the snapshot's first row. Converged means every row is absorbed.
    """
    st = state
    start = min(max(0, st.next_seq - first_seq), psi.shape[0])
    stop_row = psi.shape[0] if budget is None else min(psi.shape[0], start + budget)
    m = stop_row - start
    w = w_prev
    if m > 0:
        lam = forgetting_factor
        weights = lam ** np.arange(m - 1, -1, -1, dtype=float)  # newest row weight 1
        rows = psi[start:stop_row]
        decay = lam**m
        st.info = decay * st.info + (rows.T * weights) @ rows + (1.0 - decay) * prior
        st.info = 0.5 * (st.info + st.info.T)
        st.cross = decay * st.cross + (rows.T * weights) @ yn[start:stop_row]
        st.next_seq = first_seq + stop_row
        w = np.asarray(np.linalg.solve(st.info, st.cross))
    err = psi @ w - yn
    return w, (m, training_error(err), stop_test_value(w_prev, w, err), stop_row == psi.shape[0])
