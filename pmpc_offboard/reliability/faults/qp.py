"""QP solver faults: the MPC's QP reported infeasible, failed, NaN, raising or over its budget.

:class:`FaultyQPBackend` is a QP backend (``algorithm.qp_backends.base.QPBackend``) that wraps
the real one and corrupts its answers while a fault window is active (paper eq. 19–25, Alg. 2
step 3); it is handed to the MPC like any backend (``LinearTimeVaryingMPC(backend=...)``,
``ParallelMPC(..., qp_backend=...)``), so nothing in the algorithm is patched. No clock except the
optional ``SLOW`` delay, which calls an injected ``sleep``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from enum import StrEnum

import numpy as np
from numpy.typing import NDArray

from pmpc_offboard.algorithm.mpc_config import MPCConfig
from pmpc_offboard.algorithm.qp_backends import QPBackend, QPProblem, QPSolution, make_backend
from pmpc_offboard.algorithm.qp_layout import QPLayout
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


class FaultyQPBackend:
    """A QP backend that corrupts the wrapped backend's answers inside the fault windows.

    ``faults_injected`` counts corrupted solves and ``solves`` all solves seen.
    """

    def __init__(
        self,
        inner: QPBackend,
        clock: FaultClock,
        windows: FaultWindow | Sequence[FaultWindow],
        kind: QPFault | str,
        *,
        delay_s: float = 0.0,
        time_limit_s: float | None = None,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        """Wrap ``inner``; ``time_limit_s`` is the MPC's solver budget (for ``SLOW``)."""
        if not (math.isfinite(delay_s) and delay_s >= 0):
            raise ConfigError(f"delay_s must be finite and >= 0, got {delay_s!r}")
        self.inner = inner
        self.name = f"faulty_{inner.name}"
        self.clock = clock
        self.windows = as_windows(windows)
        self.kind = QPFault(kind)
        self.delay_s = float(delay_s)
        self.time_limit_s = time_limit_s
        self._sleep = sleep
        self.faults_injected = 0
        self.solves = 0

    def _budget_exceeded(self) -> bool:
        lim = self.time_limit_s
        return lim is not None and self.delay_s > lim

    def reset(self) -> None:
        """Reset the wrapped backend (the MPC does after a raise)."""
        self.inner.reset()

    def load_constraints(self, layout: QPLayout, m_data: FloatArray) -> None:
        """Pass the preparation's constraint data on to the wrapped backend (no fault here)."""
        self.inner.load_constraints(layout, m_data)

    def solve(self, problem: QPProblem) -> QPSolution:
        """Return the wrapped backend's solution, corrupted while a window is active."""
        self.solves += 1
        if not self.clock.active(self.windows):
            return self.inner.solve(problem)
        self.faults_injected += 1
        if self.kind is QPFault.RAISE:
            raise InjectedFault(f"injected QP fault at t={self.clock.t_s:.3f} s")
        if self.kind is QPFault.SLOW:
            self._sleep(self.delay_s)
            sol = self.inner.solve(problem)
            if self._budget_exceeded():
                return QPSolution(sol.z, "MaxTime", False, sol.iterations, sol.objective)
            return sol
        sol = self.inner.solve(problem)
        if self.kind is QPFault.NAN:
            z = np.full_like(sol.z, math.nan) if sol.z is not None else None
            return QPSolution(z, "Solved", True, sol.iterations, sol.objective)
        return QPSolution(sol.z, _QP_STATUS[self.kind], False, sol.iterations, math.nan)


def faulty_backend(
    config: MPCConfig,
    clock: FaultClock,
    windows: FaultWindow | Sequence[FaultWindow],
    kind: QPFault | str,
    *,
    delay_s: float = 0.0,
    sleep: Callable[[float], None] = time.sleep,
) -> FaultyQPBackend:
    """Return a :class:`FaultyQPBackend` around the backend ``config`` selects."""
    return FaultyQPBackend(make_backend(config), clock, windows, kind, delay_s=delay_s,
                           time_limit_s=config.solver_time_limit_s, sleep=sleep)
