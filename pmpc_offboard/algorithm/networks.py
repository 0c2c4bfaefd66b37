"""The random-feature network ŷ = Ŵᵀ Ψ(Φ(z)) of eq. (6) and the pool's normalisation, in numpy.

Inputs and outputs are normalised by the pool's mean and standard deviation. Φ is a fixed, seeded
random layer W_in ~ N(0, 1/n_z), b ~ N(0, 1) (so the sigmoids Ψ of unit-variance features are not
saturated), Ψ = sigmoid; ``linear_skip`` appends the normalised features and a constant to Ψ.
Published networks hold read-only copies of their arrays (``freeze``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from pmpc_offboard.algorithm.learning_law import sigmoid

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class RandomFeatureNet:
    """ŷ = Ŵᵀ Ψ(Φ(z)) (eq. 6): Φ(z) = W_in z + b fixed (σ of it with ``phi_sigmoid``), Ψ = σ.

    Optional linear skip: the normalised features and a constant appended to Ψ.
    """

    w_in: FloatArray  # (h, nz)
    b_in: FloatArray  # (h,)
    w_out: FloatArray  # (p, ny), p = h [+ nz + 1]
    linear_skip: bool
    phi_sigmoid: bool = False

    def _hidden(self, zn: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Return (Ψ(Φ(z)) (N, h), dΨ/d(W_in z) (N, h)): the sigmoid units and their slope."""
        a = sigmoid(zn @ self.w_in.T + self.b_in)
        if not self.phi_sigmoid:
            return a, a * (1.0 - a)
        s2 = sigmoid(a)
        return s2, s2 * (1.0 - s2) * a * (1.0 - a)

    def psi(self, zn: FloatArray) -> FloatArray:
        """Return Ψ(Φ(z)) (N, p)."""
        a = self._hidden(zn)[0]
        if not self.linear_skip:
            return a
        return np.concatenate([a, zn, np.ones((zn.shape[0], 1))], axis=1)

    def forward(self, zn: FloatArray) -> FloatArray:
        """Return ŷ = Ŵᵀ Ψ(Φ(z)) (B, ny) for normalised features ``zn`` (B, nz)."""
        return self.psi(zn) @ self.w_out

    def jacobian(self, zn: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Return (ŷ (B, ny), dŷ/dz (B, ny, nz)).

        dŷ/dz = Ŵ_aᵀ diag(σ'(Φ)) W_in (+ Ŵ_skipᵀ), computed as one matrix product of σ' with the
        constant kernel K[h, (y, z)] = Ŵ_a[h, y] W_in[h, z].
        """
        h, nz = self.w_in.shape
        ny = self.w_out.shape[1]
        kernel = self.__dict__.get("_kernel")
        if kernel is None:
            kernel = (self.w_out[:h, :, None] * self.w_in[:, None, :]).reshape(h, ny * nz)
            object.__setattr__(self, "_kernel", kernel)
        a, slope = self._hidden(zn)
        y = a @ self.w_out[:h]
        jac = (slope @ kernel).reshape(zn.shape[0], ny, nz)
        if self.linear_skip:
            y = y + zn @ self.w_out[h : h + nz] + self.w_out[h + nz]
            jac = jac + self.w_out[h : h + nz].T
        return y, jac


@dataclass(frozen=True)
class Normaliser:
    """Affine maps z_n = (z − μ_z)/σ_z and y = μ_y + σ_y ⊙ y_n, from pool statistics."""

    z_mean: FloatArray
    z_std: FloatArray
    y_mean: FloatArray
    y_std: FloatArray

    @classmethod
    def from_data(cls, z: FloatArray, y: FloatArray, floor: float) -> Normaliser:
        """Return the normaliser of features ``z`` and targets ``y`` (std at least ``floor``)."""
        return cls(
            z.mean(axis=0),
            np.maximum(z.std(axis=0), floor),
            y.mean(axis=0),
            np.maximum(y.std(axis=0), floor),
        )


def freeze(a: FloatArray) -> FloatArray:
    """Return a read-only float copy of ``a`` (what a published model holds)."""
    b = np.array(a, dtype=float, copy=True)
    b.setflags(write=False)
    return b
