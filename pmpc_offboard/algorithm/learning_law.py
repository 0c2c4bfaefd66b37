"""The paper's learning law as functions: the sigmoid, rule (10), stop test (11), (13) and (18).

Qi et al. 2023, Sec. 3.2: the output weights Ŵ of eq. (6) descend the training error E_m (9) of
the prediction error S̃ (8) by the gradient rule (10) until the stop test (11) holds; Theorem 1
proves convergence (Lyapunov function 13) when the learning rate obeys the bound (18).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pmpc_offboard.errors import InputError

FloatArray = NDArray[np.float64]


def sigmoid(x: ArrayLike) -> FloatArray:
    """Return the logistic sigmoid 1 / (1 + e^{-x}) (the paper's Ψ and Φ, Sec. 4)."""
    a = np.asarray(x, dtype=float)
    # clipped so exp never overflows; σ(±60) is 0 / 1 to double precision anyway
    return np.asarray(1.0 / (1.0 + np.exp(-np.clip(a, -60.0, 60.0))))


def learning_rate_bound(alpha_m: float, gamma_m: float) -> float:
    """Return the learning-rate bound of eq. (18): min{1/(2α_M²), (1−γ_m)/(2γ_m α_M²)}.

    α_M bounds ‖Ψ(Φ(T))‖ (Assumption 2); γ_m ∈ (0, 1) is the constant of Assumption 1 (eq. 12).
    Theorem 1 needs l_m strictly below this value.
    """
    if not (math.isfinite(alpha_m) and alpha_m > 0):
        raise InputError(f"alpha_m must be finite and > 0, got {alpha_m!r}")
    if not (0.0 < gamma_m < 1.0):
        raise InputError(f"gamma_m must be in (0, 1), got {gamma_m!r}")
    a2 = alpha_m * alpha_m
    return min(1.0 / (2.0 * a2), (1.0 - gamma_m) / (2.0 * gamma_m * a2))


def sigmoid_feature_bound(hidden_units: int) -> float:
    """Return α_M = sqrt(h + 1), a bound of ‖Ψ‖ for h sigmoids plus a bias unit (Assumption 2)."""
    return math.sqrt(hidden_units + 1.0)


def paper_update(
    w: FloatArray, psi: FloatArray, y: FloatArray, learning_rate: float
) -> tuple[FloatArray, FloatArray]:
    """Return (Ŵ_k, S̃) after one step of eq. (10): Ŵ_k = Ŵ_{k-1} − l_m/𝒩 Σ Ψ_i S̃_iᵀ.

    ``w`` (p, ny) are the output weights, ``psi`` (N, p) the features Ψ(Φ(T_i)), ``y`` (N, ny) the
    targets; S̃ = Ŝ − S (eq. 8) is the error *before* the step, shape (N, ny).
    """
    err = psi @ w - y
    return w - (learning_rate / psi.shape[0]) * (psi.T @ err), err


def stop_test_value(w_prev: FloatArray, w_new: FloatArray, err: FloatArray) -> float:
    """Return the left side of eq. (11): ‖ΔŴ‖_F² + mean_i ‖S̃_i‖².

    The paper writes ‖ΔŴᵀΔŴ + S̃ᵀS̃‖, a matrix plus a scalar; we take the trace of the first term
    (= ‖ΔŴ‖_F²) and the mean squared error over the pool for the second.
    """
    dw = w_new - w_prev
    return float(np.sum(dw * dw) + np.mean(np.sum(err * err, axis=1)))


def lyapunov_function(err: FloatArray, w_tilde: FloatArray, learning_rate: float) -> float:
    """Return 𝓛_m of eq. (13): S̃ᵀS̃ + tr(W̃ᵀW̃)/l_m (S̃ᵀS̃ averaged over the rows of ``err``)."""
    e = np.atleast_2d(err)
    return float(np.mean(np.sum(e * e, axis=1)) + np.sum(w_tilde * w_tilde) / learning_rate)


def training_error(err: FloatArray) -> float:
    """Return E_m of eq. (9): 1/(2𝒩) Σ S̃ᵀS̃."""
    return float(0.5 * np.mean(np.sum(err * err, axis=1)))
