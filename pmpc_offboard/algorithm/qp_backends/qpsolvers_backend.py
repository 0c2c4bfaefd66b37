"""Fresh-solve QP backend through qpsolvers (``solve_problem``): any solver it reaches, no state.

Used for ``MPCConfig(solver='clarabel', persistent_solver=False)`` and the OSQP baseline; each
solve builds the solver afresh from the sparse QP (paper eq. 19–25).
"""

from __future__ import annotations

import logging
import warnings
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pmpc_offboard.algorithm.mpc_config import MPCConfig
from pmpc_offboard.algorithm.qp_backends.base import QPProblem, QPSolution
from pmpc_offboard.algorithm.qp_backends.clarabel import clarabel_settings
from pmpc_offboard.algorithm.qp_layout import QPLayout

FloatArray = NDArray[np.float64]
_LOG = logging.getLogger(__name__)


def osqp_settings(cfg: MPCConfig) -> dict[str, Any]:
    """Return OSQP's settings for an MPC configuration.

    ``solver_max_iter`` is raised to >= 4000 (ADMM needs far more, cheaper, iterations),
    ``solver_tol`` is eps_abs/eps_rel, and the solution is polished.
    """
    settings: dict[str, Any] = {
        "max_iter": max(cfg.solver_max_iter, 4000),
        "eps_abs": cfg.solver_tol,
        "eps_rel": cfg.solver_tol,
        "polish": True,
    }
    if cfg.solver_time_limit_s is not None:
        settings["time_limit"] = cfg.solver_time_limit_s
    return settings


class QpsolversBackend:
    """Solves each QP afresh with ``qpsolvers.solve_problem(..., solver=name, **settings)``."""

    def __init__(self, solver: str, settings: dict[str, Any]) -> None:
        """``solver``: a qpsolvers solver name; ``settings``: passed to it as keywords."""
        self.name = solver
        self._settings = dict(settings)

    @classmethod
    def from_config(cls, cfg: MPCConfig) -> QpsolversBackend:
        """Return the backend of ``cfg.solver`` ('clarabel' or 'osqp') with its settings."""
        settings = osqp_settings(cfg) if cfg.solver == "osqp" else clarabel_settings(cfg)
        return cls(cfg.solver, settings)

    def reset(self) -> None:
        """Nothing to drop: every solve is fresh."""

    def load_constraints(self, layout: QPLayout, m_data: FloatArray) -> None:
        """Nothing to load ahead: every solve is fresh."""

    def solve(self, problem: QPProblem) -> QPSolution:
        """Solve one QP through qpsolvers; 'AlmostSolved' counts as solved."""
        from qpsolvers import Problem, solve_problem

        layout = problem.layout
        m_mat = problem.m_matrix()
        qp = Problem(problem.p_matrix(), problem.q, m_mat[layout.n_eq :],
                     problem.rhs[layout.n_eq :], m_mat[: layout.n_eq],
                     problem.rhs[: layout.n_eq])
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            sol = solve_problem(qp, solver=self.name, **self._settings)
        for w in caught:
            _LOG.debug("qpsolvers: %s", w.message)
        status = str(sol.extras.get("status", "")) if sol.extras else ""
        iters = int(sol.extras.get("iterations", 0)) if sol.extras else 0
        ok = bool(sol.found) or status.endswith("AlmostSolved")
        z = None if sol.x is None else np.asarray(sol.x, dtype=float)
        obj = float(sol.obj) if sol.obj is not None else float("nan")
        return QPSolution(z, status, ok, iters, obj)
