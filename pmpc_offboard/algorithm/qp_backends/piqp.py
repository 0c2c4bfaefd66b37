"""PIQP QP backend: one persistent proximal interior-point solver (sparse LDLᵀ) updated in place.

PIQP takes equalities and two-sided inequalities separately, so the MPC's M = [A_eq; G] is split
once per constraint pattern (``QPLayout.pattern_version``) into index maps of its data; each solve
then only scatters the data and calls ``update``. Its tolerance is fixed here, far below the
MPC's ``solver_tol`` (which is Clarabel's): an interior-point solution is accurate only to about
the square root of its duality gap over the curvature, and the MPC's QP is nearly flat in the
attitude interface's yaw set-point (weight 1 per rad², against a cost of order 1e4), so this
backend, meant to return the QP's solution to 1e-6 in u_0, solves to 1e-12 (measured against an
active-set solution: 2e-7 in u_0 at 1e-12, 2e-5 at 1e-9). PIQP has no time limit, so
``solver_time_limit_s`` is refused.
"""

from __future__ import annotations

from typing import Any, Final

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from pmpc_offboard.algorithm.mpc_config import MPCConfig
from pmpc_offboard.algorithm.qp_backends.base import QPProblem, QPSolution
from pmpc_offboard.algorithm.qp_layout import QPLayout
from pmpc_offboard.errors import ConfigError

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: absolute and relative tolerance of PIQP's residuals and duality gap
PIQP_TOL: Final = 1e-12


def _split_maps(layout: QPLayout) -> tuple[sp.csc_matrix, IntArray, sp.csc_matrix, IntArray]:
    """Return (A_eq pattern, its data's index into M's data, G pattern, likewise)."""
    marker = layout.M.copy()
    marker.data = np.arange(1, marker.nnz + 1, dtype=float)
    a_eq = marker[: layout.n_eq].tocsc()
    g = marker[layout.n_eq :].tocsc()
    a_eq.sort_indices()
    g.sort_indices()
    return (a_eq, np.rint(a_eq.data).astype(np.int64) - 1, g,
            np.rint(g.data).astype(np.int64) - 1)


class PiqpBackend:
    """A persistent PIQP sparse solver (``MPCConfig(solver='piqp')``)."""

    name = "piqp"

    def __init__(self, max_iter: int = 100) -> None:
        """``max_iter``: PIQP's iteration limit."""
        self._max_iter = int(max_iter)
        self._solver: Any = None
        self._version = -1
        self._maps: tuple[sp.csc_matrix, IntArray, sp.csc_matrix, IntArray] | None = None
        self._last_p: FloatArray | None = None

    @classmethod
    def from_config(cls, cfg: MPCConfig) -> PiqpBackend:
        """Return the backend for ``cfg`` (``solver_time_limit_s`` must be None: no budget)."""
        if cfg.solver_time_limit_s is not None:
            raise ConfigError("solver 'piqp' has no time limit: solver_time_limit_s must be None")
        return cls(max(cfg.solver_max_iter, 100))

    def reset(self) -> None:
        """Drop the solver (the next solve builds a new one)."""
        self._solver = None
        self._version = -1
        self._last_p = None

    def load_constraints(self, layout: QPLayout, m_data: FloatArray) -> None:
        """Nothing to load ahead (PIQP's update takes all data at once)."""

    def solve(self, problem: QPProblem) -> QPSolution:
        """Solve min ½zᵀPz + qᵀz s.t. A_eq z = b_eq, G z ≤ h; the status is PIQP's."""
        import piqp

        layout = problem.layout
        n_eq = layout.n_eq
        if self._solver is None or self._version != layout.pattern_version:
            self._maps = _split_maps(layout)
        assert self._maps is not None
        a_eq, ia, g, ig = self._maps
        a_eq = a_eq.copy()
        a_eq.data = problem.m_data[ia]
        g = g.copy()
        g.data = problem.m_data[ig]
        b_eq = problem.rhs[:n_eq]
        h = problem.rhs[n_eq:]
        if self._solver is None or self._version != layout.pattern_version:
            solver = piqp.SparseSolver()
            solver.settings.verbose = False
            solver.settings.eps_abs = PIQP_TOL
            solver.settings.eps_rel = PIQP_TOL
            solver.settings.max_iter = self._max_iter
            solver.setup(problem.p_matrix(), problem.q, a_eq, b_eq, g, None, h)
            self._solver = solver
            self._version = layout.pattern_version
        else:
            p = None
            if self._last_p is None or not np.array_equal(problem.p_data, self._last_p):
                p = problem.p_matrix()
            self._solver.update(P=p, c=problem.q, A=a_eq, b=b_eq, G=g, h_u=h)
        self._last_p = problem.p_data
        status = self._solver.solve()
        res = self._solver.result
        name = str(getattr(status, "name", status))
        return QPSolution(np.array(res.x, dtype=float), name, status == piqp.PIQP_SOLVED,
                          int(res.info.iter), float(res.info.primal_obj))
