"""QP backends of the LTV-MPC, one module per solver; :func:`make_backend` picks by config.

``MPCConfig(solver=...)`` selects one (``SOLVERS`` in ``mpc_config``); the MPC can also be
handed any object that follows :class:`~pmpc_offboard.algorithm.qp_backends.base.QPBackend`.
"""

from __future__ import annotations

from pmpc_offboard.algorithm.mpc_config import MPCConfig
from pmpc_offboard.algorithm.qp_backends.base import QPBackend, QPProblem, QPSolution

__all__ = ["QPBackend", "QPProblem", "QPSolution", "make_backend"]


def make_backend(cfg: MPCConfig) -> QPBackend:
    """Return a new backend for ``cfg.solver`` (its module is imported only then)."""
    if cfg.solver == "clarabel" and cfg.persistent_solver:
        from pmpc_offboard.algorithm.qp_backends.clarabel import ClarabelBackend

        return ClarabelBackend.from_config(cfg)
    if cfg.solver == "condensed_daqp":
        from pmpc_offboard.algorithm.qp_backends.condensed_daqp import CondensedDaqpBackend

        return CondensedDaqpBackend.from_config(cfg)
    if cfg.solver == "piqp":
        from pmpc_offboard.algorithm.qp_backends.piqp import PiqpBackend

        return PiqpBackend.from_config(cfg)
    from pmpc_offboard.algorithm.qp_backends.qpsolvers_backend import QpsolversBackend

    return QpsolversBackend.from_config(cfg)
