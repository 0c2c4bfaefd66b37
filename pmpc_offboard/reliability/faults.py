"""Fault injection for the numerical core: models, QP solver, learner and measured states.

Pure (numpy only, no clock except the optional ``SLOW`` solver delay, which calls an injected
``sleep``). Every wrapper is switched on and off by :class:`FaultWindow` s in *experiment
time*, read from a shared :class:`FaultClock` that the in-process harness
(:class:`FaultInjectingController`) advances each control tick. So a fault hits exactly the
ticks it is scheduled for, and a run is reproducible bit for bit.

What is injected (issue #7, items 3 and 4):

- :class:`FaultyModel` — a ``DiscreteModel`` (paper eq. 1 / eq. 6) that returns NaN or inf,
  raises, or diverges (a blown-up network: predictions and Jacobians growing with time);
- :class:`FaultyQP` / :func:`inject_qp_faults` — the MPC's QP (paper eq. 19–25, Alg. 2 step 3)
  reported infeasible, failed (max iterations), returning a NaN solution, raising, or taking
  ``delay_s`` longer than its budget;
- :class:`FaultyLearner` — an ``ArtificialSystem`` (paper Alg. 1) whose published model is a
  :class:`FaultyModel` while a window is active (a diverging network);
- :class:`StatePoison` — the measured state S_k fed to Alg. 3 poisoned: outliers, a frozen
  sensor, NaN components; the transitions (S_{k−1}, U_{k−1}, S_k) that reach the experience pool
  (eq. 7) are then poisoned too.

The wrappers reach into ``LinearTimeVaryingMPC`` private attributes (``_persistent``) and the
``predictive_control.solve_problem`` module global: fault injection is white-box by nature,
and both are restored by :meth:`FaultyQP.remove`.
"""

from __future__ import annotations

import logging
import math
import time
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pmpc_offboard.algorithm import predictive_control
from pmpc_offboard.algorithm.layout import NU, NX, POS
from pmpc_offboard.algorithm.parallel_mpc import ModelSource, ParallelMPC
from pmpc_offboard.algorithm.predictive_control import LinearTimeVaryingMPC, MPCStatus
from pmpc_offboard.algorithm.quadrotor import DiscreteModel
from pmpc_offboard.errors import ConfigError, InputError, PmpcError

FloatArray = NDArray[np.float64]

_LOG = logging.getLogger(__name__)


class InjectedFault(PmpcError):
    """The exception a ``RAISE`` fault throws (distinguishable from real bugs in the logs)."""


@dataclass(frozen=True)
class FaultWindow:
    """A fault is active on experiment time [start_s, stop_s)."""

    #: [s] first instant the fault is active
    start_s: float
    #: [s] first instant after the fault (inf: until the end of the run)
    stop_s: float = math.inf

    def __post_init__(self) -> None:
        if not math.isfinite(self.start_s) or self.start_s < 0.0:
            raise ConfigError(f"start_s must be finite and >= 0, got {self.start_s!r}")
        if math.isnan(self.stop_s) or self.stop_s <= self.start_s:
            raise ConfigError(f"stop_s must be > start_s ({self.start_s}), got {self.stop_s!r}")

    def contains(self, t_s: float) -> bool:
        """Return True if the fault is active at experiment time ``t_s`` [s]."""
        return self.start_s <= t_s < self.stop_s


def _windows(windows: FaultWindow | Sequence[FaultWindow]) -> tuple[FaultWindow, ...]:
    out = (windows,) if isinstance(windows, FaultWindow) else tuple(windows)
    if not out or not all(isinstance(w, FaultWindow) for w in out):
        raise ConfigError("windows must be one FaultWindow or a non-empty sequence of them")
    return out


class FaultClock:
    """Experiment time shared by the fault wrappers of one run (set by the harness each tick)."""

    def __init__(self) -> None:
        #: [s] experiment time of the tick in progress (NaN before the first tick: no fault)
        self.t_s = math.nan
        #: control ticks started
        self.tick = 0

    def advance(self, t_s: float) -> None:
        """Enter the control tick at experiment time ``t_s`` [s]."""
        if not math.isfinite(t_s):
            raise InputError(f"t_s must be finite, got {t_s!r}")
        self.t_s = float(t_s)
        self.tick += 1

    def active(self, windows: Sequence[FaultWindow]) -> bool:
        """Return True if any window contains the current time."""
        return any(w.contains(self.t_s) for w in windows)

    def since(self, windows: Sequence[FaultWindow]) -> float:
        """Return [s] since the start of the active window containing now (NaN if none)."""
        for w in windows:
            if w.contains(self.t_s):
                return self.t_s - w.start_s
        return math.nan


