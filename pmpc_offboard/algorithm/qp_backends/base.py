"""The QP-backend protocol: what the LTV-MPC hands a QP solver and what it gets back.

A backend solves one QP of the LTV-MPC (paper eq. 19–25, Alg. 2 step 3) in the layout of
:class:`~pmpc_offboard.algorithm.qp_layout.QPLayout`::

    min ½ zᵀ P z + qᵀ z   s.t.   M z (= | ≤) rhs   (the first ``n_eq`` rows are equalities)

A failed solve is a status (``QPSolution.solved`` False), never an exception the MPC has to
expect; a backend that raises is reset (:meth:`QPBackend.reset`) and the step falls back.
The MPC takes its backend as a parameter (``LinearTimeVaryingMPC(..., backend=...)``), so a test
or the fault injector hands it another one; nothing is patched.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from pmpc_offboard.algorithm.qp_layout import QPLayout

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class QPProblem:
    """One QP of the MPC: the layout's patterns with this step's data, and its structure.

    ``p_data`` / ``m_data`` are the CSC data arrays of ``layout.P`` (upper triangle) and
    ``layout.M`` = [A_eq; G]; ``rhs`` = [b_eq; h]. The structured view (Jacobians of eq. 19,
    terminal weight) is what a condensing backend works from.
    """

    layout: QPLayout
    p_data: FloatArray
    q: FloatArray
    m_data: FloatArray
    rhs: FloatArray
    #: A_k = ∂f/∂x (N, 12, 12) and B_k = ∂f/∂u (N, 12, 4) of the linearised eq. (19)
    a: FloatArray
    b: FloatArray
    #: terminal weight on e_N (12, 12) (its upper triangle is in ``p_data``)
    p_terminal: FloatArray
    #: a primal guess z (the shifted previous plan), or None
    z_guess: FloatArray | None = None

    def p_matrix(self) -> sp.csc_matrix:
        """Return P (upper triangle, CSC) with this QP's data."""
        p = self.layout.P.copy()
        p.data = self.p_data
        return p

    def objective(self, z: FloatArray) -> float:
        """Return ½ zᵀ P z + qᵀ z (P given by its upper triangle)."""
        p = self.p_matrix()
        pz = p @ z + p.T @ z - p.diagonal() * z
        return float(0.5 * z @ pz + self.q @ z)

    def m_matrix(self) -> sp.csc_matrix:
        """Return M = [A_eq; G] (CSC) with this QP's data."""
        m = self.layout.M.copy()
        m.data = self.m_data
        return m


@dataclass(frozen=True)
class QPSolution:
    """A backend's answer: the solution (None if there is none) and how it was obtained."""

    z: FloatArray | None
    #: solver's status text (e.g. Clarabel's 'Solved', 'MaxIterations', 'PrimalInfeasible')
    status: str
    #: the backend counts this as solved (to its tolerance); the MPC also checks z is finite
    solved: bool
    iterations: int = 0
    #: ½ zᵀ P z + qᵀ z at z (NaN if unknown)
    objective: float = math.nan


class QPBackend(Protocol):
    """A QP solver the LTV-MPC can use (one instance per MPC; not thread-safe)."""

    #: the name ``MPCConfig.solver`` selects it by
    name: str

    def load_constraints(self, layout: QPLayout, m_data: FloatArray) -> None:
        """Take the next QP's constraint data ahead of its solve (preparation phase); may no-op."""
        ...

    def solve(self, problem: QPProblem) -> QPSolution:
        """Solve one QP; failure is a status, not an exception."""
        ...

    def reset(self) -> None:
        """Drop any internal state (the MPC calls it after the backend raised)."""
        ...
