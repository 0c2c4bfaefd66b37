"""Fresh-solve QP backend through qpsolvers (``solve_problem``): any solver it reaches, no state.

Used for ``MPCConfig(solver='clarabel', persistent_solver=False)`` and the benchmark candidates
OSQP, ProxQP, HiGHS and DAQP; each solve builds the solver afresh from the sparse QP (paper
eq. 19–25), warm-started from the shifted plan where the solver takes a primal guess.
"""

from __future__ import annotations

import logging
import math
import warnings
from collections.abc import Callable
from typing import Any, Final

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from pmpc_offboard.algorithm.mpc_config import MPCConfig
from pmpc_offboard.algorithm.qp_backends.base import QPProblem, QPSolution
from pmpc_offboard.algorithm.qp_backends.clarabel import clarabel_settings
from pmpc_offboard.algorithm.qp_layout import QPLayout
from pmpc_offboard.errors import ConfigError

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


def proxqp_settings(cfg: MPCConfig) -> dict[str, Any]:
    """Return ProxQP's settings: ``solver_tol`` as its absolute tolerance, no relative one."""
    return {"eps_abs": cfg.solver_tol, "eps_rel": 0.0, "max_iter": max(cfg.solver_max_iter, 1000)}


def highs_settings(cfg: MPCConfig) -> dict[str, Any]:
    """Return HiGHS's settings: ``solver_tol`` as its primal and dual feasibility tolerances."""
    settings: dict[str, Any] = {"primal_feasibility_tolerance": cfg.solver_tol,
                                "dual_feasibility_tolerance": cfg.solver_tol}
    if cfg.solver_time_limit_s is not None:
        settings["time_limit"] = cfg.solver_time_limit_s
    return settings


def daqp_settings(cfg: MPCConfig) -> dict[str, Any]:
    """Return DAQP's settings: ``solver_tol`` as its primal tolerance.

    (An active-set solver: its solution is exact for the active set it finds.)
    """
    return {"primal_tol": cfg.solver_tol}


_SETTINGS: Final[dict[str, Callable[[MPCConfig], dict[str, Any]]]] = {
    "clarabel": clarabel_settings,
    "osqp": osqp_settings,
    "proxqp": proxqp_settings,
    "highs": highs_settings,
    "daqp": daqp_settings,
}
#: the solvers that enforce ``solver_time_limit_s``
_TIME_LIMITED: Final = frozenset({"clarabel", "osqp", "highs"})
#: the solvers that take a primal warm start (``initvals``: the shifted plan)
_WARM_STARTED: Final = frozenset({"osqp", "proxqp", "daqp"})


class QpsolversBackend:
    """Solves each QP afresh with ``qpsolvers.solve_problem(..., solver=name, **settings)``."""

    def __init__(self, solver: str, settings: dict[str, Any]) -> None:
        """``solver``: a qpsolvers solver name; ``settings``: passed to it as keywords."""
        self.name = solver
        self._settings = dict(settings)

    @classmethod
    def from_config(cls, cfg: MPCConfig) -> QpsolversBackend:
        """Return the backend of ``cfg.solver`` with its settings.

        ``solver_tol`` is the solver's own tolerance; ``solver_time_limit_s`` is allowed only
        where the solver enforces one.
        """
        if cfg.solver in _SETTINGS:
            settings = _SETTINGS[cfg.solver](cfg)
        else:
            raise ConfigError(f"solver {cfg.solver!r} is not reachable through qpsolvers here")
        if cfg.solver_time_limit_s is not None and cfg.solver not in _TIME_LIMITED:
            raise ConfigError(f"solver {cfg.solver!r} has no time limit: solver_time_limit_s "
                              "must be None")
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
        p_upper = problem.p_matrix()
        # qpsolvers takes the full symmetric P (Clarabel and OSQP read its upper triangle, the
        # dense solvers all of it)
        p_full = (p_upper + sp.triu(p_upper, 1).T).tocsc()
        qp = Problem(p_full, problem.q, m_mat[layout.n_eq :],
                     problem.rhs[layout.n_eq :], m_mat[: layout.n_eq],
                     problem.rhs[: layout.n_eq])
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            init = problem.z_guess if self.name in _WARM_STARTED else None
            sol = solve_problem(qp, solver=self.name, initvals=init, **self._settings)
        for w in caught:
            _LOG.debug("qpsolvers: %s", w.message)
        status = str(sol.extras.get("status", "")) if sol.extras else ""
        iters = int(sol.extras.get("iterations", 0)) if sol.extras else 0
        ok = bool(sol.found) or status.endswith("AlmostSolved")
        z = None if sol.x is None else np.asarray(sol.x, dtype=float)
        obj = problem.objective(z) if z is not None and np.all(np.isfinite(z)) else math.nan
        return QPSolution(z, status, ok, iters, obj)
