"""QP solver faults: the MPC's QP reported infeasible, failed, NaN, raising or over its budget.

:class:`FaultyQP` / :func:`inject_qp_faults` act on the MPC's QP (paper eq. 19–25, Alg. 2 step
3) by reaching into ``LinearTimeVaryingMPC``: its private persistent solver adapter
(``_persistent``) is wrapped in place and the ``predictive_control.solve_problem`` module global
(the qpsolvers path) is replaced; :meth:`FaultyQP.remove` restores both. This module is the only
place that patches the algorithm's solver: when the MPC takes its QP backend as a parameter,
a faulty backend replaces it. No clock except the optional ``SLOW`` delay, which calls an
injected ``sleep``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from enum import StrEnum
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pmpc_offboard.algorithm import predictive_control
from pmpc_offboard.algorithm.parallel_mpc import ParallelMPC
from pmpc_offboard.algorithm.predictive_control import LinearTimeVaryingMPC
from pmpc_offboard.errors import ConfigError
from pmpc_offboard.reliability.faults.clock import (
    FaultClock,
    FaultWindow,
    InjectedFault,
    as_windows,
)

FloatArray = NDArray[np.float64]


class QPFault(StrEnum):
    """How the MPC's QP (eq. 19–25) fails while active."""

    #: the solver reports the QP primal infeasible
    INFEASIBLE = "infeasible"
    #: the solver stops at its iteration limit
    FAILED = "failed"
    #: the solver returns a NaN solution with a 'Solved' status
    NAN = "nan"
    #: the solver raises
    RAISE = "raise"
    #: the solve takes ``delay_s`` longer (then reports 'MaxTime' if ``delay_s`` exceeds the
    #: MPC's ``solver_time_limit_s``, as Clarabel does, else the true result)
    SLOW = "slow"


_QP_STATUS = {
    QPFault.INFEASIBLE: "PrimalInfeasible",
    QPFault.FAILED: "MaxIterations",
    QPFault.NAN: "Solved",
}


class FaultyQP:
    """Injects QP faults into one ``LinearTimeVaryingMPC`` (both of its solver paths).

    The persistent Clarabel adapter is wrapped in place; the qpsolvers path (``persistent_solver
    =False``) is wrapped through the module's ``solve_problem``. :meth:`remove` restores both.
    ``faults_injected`` counts corrupted solves and ``solves`` all solves seen.
    """

    def __init__(
        self,
        mpc: LinearTimeVaryingMPC,
        clock: FaultClock,
        windows: FaultWindow | Sequence[FaultWindow],
        kind: QPFault | str,
        *,
        delay_s: float = 0.0,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        """Install the fault on ``mpc`` (see class docstring)."""
        if not (math.isfinite(delay_s) and delay_s >= 0):
            raise ConfigError(f"delay_s must be finite and >= 0, got {delay_s!r}")
        self.mpc = mpc
        self.clock = clock
        self.windows = as_windows(windows)
        self.kind = QPFault(kind)
        self.delay_s = float(delay_s)
        self._sleep = sleep
        self.faults_injected = 0
        self.solves = 0
        self._inner = mpc._persistent
        self._orig_solve_problem = predictive_control.solve_problem
        if self._inner is not None:
            mpc._persistent = self  # type: ignore[assignment]
        else:
            predictive_control.solve_problem = self._solve_problem  # type: ignore[assignment]

    def ensure_installed(self) -> None:
        """Re-wrap the MPC's adapter if it replaced it (it does after the solver raised)."""
        cur = self.mpc._persistent
        if self._inner is not None and cur is not self and cur is not None:
            self._inner = cur
            self.mpc._persistent = self  # type: ignore[assignment]

    def remove(self) -> None:
        """Restore the MPC's own solver."""
        if self._inner is not None and self.mpc._persistent is self:
            self.mpc._persistent = self._inner
        if predictive_control.solve_problem is self._solve_problem:
            predictive_control.solve_problem = self._orig_solve_problem

    def _budget_exceeded(self) -> bool:
        lim = self.mpc.config.solver_time_limit_s
        return lim is not None and self.delay_s > lim

    def load_constraints(self, layout: Any, m_data: FloatArray) -> None:
        """Pass the preparation's constraint data on to the wrapped solver (no fault here)."""
        assert self._inner is not None
        self._inner.load_constraints(layout, m_data)

    # persistent path: the _ClarabelQP.solve signature
    def solve(self, layout: Any, p_data: FloatArray, q: FloatArray, m_data: FloatArray,
              rhs: FloatArray) -> tuple[FloatArray | None, str, int, float]:
        """Return (z, status, iterations, objective) like ``_ClarabelQP.solve``, faulty if on."""
        self.solves += 1
        assert self._inner is not None
        if not self.clock.active(self.windows):
            return self._inner.solve(layout, p_data, q, m_data, rhs)
        self.faults_injected += 1
        if self.kind is QPFault.RAISE:
            raise InjectedFault(f"injected QP fault at t={self.clock.t_s:.3f} s")
        if self.kind is QPFault.SLOW:
            self._sleep(self.delay_s)
            z, status, iters, obj = self._inner.solve(layout, p_data, q, m_data, rhs)
            if self._budget_exceeded():
                return z, "MaxTime", iters, obj
            return z, status, iters, obj
        z, _, iters, obj = self._inner.solve(layout, p_data, q, m_data, rhs)
        if self.kind is QPFault.NAN:
            return np.full_like(z, math.nan) if z is not None else None, "Solved", iters, obj
        return z, _QP_STATUS[self.kind], iters, math.nan

    # qpsolvers path
    def _solve_problem(self, problem: Any, solver: str, **kw: Any) -> Any:
        self.solves += 1
        if not self.clock.active(self.windows):
            return self._orig_solve_problem(problem, solver=solver, **kw)
        self.faults_injected += 1
        if self.kind is QPFault.RAISE:
            raise InjectedFault(f"injected QP fault at t={self.clock.t_s:.3f} s")
        if self.kind is QPFault.SLOW:
            self._sleep(self.delay_s)
        sol = self._orig_solve_problem(problem, solver=solver, **kw)
        if self.kind is QPFault.SLOW and not self._budget_exceeded():
            return sol
        if self.kind is QPFault.NAN:
            sol.x = np.full_like(sol.x, math.nan) if sol.x is not None else None
            return sol
        sol.found = False
        sol.extras = {"status": "MaxTime" if self.kind is QPFault.SLOW
                      else _QP_STATUS[self.kind]}
        return sol


def inject_qp_faults(
    pmpc: ParallelMPC | LinearTimeVaryingMPC,
    clock: FaultClock,
    windows: FaultWindow | Sequence[FaultWindow],
    kind: QPFault | str,
    *,
    delay_s: float = 0.0,
    sleep: Callable[[float], None] = time.sleep,
) -> FaultyQP:
    """Install a :class:`FaultyQP` on a ParallelMPC's (or an LTV-MPC's) solver and return it."""
    mpc = pmpc.mpc if isinstance(pmpc, ParallelMPC) else pmpc
    return FaultyQP(mpc, clock, windows, kind, delay_s=delay_s, sleep=sleep)


@contextmanager
def qp_faults(
    pmpc: ParallelMPC | LinearTimeVaryingMPC,
    clock: FaultClock,
    windows: FaultWindow | Sequence[FaultWindow],
    kind: QPFault | str,
    **kw: Any,
) -> Iterator[FaultyQP]:
    """Context manager form of :func:`inject_qp_faults` (removed on exit)."""
    fq = inject_qp_faults(pmpc, clock, windows, kind, **kw)
    try:
        yield fq
    finally:
        fq.remove()
