"""Predictive experiments (paper Sec. 3.3, eq. 19–25, Alg. 2): a linear time-varying MPC.

Each :meth:`LinearTimeVaryingMPC.solve` is one real-time iteration (RTI) of sequential quadratic
programming:

1. linearise the model (the artificial system, eq. 19) along the previous solution shifted by one
   step (:mod:`~pmpc_offboard.algorithm.mpc_plan`): one batched ``model.linearize`` call on the
   N points (x̄_k, ū_k), k = 0..N−1;
2. build the QP of :mod:`~pmpc_offboard.algorithm.qp_layout`
   (:mod:`~pmpc_offboard.algorithm.qp_assembly`: the cost (20)–(21), the
   linearised dynamics, the hard input bounds (23), the soft velocity and Euler-rate limits
   (24)–(25) and the soft altitude floor), with e_k = x_k − S^d_k (angles wrapped about the
   linearisation point). This is the cost (20)–(21) with two documented changes
   (docs/design.md): the input term penalises the deviation from the trim (hover) input plus the
   input rate, not U itself (which would penalise the thrust needed to hover), and the tracking
   sum runs over the predicted states x_1..x_N (e_0 is fixed by the measured state and does not
   change the minimiser). The L1 slack weight ρ₁ is an exact penalty (larger than the
   multipliers of the hard-constrained problem when that is feasible), so the soft constraints
   hold exactly whenever they can, and every QP is feasible. The altitude floor
   (``altitude_floor_m``, not in the paper) is a product safety constraint with its own, larger
   exact penalty, so the plan gives up the limits (24)–(25) before it gives up height: every
   predicted state lies at least h_floor above the local origin (the take-off ground), and,
   descending at ẑ (NED down velocity), at least τ_f ẑ higher (``floor_time_margin_s``;
   climbing, up to τ_f |ẑ| lower): the plan of a biased model (a nominal model after a payload
   pick-up believes the hover thrust decelerates a descent) reaches the floor with the speed it
   can still shed;
3. solve it with the QP backend (:mod:`~pmpc_offboard.algorithm.qp_backends`, chosen by
   ``MPCConfig.solver`` or passed in) and apply the first input (Alg. 2 step 6). The pattern of
   the dynamics rows follows the model's structural Jacobian sparsity (probed per model and
   widened whenever an entry outside it is non-zero, so the QP stays exact).

The horizon is short (N = 20 steps of 20 ms = 0.4 s) for the rate-limited rotational dynamics,
so the default terminal cost on e_N is the infinite-horizon LQ cost-to-go
(:mod:`~pmpc_offboard.algorithm.terminal_cost`). Optional further SQP iterations re-linearise
about the new plan. When the QP fails, the shifted previous plan is used
(``FALLBACK_PREVIOUS``); when that is exhausted or absent, a hover input (``FALLBACK_HOVER``). A
setpoint is never NaN. The preparation/feedback split of the real-time iteration is
:meth:`LinearTimeVaryingMPC.prepare_next` and :meth:`LinearTimeVaryingMPC.solve`
(:mod:`~pmpc_offboard.algorithm.rti`).

Timings are the one wall-clock reading in the numerical core: they come from a ``time_fn`` injected
by the caller (default ``time.perf_counter``), are reported as data and never steer control flow.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pmpc_offboard.algorithm.layout import NU, NX, YAW
from pmpc_offboard.algorithm.mpc_config import MPCConfig
from pmpc_offboard.algorithm.mpc_plan import StoredPlan
from pmpc_offboard.algorithm.mpc_result import MPCResult, MPCStatus
from pmpc_offboard.algorithm.qp_assembly import QPAssembler
from pmpc_offboard.algorithm.qp_backends import QPBackend, QPProblem, make_backend
from pmpc_offboard.algorithm.qp_layout import SOFT_INDICES
from pmpc_offboard.algorithm.quadrotor import DiscreteModel
from pmpc_offboard.algorithm.rti import (
    Preparation,
    PreparedModel,
    model_key,
    state_deviation,
    within_rti_tolerance,
)

FloatArray = NDArray[np.float64]

_LOG = logging.getLogger(__name__)


class LinearTimeVaryingMPC:
    """LTV-MPC over N steps solved by RTI/SQP with a QP backend (paper eq. 19–25, Alg. 2).

    Stateful only in the warm start: it keeps the last plan to linearise about (shifted) and to
    fall back on (:class:`~pmpc_offboard.algorithm.mpc_plan.StoredPlan`); the QP of each step is
    built by a :class:`~pmpc_offboard.algorithm.qp_assembly.QPAssembler`. Not thread-safe; one
    instance per control loop.
    """

    def __init__(
        self,
        config: MPCConfig | None = None,
        time_fn: Callable[[], float] = time.perf_counter,
        backend: QPBackend | None = None,
    ) -> None:
        """``backend``: the QP solver (None: :func:`qp_backends.make_backend` of the config)."""
        self.config = config if config is not None else MPCConfig()
        self._time_fn = time_fn
        self._assembly = QPAssembler(self.config)
        self._plan = StoredPlan(self.config.horizon, self.config.interface)
        self._backend: QPBackend = backend if backend is not None else make_backend(self.config)
        #: the next step's preparation phase (:meth:`prepare_next`), if any
        self._prepared: Preparation | None = None
        #: preparations made but not used (model, plan or pattern changed): those steps
        #: linearised the whole horizon
        self.preparations_unused = 0
        #: prepared steps whose measured state lay beyond ``RTI_TOLERANCE`` of the prediction:
        #: only their first stage was linearised again (:meth:`_refresh_first_stage`)
        self.first_stage_refreshes = 0

    def prepare(self, model: DiscreteModel) -> PreparedModel:
        """Compute what a solve needs per model, away from the control tick.

        The 'lqr' terminal weight (a DARE) and the Jacobian sparsity probe cost a few ms each
        time the MPC meets a model it has not planned with; a learner publishing a new version
        every few ticks would put that on the tick. This reads only the configuration (safe to
        call from the learner's thread); hand the result to :meth:`adopt` on the control thread.
        """
        return self._assembly.prepare(model)

    def adopt(self, prepared: PreparedModel) -> None:
        """Install a :meth:`prepare` result (control thread; cheap: caches and a mask union)."""
        self._assembly.adopt(prepared)

    def terminal_weight(self, model: DiscreteModel, yaw_rad: float) -> FloatArray:
        """Return the terminal weight (12, 12) on e_N for a model at reference yaw (rad).

        'lqr': P(ψ) = Tᵀ P0 T with T rotating the north/east position and velocity errors by
        −ψ (the models are yaw-equivariant); P0 is cached per model.
        """
        return self._assembly.terminal_weight(model, yaw_rad)

    def hover_input(self, x0: FloatArray, model: DiscreteModel) -> FloatArray:
        """Return the model's trim input at x0, clipped to the bounds (nominal if not finite)."""
        return self._assembly.hover_input(x0, model)

    @property
    def horizon(self) -> int:
        """Return the horizon N."""
        return self.config.horizon

    @property
    def backend(self) -> QPBackend:
        """Return the QP backend this MPC solves with."""
        return self._backend

    def reset(self) -> None:
        """Forget the stored plan (next solve starts cold from the trim input)."""
        self._plan.reset()
        self._prepared = None

    def last_plan(self) -> FloatArray | None:
        """Return the states x_0..x_N (N+1, 12) of the plan the last solve made, or None.

        None when there is none or the last step fell back (the plan is then a shifted one).
        """
        return self._plan.last()

    def predicted_state(self) -> FloatArray | None:
        """Return the state (12,) the last plan predicts one step on (x_1), or None."""
        plan = self.last_plan()
        return None if plan is None else np.asarray(plan[1]).copy()

    def prepare_next(self, x0_pred: ArrayLike, model: DiscreteModel) -> bool:
        """Run the preparation phase of the next step (real-time iteration, Alg. 2 steps 3–4).

        Linearise ``model`` (eq. 19) about the stored plan shifted by one step, starting from
        the predicted initial state ``x0_pred`` (12,) (usually :meth:`predicted_state`), and
        build the constraint data, so the next :meth:`solve` with this model only completes
        and solves the QP once the state is measured. Call it after the setpoint went out;
        returns False (nothing prepared: the next solve linearises itself) without a plan to
        shift or when the model fails. A preparation is used only by the next solve, with the
        same model and plan.
        """
        self._prepared = None
        if not self._plan.exists:
            return False
        x = np.asarray(x0_pred, dtype=float)
        if x.shape != (NX,) or not np.all(np.isfinite(x)):
            return False
        t0 = self._time_fn()
        try:
            x_bar, u_bar = self._initial_guess(x, model)
        except Exception:
            _LOG.exception("preparation: initial guess failed (the next step linearises)")
            return False
        lin = self._assembly.linearize(model, x_bar, u_bar)
        if lin is None:
            return False
        f, a, b = lin
        m_data, beq = self._assembly.structure(model, x_bar, u_bar, a, b)
        self._backend.load_constraints(self._assembly.qp, m_data)
        self._prepared = Preparation(
            model_key(model), self._plan.serial, self._assembly.qp.pattern_version, x_bar, u_bar,
            f, a, b, m_data, beq, self._time_fn() - t0,
        )
        return True

    def _take_preparation(
        self, model: DiscreteModel, x0: FloatArray
    ) -> tuple[Preparation | None, float | None]:
        """Return (the preparation if it was made for this solve, [s] its first-stage refresh).

        Made for it: same model, plan and pattern. A measured state x0 beyond
        ``RTI_TOLERANCE`` of the predicted one gets its first stage linearised again (the
        time it took; None: not refreshed).
        """
        prep, self._prepared = self._prepared, None
        if prep is None:
            return None, None
        if (
            prep.plan_serial != self._plan.serial
            or prep.pattern_version != self._assembly.qp.pattern_version
            or prep.key != model_key(model)
        ):
            self.preparations_unused += 1
            return None, None
        if within_rti_tolerance(state_deviation(x0, prep.x_bar[0])):
            return prep, None
        t0 = self._time_fn()
        refreshed = self._refresh_first_stage(model, x0, prep)
        if refreshed is None:
            self.preparations_unused += 1
            return None, None
        self.first_stage_refreshes += 1
        return refreshed, self._time_fn() - t0

    def _refresh_first_stage(
        self, model: DiscreteModel, x0: FloatArray, prep: Preparation
    ) -> Preparation | None:
        """Return the preparation with stage 0 of eq. (19) linearised at the measured x0.

        The later stages stay linearised at the shifted plan, the points a cold step (whose
        initial guess is the same shifted plan from x0) linearises them at: the QP is the cold
        step's but for the wrap of the angles, for one model evaluation instead of N. None if
        the model fails there (the step then linearises itself).
        """
        lin = self._assembly.linearize(model, x0[None], prep.u_bar[:1])
        if lin is None:
            return None
        f, a, b = prep.f.copy(), prep.a.copy(), prep.b.copy()
        f[0], a[0], b[0] = lin[0][0], lin[1][0], lin[2][0]
        x_bar = prep.x_bar.copy()
        x_bar[0] = x0
        m_data, beq = self._assembly.structure(model, x_bar, prep.u_bar, a, b)
        return replace(prep, pattern_version=self._assembly.qp.pattern_version, x_bar=x_bar,
                       f=f, a=a, b=b, m_data=m_data, beq_jac=beq)

    def _initial_guess(
        self, x0: FloatArray, model: DiscreteModel
    ) -> tuple[FloatArray, FloatArray]:
        """Return the linearisation trajectory (x̄ (N,12), ū (N,4)): the shifted plan, else trim."""
        shifted = self._plan.shifted(x0)
        if shifted is not None:
            return shifted
        n = self.config.horizon
        u_trim = self.hover_input(x0, model)
        u_bar = np.tile(u_trim, (n, 1))
        x_bar = np.empty((n, NX))
        x_bar[0] = x0
        xk = x0[None]
        for k in range(1, n):
            xk = np.asarray(model.predict(xk, u_trim[None]), dtype=float).reshape(1, NX)
            x_bar[k] = xk[0]
        return x_bar, u_bar

    def _solve_qp(
        self, problem: QPProblem | None, const: float, why: str
    ) -> tuple[FloatArray | None, str, int, float]:
        """Return (z or None, solver status, iterations, cost) of an assembled QP.

        The arguments are ``QPAssembler.problem``'s result (problem None: ``why`` it is none).
        """
        if problem is None:
            return None, why, 0, math.nan
        try:
            sol = self._backend.solve(problem)
        except Exception as exc:  # solver failures are an outcome, not a crash
            _LOG.warning("QP backend %s raised %s: %s", self._backend.name,
                         type(exc).__name__, exc)
            self._backend.reset()
            return None, f"error: {type(exc).__name__}", 0, math.nan
        z = sol.z
        if not sol.solved or z is None or not np.all(np.isfinite(z)):
            return None, sol.status or "failed", sol.iterations, math.nan
        return z, sol.status, sol.iterations, sol.objective + const

    def solve(
        self,
        x0: ArrayLike,
        x_ref: ArrayLike,
        model: DiscreteModel,
        u_prev: ArrayLike | None = None,
    ) -> MPCResult:
        """Return the MPC step for measured state x0 (12,) and targets x_ref (N or N+1, 12).

        ``x_ref[k]`` is the target S^d for x_{k+1} (a leading row for x_0 is accepted and
        ignored); ``u_prev`` is the input applied last (for the input-rate cost; None: no rate
        cost on u_0). Raises :class:`InputError` on non-finite or mis-shaped input; solver
        trouble and non-finite model outputs give a fallback status, never an exception.
        """
        t_start = self._time_fn()
        x, ref, up = self._assembly.validate(x0, x_ref, model, u_prev)
        cfg = self.config
        n = cfg.horizon
        qp = self._assembly.qp
        lin_time = 0.0
        qp_time = 0.0
        prep, refresh_s = self._take_preparation(model, x)
        if refresh_s is not None:
            lin_time += refresh_s
        if prep is not None:
            x_bar, u_bar = prep.x_bar, prep.u_bar
        else:
            try:
                x_bar, u_bar = self._initial_guess(x, model)
            except Exception:
                _LOG.exception("initial guess failed (model.predict)")
                x_bar = np.tile(x, (n, 1))
                u_bar = np.tile(self.hover_input(x, model), (n, 1))
        p_terminal = self._assembly.terminal_weight(model, float(ref[-1, YAW]))
        z: FloatArray | None = None
        solver_status = ""
        solver_iters = 0
        cost = math.nan
        iterations = 0
        for _ in range(cfg.sqp_iterations):
            t0 = t1 = self._time_fn()
            if prep is not None and iterations == 0:
                f, a, b = prep.f, prep.a, prep.b
                m_data, beq_jac = prep.m_data, prep.beq_jac
            else:
                lin = self._assembly.linearize(model, x_bar, u_bar)
                t1 = self._time_fn()
                lin_time += t1 - t0
                if lin is None:
                    solver_status = "model returned non-finite or mis-shaped linearisation"
                    z = None
                    break
                f, a, b = lin
                m_data, beq_jac = self._assembly.structure(model, x_bar, u_bar, a, b)
            z_new, solver_status, solver_iters, cost = self._solve_qp(*self._assembly.problem(
                x, ref, x_bar, u_bar, f, a, b, model, up, p_terminal, m_data, beq_jac))
            qp_time += self._time_fn() - t1
            iterations += 1
            if z_new is None:
                z = None
                break
            z = z_new
            u_bar = z[: qp.ix].reshape(n, NU)
            x_bar = np.vstack([x[None], z[qp.ix : qp.is_].reshape(n, NX)[: n - 1]])

        if z is not None:
            u_raw = z[: qp.ix].reshape(n, NU)
            excess = float(np.max(np.maximum(u_raw - qp.u_hi, qp.u_lo - u_raw)))
            u_plan = np.clip(u_raw, qp.u_lo, qp.u_hi)
            x_plan = np.vstack([x[None], z[qp.ix : qp.is_].reshape(n, NX)])
            soft = x_plan[1:] @ qp.soft_c.T
            over = np.maximum(np.maximum(soft - qp.soft_hi, qp.soft_lo - soft), 0.0)
            violation = {
                "velocity_m_s": float(over[:, :3].max()),
                "euler_rate_rad_s": float(over[:, 3:6].max()),
                "velocity_first_m_s": float(over[0, :3].max()),
                "euler_rate_first_rad_s": float(over[0, 3:6].max()),
                "input_bound": max(excess, 0.0),
            }
            if qp.n_soft > SOFT_INDICES.size:
                violation["altitude_floor_m"] = float(over[:, 6:].max())
            self._plan.store(u_plan, x_plan)
            return MPCResult(
                u0=u_plan[0].copy(),
                status=MPCStatus.SOLVED,
                u_plan=u_plan,
                x_plan=x_plan,
                linearize_time_s=lin_time,
                solve_time_s=qp_time,
                total_time_s=self._time_fn() - t_start,
                constraint_violation=violation,
                iterations=iterations,
                solver_status=solver_status,
                solver_iterations=solver_iters,
                cost=cost,
                prepared=prep is not None,
                preparation_time_s=prep.time_s if prep is not None else 0.0,
                first_stage_refreshed=refresh_s is not None,
            )
        return self._fallback(x, model, t_start, lin_time, qp_time, iterations, solver_status)

    def _fallback(
        self,
        x: FloatArray,
        model: DiscreteModel,
        t_start: float,
        lin_time: float,
        qp_time: float,
        iterations: int,
        solver_status: str,
    ) -> MPCResult:
        """Return the step when no QP solved: the shifted previous plan, else a hover input."""
        n = self.config.horizon
        shifted = self._plan.fall_back(x)
        if shifted is not None:
            u_plan, x_plan = shifted
            status = MPCStatus.FALLBACK_PREVIOUS
        else:
            self.reset()
            u_hover = self.hover_input(x, model)
            u_plan = np.tile(u_hover, (n, 1))
            x_plan = np.tile(x, (n + 1, 1))
            status = MPCStatus.FALLBACK_HOVER
        _LOG.warning("MPC fallback %s (%s)", status.value, solver_status)
        return MPCResult(
            u0=u_plan[0].copy(),
            status=status,
            u_plan=u_plan,
            x_plan=x_plan,
            linearize_time_s=lin_time,
            solve_time_s=qp_time,
            total_time_s=self._time_fn() - t_start,
            constraint_violation={},
            iterations=iterations,
            solver_status=solver_status,
        )

