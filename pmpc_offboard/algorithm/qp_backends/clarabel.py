"""Clarabel QP backend (the reference): one persistent interior-point solver updated in place.

The pattern of P and M is fixed per structural mask (``QPLayout.pattern_version``), so
successive solves only update the numeric data (``DefaultSolver.update``), which skips the set-up
(allocation, symbolic factorisation) that a fresh solver pays each time. Presolve is off and
structural zeros are kept, as Clarabel requires for data updates.
"""

from __future__ import annotations

from typing import Any, Final

import numpy as np
from numpy.typing import NDArray

from pmpc_offboard.algorithm.mpc_config import MPCConfig
from pmpc_offboard.algorithm.qp_backends.base import QPProblem, QPSolution
from pmpc_offboard.algorithm.qp_layout import QPLayout

FloatArray = NDArray[np.float64]

#: Clarabel statuses whose iterate is used
ACCEPTED: Final = frozenset({"Solved", "AlmostSolved"})


def clarabel_settings(cfg: MPCConfig) -> dict[str, Any]:
    """Return Clarabel's settings for an MPC configuration (iteration limit, tolerances, budget)."""
    settings: dict[str, Any] = {
        "max_iter": cfg.solver_max_iter,
        "tol_gap_abs": cfg.solver_tol,
        "tol_gap_rel": cfg.solver_tol,
        "tol_feas": cfg.solver_tol,
        # measured (tools/bench_mpc.py): explicit zeros of structured Jacobians dropped and
        # no iterative refinement of the KKT solves (it only polished digits below the 1e-5
        # tolerance: u0 moved by < 1e-7) cut the time per interior-point iteration
        "input_sparse_dropzeros": True,
        "iterative_refinement_enable": False,
    }
    if cfg.solver_time_limit_s is not None:
        settings["time_limit"] = cfg.solver_time_limit_s
    return settings


class ClarabelBackend:
    """A persistent Clarabel solver whose data are updated in place.

    Selected by ``MPCConfig(solver='clarabel', persistent_solver=True)`` (the default).
    """

    name = "clarabel"

    def __init__(self, settings: dict[str, Any]) -> None:
        """``settings``: Clarabel ``DefaultSettings`` fields (:func:`clarabel_settings`)."""
        self._settings = {k: v for k, v in settings.items() if k != "input_sparse_dropzeros"}
        self._solver: Any = None
        self._version = -1
        self._last_p: FloatArray | None = None
        #: the constraint data the solver holds (loaded ahead by ``load_constraints``)
        self._last_m: FloatArray | None = None

    @classmethod
    def from_config(cls, cfg: MPCConfig) -> ClarabelBackend:
        """Return the backend with the settings of ``cfg``."""
        return cls(clarabel_settings(cfg))

    def reset(self) -> None:
        """Drop the solver (the next solve builds a new one)."""
        self._solver = None
        self._version = -1
        self._last_p = None
        self._last_m = None

    def load_constraints(self, layout: QPLayout, m_data: FloatArray) -> None:
        """Give the solver the next QP's constraint matrix data now (the preparation phase).

        The next :meth:`solve` with this same array then updates only q, b (and P if changed).
        """
        if self._solver is not None and self._version == layout.pattern_version:
            self._solver.update(A=m_data)
            self._last_m = m_data

    def solve(self, problem: QPProblem) -> QPSolution:
        """Solve min ½zᵀPz + qᵀz s.t. M z (= | ≤) rhs; the status is Clarabel's."""
        import clarabel  # the adapter is the only place that knows the solver's own types

        layout, p_data, m_data = problem.layout, problem.p_data, problem.m_data
        if self._solver is None or self._version != layout.pattern_version:
            settings = clarabel.DefaultSettings()
            settings.verbose = False
            settings.presolve_enable = False
            settings.input_sparse_dropzeros = False
            for key, value in self._settings.items():
                setattr(settings, key, value)
            cones = [clarabel.ZeroConeT(layout.n_eq), clarabel.NonnegativeConeT(layout.n_ineq)]
            self._solver = clarabel.DefaultSolver(problem.p_matrix(), problem.q,
                                                  problem.m_matrix(), problem.rhs, cones,
                                                  settings)
            self._version = layout.pattern_version
        else:
            data: dict[str, FloatArray] = {"q": problem.q, "b": problem.rhs}
            if self._last_p is None or not np.array_equal(p_data, self._last_p):
                data["P"] = p_data  # (unchanged unless the terminal weight's yaw moved)
            if m_data is not self._last_m:
                data["A"] = m_data
            self._solver.update(**data)
        self._last_p = p_data
        self._last_m = m_data
        res = self._solver.solve()
        status = str(res.status)
        return QPSolution(np.asarray(res.x, dtype=float), status, status in ACCEPTED,
                          int(res.iterations), float(res.obj_val))