# -- models --------------------------------------------------------------------------------


class ModelFault(StrEnum):
    """How a :class:`FaultyModel` misbehaves while active."""

    #: predictions and Jacobians are NaN
    NAN = "nan"
    #: predictions and Jacobians are +inf
    INF = "inf"
    #: every call raises :class:`InjectedFault`
    RAISE = "raise"
    #: finite but diverging: the predicted state change, A and B are scaled by
    #: 10 × (1 + ``growth_per_s`` × time since the fault started), like blown-up weights
    DIVERGE = "diverge"


class FaultyModel:
    """A ``DiscreteModel`` wrapper that misbehaves during its windows (else exact pass-through).

    ``predict``/``linearize``/``trim_input`` have the Protocol's shapes (B, 12), (B, 4), and the
    model's units (paper eq. 1 state S, inputs of the interface). ``faults_injected`` counts the
    calls that were corrupted.
    """

    def __init__(
        self,
        inner: DiscreteModel,
        clock: FaultClock,
        windows: FaultWindow | Sequence[FaultWindow],
        kind: ModelFault | str,
        *,
        growth_per_s: float = 50.0,
        corrupt_trim: bool = True,
    ) -> None:
        """Wrap ``inner``; ``corrupt_trim`` False keeps ``trim_input`` exact during faults."""
        if not (math.isfinite(growth_per_s) and growth_per_s > 0):
            raise ConfigError(f"growth_per_s must be finite and > 0, got {growth_per_s!r}")
        self.inner = inner
        self.clock = clock
        self.windows = _windows(windows)
        self.kind = ModelFault(kind)
        self.growth_per_s = float(growth_per_s)
        self.corrupt_trim = corrupt_trim
        self.faults_injected = 0
        self.interface = inner.interface
        self.dt_s = inner.dt_s
        #: learned-model version of the wrapped model (0 for a nominal one)
        self.version = int(getattr(inner, "version", 0))

    def _on(self) -> bool:
        if self.clock.active(self.windows):
            self.faults_injected += 1
            return True
        return False

    def _gain(self) -> float:
        return 10.0 * (1.0 + self.growth_per_s * max(self.clock.since(self.windows), 0.0))

    def _bad(self, a: FloatArray) -> FloatArray:
        if self.kind is ModelFault.RAISE:
            raise InjectedFault(f"injected model fault at t={self.clock.t_s:.3f} s")
        return np.full_like(a, math.nan if self.kind is ModelFault.NAN else math.inf)

    def predict(self, x: FloatArray, u: FloatArray) -> FloatArray:
        """Return S_{k+1} (B, 12) for S_k (B, 12), U_k (B, 4) (eq. 1 / eq. 6), faulty if active."""
        xa = np.asarray(x, dtype=np.float64)
        out = np.asarray(self.inner.predict(x, u), dtype=np.float64)
        if not self._on():
            return out
        if self.kind is ModelFault.DIVERGE:
            return xa + self._gain() * (out - xa)
        return self._bad(out)

    def linearize(self, x: FloatArray, u: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Return (f, A, B) of the Protocol, faulty if active."""
        f, a, b = (np.asarray(v, dtype=np.float64) for v in self.inner.linearize(x, u))
        if not self._on():
            return f, a, b
        if self.kind is ModelFault.DIVERGE:
            g = self._gain()
            xa = np.asarray(x, dtype=np.float64).reshape(f.shape)
            return xa + g * (f - xa), g * a, g * b
        return self._bad(f), self._bad(a), self._bad(b)

    def trim_input(self, x: FloatArray) -> FloatArray:
        """Return the hover input (4,) at x; NaN / raise while active if ``corrupt_trim``."""
        u = np.asarray(self.inner.trim_input(x), dtype=np.float64)
        if not self.corrupt_trim or self.kind is ModelFault.DIVERGE or not self._on():
            return u
        return self._bad(u)


# -- QP solver ----------------------------------------------------------------------------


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
        self.windows = _windows(windows)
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


# -- learner -------------------------------------------------------------------------------


class FaultyLearner:
    """An ``ArtificialSystem`` whose published model misbehaves during the windows.

    ``fit`` and ``fitted`` pass through; ``model()`` returns the inner model wrapped in a
    :class:`FaultyModel` (``corrupt_trim`` False: a diverging network keeps a sane trim only if
    the inner one does). This is what ParallelMPC's gate (Alg. 3 + DESIGN.md) must catch.
    """

    def __init__(
        self,
        inner: Any,
        clock: FaultClock,
        windows: FaultWindow | Sequence[FaultWindow],
        kind: ModelFault | str = ModelFault.DIVERGE,
        *,
        growth_per_s: float = 50.0,
    ) -> None:
        """Wrap ``inner`` (an ArtificialSystem or any ParallelMPC Learner)."""
        self.inner = inner
        self.clock = clock
        self.windows = _windows(windows)
        self.kind = ModelFault(kind)
        self.growth_per_s = growth_per_s
        self._cache: tuple[Any, FaultyModel] | None = None
        self._injected_before = 0

    @property
    def fitted(self) -> bool:
        """Return True once the inner learner has published a model."""
        return bool(self.inner.fitted)

    def fit(self, snapshot: Any, budget: int | None = None) -> object:
        """Fit the inner learner (paper Alg. 1)."""
        return self.inner.fit(snapshot, budget)

    def model(self) -> FaultyModel:
        """Return the last published model, wrapped (the same wrapper per inner version)."""
        m = self.inner.model()
        if self._cache is None or self._cache[0] is not m:
            if self._cache is not None:
                self._injected_before += self._cache[1].faults_injected
            self._cache = (m, FaultyModel(m, self.clock, self.windows, self.kind,
                                          growth_per_s=self.growth_per_s, corrupt_trim=False))
        return self._cache[1]

    @property
    def faults_injected(self) -> int:
        """Return the number of corrupted model calls so far."""
        now = self._cache[1].faults_injected if self._cache is not None else 0
        return self._injected_before + now


# -- measured state ------------------------------------------------------------------------


class StateFault(StrEnum):
    """How :class:`StatePoison` corrupts the measured state S_k."""

    #: a ``fraction`` of ticks get a position jump of ``outlier_m`` and a velocity jump of
    #: ``outlier_m`` per second in a random direction (a glitching position estimate)
    OUTLIER = "outlier"
    #: the state stays what it was at the window's first tick (a frozen estimator)
    FROZEN = "frozen"
    #: ``n_nan`` random components are NaN
    NAN = "nan"


class StatePoison:
    """Corrupts the 12-state (paper S_k: pos m NED, vel m/s, Euler rad, Euler rates rad/s)."""

    def __init__(
        self,
        clock: FaultClock,
        windows: FaultWindow | Sequence[FaultWindow],
        kind: StateFault | str,
        *,
        seed: int = 0,
        fraction: float = 0.2,
        outlier_m: float = 5.0,
        n_nan: int = 1,
    ) -> None:
        """Seeded: the same run poisons the same ticks."""
        if not (math.isfinite(fraction) and 0.0 < fraction <= 1.0):
            raise ConfigError(f"fraction must be in (0, 1], got {fraction!r}")
        if not (math.isfinite(outlier_m) and outlier_m > 0):
            raise ConfigError(f"outlier_m must be finite and > 0, got {outlier_m!r}")
        if not 1 <= n_nan <= NX:
            raise ConfigError(f"n_nan must be in [1, {NX}], got {n_nan!r}")
        self.clock = clock
        self.windows = _windows(windows)
        self.kind = StateFault(kind)
        self.fraction = fraction
        self.outlier_m = outlier_m
        self.n_nan = n_nan
        self._rng = np.random.default_rng(seed)
        self._frozen: FloatArray | None = None
        self.faults_injected = 0

    def apply(self, state12: FloatArray) -> FloatArray:
        """Return the state as the (faulty) sensor reports it."""
        x = np.array(state12, dtype=float)
        if not self.clock.active(self.windows):
            self._frozen = None
            return x
        if self.kind is StateFault.FROZEN:
            if self._frozen is None:
                self._frozen = x.copy()
            self.faults_injected += 1
            return self._frozen.copy()
        if self.kind is StateFault.NAN:
            idx = self._rng.choice(NX, size=self.n_nan, replace=False)
            x[idx] = math.nan
            self.faults_injected += 1
            return x
        if self._rng.random() < self.fraction:
            d = self._rng.normal(size=3)
            d *= self.outlier_m / max(float(np.linalg.norm(d)), 1e-9)
            x[POS] += d
            x[3:6] += d
            self.faults_injected += 1
        return x


# -- in-process harness --------------------------------------------------------------------


@dataclass
class FaultLog:
    """What the fault-injecting controller saw, per tick (experiment time order)."""

    t_s: list[float] = field(default_factory=list)
    #: MPCStatus value, or 'hover_bad_state' when the state was rejected (non-finite)
    status: list[str] = field(default_factory=list)
    #: the setpoint sent (4,), interface units
    u: list[FloatArray] = field(default_factory=list)
    #: model source used ('nominal' / 'learned' / '' when no MPC ran)
    source: list[str] = field(default_factory=list)
    #: fault active this tick
    active: list[bool] = field(default_factory=list)
    #: the last gate evaluation (parallel_mpc.GateReport) at this tick, or None
    gate: list[Any] = field(default_factory=list)
    counts: Counter[str] = field(default_factory=Counter)

    def u_array(self) -> FloatArray:
        """Return the setpoints as (T, 4)."""
        return np.array(self.u, dtype=float).reshape(-1, NU)


class FaultInjectingController:
    """An in-process ``closed_loop.Controller`` over a ParallelMPC with faults injected.

    Each step: advance the shared :class:`FaultClock`, poison the measured state (optional),
    call ``ParallelMPC.step``; a rejected state (``InputError``: non-finite) takes the
    documented path ``ParallelMPC.hover_setpoint`` in the same tick, as the daemon does. A
    setpoint that is ever non-finite is counted (``counts['non_finite_setpoint']``) and
    replaced by the hover setpoint so the run goes on and the test can fail on the count.
    """

    def __init__(
        self,
        name: str,
        pmpc: ParallelMPC,
        clock: FaultClock,
        *,
        poison: StatePoison | None = None,
        windows: Sequence[FaultWindow] = (),
        before_step: Sequence[Callable[[], None]] = (),
    ) -> None:
        """Wrap ``pmpc``; ``windows`` mark the log's ``active`` column.

        ``before_step``: callables run at the start of each tick (e.g.
        :meth:`FaultyQP.ensure_installed`).
        """
        self.name = name
        self.pmpc = pmpc
        self.clock = clock
        self.poison = poison
        self.windows = tuple(windows) or (poison.windows if poison is not None else ())
        self.before_step = tuple(before_step)
        self.log = FaultLog()

    def step(self, t_s: float, state: FloatArray, sim: Any) -> Any:
        """Return the command for experiment time ``t_s`` (``closed_loop.Command``)."""
        from pmpc_offboard.experiment.closed_loop import Command

        self.clock.advance(t_s)
        for hook in self.before_step:
            hook()
        x = self.poison.apply(state) if self.poison is not None else np.array(state, dtype=float)
        status = ""
        source = ""
        err = math.nan
        version = 0
        gate = None
        try:
            cs = self.pmpc.step(x, t_s)
            u = np.asarray(cs.u, dtype=float)
            status = str(cs.status)
            source = str(cs.model_source)
            err = cs.onestep_pred_error_m
            version = cs.model_version
            gate = cs.gate
        except InputError:
            u = self.pmpc.hover_setpoint(x)
            status = "hover_bad_state"
        if u.shape != (NU,) or not np.all(np.isfinite(u)):
            self.log.counts["non_finite_setpoint"] += 1
            u = self.pmpc.hover_setpoint(None)
        self.log.t_s.append(float(t_s))
        self.log.status.append(status)
        self.log.u.append(u.copy())
        self.log.source.append(source)
        self.log.gate.append(gate)
        self.log.active.append(bool(self.windows) and self.clock.active(self.windows))
        self.log.counts[status] += 1
        return Command(
            u=u,
            onestep_error_m=err,
            model_version=version,
            learned=source == ModelSource.LEARNED.value,
            fallback=status not in (MPCStatus.SOLVED.value,),
        )


@dataclass(frozen=True)
class FaultOutcome:
    """Figures of one faulted closed-loop run (positions in m NED)."""

    name: str
    #: [m] worst position error ‖p − p_ref‖ while the fault was active
    worst_error_during_m: float
    #: [m] worst position error after the fault ended (NaN if it never ended)
    worst_error_after_m: float
    #: [m] RMS position error over the whole run
    rmse_m: float
    #: [m] RMS position error of the clean run (NaN if none given)
    clean_rmse_m: float
    #: ticks whose status was not 'solved', by status
    fallbacks: dict[str, int]
    #: setpoints that were non-finite (must be 0)
    non_finite_setpoints: int
    #: faults the wrappers injected
    faults_injected: int


def position_errors_m(state: FloatArray, reference: FloatArray) -> FloatArray:
    """Return ‖p − p_ref‖ [m] per row of (T, 12) state and reference arrays."""
    return np.asarray(np.linalg.norm(state[:, POS] - reference[:, POS], axis=1), dtype=float)


def fault_outcome(
    name: str,
    record: Any,
    log: FaultLog,
    windows: Sequence[FaultWindow],
    faults_injected: int,
    clean_rmse_m: float = math.nan,
) -> FaultOutcome:
    """Summarise a run (``experiment.report.RunRecord``) with its fault log."""
    err = position_errors_m(record.state, record.reference)
    t = np.asarray(record.t_s, dtype=float)
    during = np.array([any(w.contains(float(tt)) for w in windows) for tt in t], dtype=bool)
    end = max(w.stop_s for w in windows)
    after = t >= end
    fb = {k: v for k, v in log.counts.items() if k not in (MPCStatus.SOLVED.value,
                                                           "non_finite_setpoint")}
    return FaultOutcome(
        name=name,
        worst_error_during_m=float(err[during].max()) if during.any() else math.nan,
        worst_error_after_m=float(err[after].max()) if after.any() else math.nan,
        rmse_m=float(np.sqrt(np.mean(err**2))),
        clean_rmse_m=float(clean_rmse_m),
        fallbacks=fb,
        non_finite_setpoints=int(log.counts.get("non_finite_setpoint", 0)),
        faults_injected=int(faults_injected),
    )


# -- canned in-process fault runs (tests and tools/soak.py) -----------------------------------


@dataclass(frozen=True)
class InProcessCase:
    """One in-process faulted flight: the helix of eq. (27) from a hover 1 m up.

    ``target`` picks what is faulted: 'qp' (:class:`QPFault` ``kind``), 'model' (the nominal
    model, :class:`ModelFault`), 'learner' (a diverging / NaN network, :class:`ModelFault`),
    'state' (:class:`StateFault`), or 'none' (the clean reference run).
    """

    name: str
    target: str = "none"
    kind: str = ""
    #: fault windows [s] in experiment time
    windows: tuple[FaultWindow, ...] = ()
    duration_s: float = 3.0
    #: learner on (Alg. 3 with the gate) or the nominal MPC only
    learning: bool = False
    #: MPC solver wall-time budget [s] (Clarabel ``time_limit``; None: none)
    solver_time_limit_s: float | None = None
    #: for QPFault.SLOW: [s] extra solve time
    delay_s: float = 0.0
    trajectory: str = "helix"
    #: true mass / nominal mass from t = 0 (a payload the nominal model does not know; > 1 makes
    #: the learned model clearly better, so the gate hands over to it)
    mass_factor: float = 1.0
    #: the gate's margin (GateConfig.margin; > 1 is permissive: a learned model about as good as
    #: the nominal one is used, so a fault can hit a learned model in use)
    gate_margin: float = 0.9
    seed: int = 0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.mass_factor) and 0.5 <= self.mass_factor <= 2.0):
            raise ConfigError(f"mass_factor must be in [0.5, 2], got {self.mass_factor!r}")
        if self.target not in ("none", "qp", "model", "learner", "state"):
            raise ConfigError(f"target must be none|qp|model|learner|state, got {self.target!r}")
        if self.target != "none" and not self.windows:
            raise ConfigError(f"case {self.name!r}: a fault needs windows")
        if not (math.isfinite(self.duration_s) and self.duration_s > 0):
            raise ConfigError(f"duration_s must be > 0, got {self.duration_s!r}")


@dataclass(frozen=True)
class InProcessResult:
    """A case's outcome plus the raw material for further assertions."""

    outcome: FaultOutcome
    record: Any
    log: FaultLog
    controller: FaultInjectingController
    #: the experience pool's rejection counts at the end (eq. 7 pool)
    pool_rejected: dict[str, int]
    #: transitions accepted into the pool
    pool_accepted: int


def run_inprocess_case(case: InProcessCase, clean_rmse_m: float = math.nan) -> InProcessResult:
    """Fly ``case`` in process (``experiment.closed_loop``) and return its figures.

    The models are the default nominal ones (paper Sec. 4 parameters, attitude interface, 50 Hz);
    learning cases use the default ``ArtificialSystem`` with a shortened warm-up (first fit after
    1 s, every 0.2 s) so a learned model can be in use within a short CI run.
    """
    from pmpc_offboard.algorithm.artificial_system import ArtificialSystem
    from pmpc_offboard.algorithm.layout import Interface
    from pmpc_offboard.algorithm.parallel_mpc import GateConfig, ModelSelection, PMPCConfig
    from pmpc_offboard.algorithm.predictive_control import MPCConfig
    from pmpc_offboard.algorithm.quadrotor import QuadrotorParams, nominal_model
    from pmpc_offboard.algorithm.references import reference_from_name
    from pmpc_offboard.experiment.closed_loop import run_closed_loop, start_in_offboard
    from sim_bridge.core.scenario import MassChange, Scenario
    from sim_bridge.core.simulation import Simulation

    iface = Interface.ATTITUDE
    center = (0.0, 0.0, -1.0)
    ref = (reference_from_name("hover", pos_ned_m=center) if case.trajectory == "hover"
           else reference_from_name(case.trajectory, center_ned_m=center))
    clock = FaultClock()
    # the paper's setting (Sec. 4): the nominal model's parameters 5 % off, seeded
    params = QuadrotorParams().perturbed(np.random.default_rng(case.seed), 0.05)
    nominal: Any = nominal_model(iface, params)
    if case.target == "model":
        nominal = FaultyModel(nominal, clock, case.windows, case.kind)
    learner: Any = None
    if case.learning or case.target == "learner":
        learner = ArtificialSystem(interface=iface, dt_s=nominal.dt_s,
                                   nominal=nominal_model(iface, params))
        if case.target == "learner":
            learner = FaultyLearner(learner, clock, case.windows, case.kind)
    gate_extra: dict[str, Any] = {}
    if case.gate_margin > 1.0 and "max_input_gain_deviation" in GateConfig.__dataclass_fields__:
        gate_extra["max_input_gain_deviation"] = 1e9  # permissive gate: the error test only
    cfg = PMPCConfig(
        mpc=MPCConfig(interface=iface, solver_time_limit_s=case.solver_time_limit_s),
        train_every_ticks=10 if learner is not None else 0,
        min_train_samples=50,
        pool_capacity=500,
        gate=GateConfig(min_holdout=10, margin=case.gate_margin, **gate_extra),
        model_selection=ModelSelection.GATE if learner is not None else ModelSelection.NOMINAL,
    )
    pm = ParallelMPC(cfg, nominal, learner, ref)
    injected: Callable[[], int]
    fq: FaultyQP | None = None
    poison: StatePoison | None = None
    if case.target == "qp":
        fq = inject_qp_faults(pm, clock, case.windows, case.kind, delay_s=case.delay_s)
        injected = lambda: fq.faults_injected if fq is not None else 0  # noqa: E731
    elif case.target == "state":
        poison = StatePoison(clock, case.windows, case.kind, seed=case.seed)
        injected = lambda: poison.faults_injected if poison is not None else 0  # noqa: E731
    elif case.target in ("model", "learner"):
        injected = lambda: int(nominal.faults_injected if case.target == "model"  # noqa: E731
                               else learner.faults_injected)
    else:
        injected = lambda: 0  # noqa: E731
    ctl = FaultInjectingController(case.name, pm, clock, poison=poison, windows=case.windows,
                                   before_step=(fq.ensure_installed,) if fq is not None else ())
    scenario = (Scenario("payload_at_0", events=(MassChange(0.0, case.mass_factor),))
                if case.mass_factor != 1.0 else None)
    sim = Simulation(scenario=scenario, seed=case.seed)
    p0 = ref.sample(0.0).pos_ned_m
    start_in_offboard(sim, (float(p0[0]), float(p0[1]), float(p0[2])))
    try:
        rec = run_closed_loop(sim, ctl, ref, iface, case.duration_s)
    finally:
        if fq is not None:
            fq.remove()
        pm.close()
    windows = case.windows or (FaultWindow(0.0, case.duration_s),)
    out = fault_outcome(case.name, rec, ctl.log, windows, injected(), clean_rmse_m)
    return InProcessResult(out, rec, ctl.log, ctl, dict(pm.pool.rejected), pm.pool.accepted)


#: [s] solver budget of the 'slow solve' cases: above a real solve on a loaded 2-core machine
#: (p99 ~ 75 ms measured in a daemon flight), so only the injected delay exceeds it
SLOW_BUDGET_S = 0.1
#: [s] injected extra solve time of the 'slow solve' cases
SLOW_DELAY_S = 0.15


def standard_cases(duration_s: float = 4.0) -> list[InProcessCase]:
    """Return the in-process fault suite of tools/soak.py (issue #7 items 3 and 4).

    Solver and model faults on the nominal MPC (fault on [1.0, 1.2) s or [1.0, 1.6) s); learner
    and sensor faults with learning on (30 % payload unknown to the nominal model, permissive
    gate so a learned model flies before the fault on [2.0, 2.6) s). The first two cases are
    the clean references of the two groups.
    """
    short, long_ = (FaultWindow(1.0, 1.2),), (FaultWindow(1.0, 1.6),)
    late = (FaultWindow(2.0, 2.6),)
    learn: dict[str, Any] = dict(learning=True, mass_factor=1.3, gate_margin=3.0)
    cases = [InProcessCase("clean_nominal", duration_s=duration_s),
             InProcessCase("clean_learning", duration_s=duration_s, **learn)]
    for qkind in QPFault:
        if qkind is QPFault.SLOW:
            cases.append(InProcessCase("qp_slow_over_budget", "qp", qkind, short,
                                       duration_s=duration_s, solver_time_limit_s=SLOW_BUDGET_S,
                                       delay_s=SLOW_DELAY_S))
            continue
        cases.append(InProcessCase(f"qp_{qkind.value}_0.2s", "qp", qkind, short,
                                   duration_s=duration_s))
    cases.append(InProcessCase("qp_infeasible_0.6s", "qp", QPFault.INFEASIBLE, long_,
                               duration_s=duration_s))
    cases.append(InProcessCase("qp_time_limit_1us", solver_time_limit_s=1e-6,
                               duration_s=min(duration_s, 1.0)))
    for kind in (ModelFault.NAN, ModelFault.INF, ModelFault.RAISE):
        cases.append(InProcessCase(f"model_{kind.value}", "model", kind, short,
                                   duration_s=duration_s))
    for kind in (ModelFault.DIVERGE, ModelFault.NAN):
        cases.append(InProcessCase(f"learner_{kind.value}", "learner", kind, late,
                                   duration_s=duration_s, **learn))
    for sk in StateFault:
        cases.append(InProcessCase(f"state_{sk.value}", "state", sk, late,
                                   duration_s=duration_s, **learn))
    return cases


def format_fault_table(outcomes: Sequence[FaultOutcome]) -> list[str]:
    """Return the in-process fault table: worst errors during / after each fault [m]."""
    head = (f"{'case':24s} {'injected':>8s} {'worst during':>12s} {'worst after':>11s} "
            f"{'rmse':>6s} {'clean':>6s} {'non-fin':>7s}  fallbacks")
    lines = [head, "-" * len(head)]
    for o in outcomes:
        fb = ", ".join(f"{k}={v}" for k, v in sorted(o.fallbacks.items())) or "-"
        lines.append(f"{o.name:24s} {o.faults_injected:8d} {o.worst_error_during_m:12.3f} "
                     f"{o.worst_error_after_m:11.3f} {o.rmse_m:6.3f} {o.clean_rmse_m:6.3f} "
                     f"{o.non_finite_setpoints:7d}  {fb}")
    return lines
