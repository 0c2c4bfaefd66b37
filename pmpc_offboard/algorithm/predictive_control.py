"""Predictive experiments (paper Sec. 3.3, eq. 19–25, Alg. 2): a linear time-varying MPC.

Each :meth:`LinearTimeVaryingMPC.solve` is one real-time iteration (RTI) of sequential quadratic
programming:

1. linearise the model (the artificial system, eq. 19) along the previous solution shifted by one
   step: one batched ``model.linearize`` call on the N points (x̄_k, ū_k), k = 0..N−1;
2. build the sparse QP in z = [u_0..u_{N−1}, x_1..x_N, s_1..s_N] (scipy CSC built directly: the
   sparsity pattern and a permutation into its data array are built once, per structural
   Jacobian sparsity, and only the data arrays are refreshed per solve)::

       min  Σ_{k=1..N} e_kᵀ R e_k  +  Σ_{k=0..N−1} ‖(u_k − ū_k^trim)/σ‖²_Q + ‖(u_k − u_{k−1})/σ‖²_Q̇
            + ρ₁ Σ s + ρ₂ Σ s²
       s.t. x_{k+1} = f_k + A_k (x_k − x̄_k) + B_k (u_k − ū_k)          (linearised eq. 19)
            U_min ≤ u_k ≤ U_max                                         (23), hard
            v_min − s ≤ v_k ≤ v_max + s,  η̇_min − s ≤ η̇_k ≤ η̇_max + s   (24), (25), soft
            z_k + τ_f ẑ_k ≤ −h_floor + s                                 altitude floor, soft
            s ≥ 0

   with e_k = x_k − S^d_k (angles wrapped about the linearisation point). This is the cost
   (20)–(21) with two changes (docs/design.md): the input term penalises the deviation from
   the trim (hover) input plus the input rate, not U itself (which would penalise the thrust needed
   to hover), and the tracking sum runs over the predicted states x_1..x_N (e_0 is fixed by the
   measured state and does not change the minimiser). The L1 slack weight ρ₁ is an exact penalty
   (larger than the multipliers of the hard-constrained problem when that is feasible), so the
   soft constraints hold exactly whenever they can, and every QP is feasible. The altitude
   floor (``altitude_floor_m``, not in the paper) is a product safety constraint with its own,
   larger exact penalty, so the plan gives up the limits (24)–(25) before it gives up height:
   every predicted state lies at least h_floor above the local origin (the take-off ground),
   and, descending at ẑ (NED down velocity), at least τ_f ẑ higher (``floor_time_margin_s``;
   climbing, up to τ_f |ẑ| lower): the plan of a biased model (a nominal model after a payload
   pick-up believes the hover thrust decelerates a descent) reaches the floor with the speed it
   can still shed;
3. solve it with Clarabel and apply the first input (Alg. 2 step 6). By default a thin adapter
   (``_ClarabelQP``) keeps one persistent Clarabel solver and only updates its data; the pattern
   of the dynamics rows follows the model's structural Jacobian sparsity (probed per model and
   widened whenever an entry outside it is non-zero, so the QP stays exact).
   ``persistent_solver=False`` solves each QP afresh through qpsolvers
   (``solve_problem(Problem(...), solver="clarabel")``; ``solver="osqp"`` for comparison).

The horizon is short (N = 20 steps of 20 ms = 0.4 s) for the rate-limited rotational dynamics,
so the default terminal cost on e_N is the infinite-horizon LQ cost-to-go: the solution P of the
discrete Riccati equation of the model linearised at hover (stage weights R, input weights Q),
computed once per model object and rotated to the reference yaw. Without it the plan is myopic
(measured: it builds up speed it cannot shed within the rate limits, and with the torque
interface it leaves the yaw uncontrolled). ``terminal_cost='scaled'`` uses R × a factor instead.

Optional further SQP iterations re-linearise about the new plan. When the QP fails, the shifted
previous plan is used (``FALLBACK_PREVIOUS``); when that is exhausted or absent, a hover input
(``FALLBACK_HOVER``). A setpoint is never NaN.

The paper's weights (26) are 2×2 matrices Q = 10·I (input) and R = I (tracking) of unstated
dimensions; they cannot be applied literally to a 12-state, 4-input problem. The defaults keep their
roles (R weighs the tracking error, Q the input) and were tuned by closed-loop simulation (see
``DEFAULT_STATE_WEIGHTS``); inputs are weighted after scaling by σ (half the input range), so the
input weights are interface-independent.

Timings are the one wall-clock reading in the numerical core: they come from a ``time_fn`` injected
by the caller (default ``time.perf_counter``), are reported as data and never steer control flow.
"""

from __future__ import annotations

import logging
import math
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from enum import StrEnum
from typing import Any, Final

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray
from qpsolvers import Problem, solve_problem

from pmpc_offboard.algorithm.layout import ANGLE_INDICES, EULER_RATES, NU, NX, VEL, YAW, Interface
from pmpc_offboard.algorithm.quadrotor import (
    AttitudeLoopModel,
    DiscreteModel,
    RatesLoopModel,
    TorqueModel,
    input_bounds,
    nominal_model,
)
from pmpc_offboard.errors import ConfigError, InputError
from pmpc_offboard.frames import wrap_angle

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int_]

_LOG = logging.getLogger(__name__)

#: Soft-constrained state components of every stage: velocity (24) and Euler rates (25), both
#: sides; with a floor, the altitude rows (upper side only) follow (``_soft_rows``).
_SOFT_INDICES: Final = np.r_[np.arange(NX)[VEL], np.arange(NX)[EULER_RATES]]
_DOWN: Final = 2
_V_DOWN: Final = 5


def _soft_rows(cfg: MPCConfig) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Return the soft constraints lo ≤ C x ≤ hi of every stage: (C (ns, 12), lo, hi, ρ₁).

    Rows: velocity (24), Euler rates (25), then with ``altitude_floor_m`` set
    z + τ_f ẑ ≤ −h (NED down position and velocity).
    """
    c = np.zeros((_SOFT_INDICES.size, NX))
    c[np.arange(_SOFT_INDICES.size), _SOFT_INDICES] = 1.0
    lo = np.r_[cfg.velocity_min_m_s, cfg.euler_rate_min_rad_s]
    hi = np.r_[cfg.velocity_max_m_s, cfg.euler_rate_max_rad_s]
    weight = np.full(_SOFT_INDICES.size, cfg.slack_l1_weight)
    floor = cfg.altitude_floor_m
    if floor is not None:
        # one row, z + τ_f ẑ ≤ −h: the floor itself at rest, τ_f ẑ higher while descending (a
        # climbing state may be below the floor by τ_f |ẑ|: it is leaving it). One row rather
        # than the floor and its margin as two: each costs ~0.3 ms of solve time at N = 20
        row = np.eye(NX)[_DOWN].copy()
        row[_V_DOWN] = cfg.floor_time_margin_s
        c = np.vstack([c, row])
        lo = np.r_[lo, -np.inf]
        hi = np.r_[hi, -float(floor)]
        weight = np.r_[weight, cfg.altitude_slack_l1_weight]
    return c, lo, hi, weight
_ANGLES: Final = np.array(ANGLE_INDICES)


TERMINAL_COSTS: Final = ("lqr", "scaled")
#: A step uses its preparation as it is only if the measured state is this close to the predicted
#: one in every component (m, m/s, rad, rad/s): farther, the first-order initial-state term no
#: longer stands for relinearising, and the first stage is linearised again at the measured state
#: (measured on the paper helix: p99 of the deviation 0.6 mm, 0.06 m/s, 0.4 mrad, 0.03 rad/s; on
#: a 2 m/s figure-8 beyond the velocity limit, p50 0.09–0.27 m/s and 0.1–0.2 rad/s, where the
#: prepared steps tracked worse: CHANGELOG.md).
RTI_TOLERANCE: Final = np.array([0.01] * 3 + [0.1] * 3 + [0.01] * 3 + [0.1] * 3)


def state_deviation(x: FloatArray, x_ref: FloatArray) -> FloatArray:
    """Return x − x_ref (12,) with the Euler-angle components wrapped to [−π, π)."""
    d = np.asarray(x - x_ref, dtype=float)
    d[_ANGLES] = wrap_angle(d[_ANGLES])
    return d


def within_rti_tolerance(deviation: FloatArray) -> bool:
    """Return True if a state deviation (12,) lies within ``RTI_TOLERANCE`` in every component."""
    return bool(np.all(np.abs(deviation) <= RTI_TOLERANCE))


class MPCStatus(StrEnum):
    """Outcome of one MPC step (a value, not an exception: an infeasible QP is expected)."""

    #: The QP was solved; u0 is its first input.
    SOLVED = "solved"
    #: The QP failed; u0 is the next input of the last solved plan.
    FALLBACK_PREVIOUS = "fallback_previous"
    #: The QP failed and no usable plan was left; u0 is the model's hover (trim) input.
    FALLBACK_HOVER = "fallback_hover"


def _tuple_of(name: str, value: Any, n: int, allow_inf: bool = False) -> tuple[float, ...]:
    try:
        out = tuple(float(v) for v in value)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{name} must be a sequence of {n} numbers, got {value!r}") from exc
    if len(out) != n:
        raise ConfigError(f"{name} must have {n} entries, got {len(out)}")
    ok = (lambda v: not math.isnan(v)) if allow_inf else math.isfinite
    if not all(ok(v) for v in out):
        raise ConfigError(f"{name} must be {'non-NaN' if allow_inf else 'finite'}, got {out!r}")
    return out


def _nonneg(name: str, values: tuple[float, ...]) -> None:
    if any(v < 0.0 for v in values):
        raise ConfigError(f"{name} must be >= 0, got {values!r}")


#: Default tracking weights R (eq. 20), per state component: north/east position 10, down 50
#: (altitude errors are the costly ones and thrust acts fast), velocity 2, roll/pitch and rates
#: 0.1 (they are means, not goals), yaw 1. Tuned on the nominal attitude model: from 2 m off, it
#: converges without overshooting the soft limits (24)–(25) and with < 0.15 m altitude excursion.
DEFAULT_STATE_WEIGHTS: Final = (10.0, 10.0, 50.0, 2.0, 2.0, 2.0, 0.1, 0.1, 1.0, 0.1, 0.1, 0.1)
#: Default input-deviation weights Q (eq. 20, on (u − u_trim)/σ).
DEFAULT_INPUT_WEIGHTS: Final = (1.0, 1.0, 1.0, 1.0)
#: Default input-rate weights (on (u_k − u_{k−1})/σ).
DEFAULT_INPUT_RATE_WEIGHTS: Final = (10.0, 10.0, 10.0, 10.0)


@dataclass(frozen=True)
class MPCConfig:
    """Configuration of the LTV-MPC (paper Sec. 3.3 and Sec. 4 defaults). Validated on creation.

    ``u_min``/``u_max`` (eq. 23) default to :func:`quadrotor.input_bounds` of ``interface``;
    ``input_scale`` σ defaults to half the input range (1 for an unbounded input such as the
    attitude yaw setpoint). Infinite input bounds are allowed and add no constraint row.
    """

    #: Control interface the model and the bounds belong to.
    interface: Interface = Interface.ATTITUDE
    #: [-] prediction/control horizon N (Alg. 2 step 2).
    horizon: int = 20
    #: Tracking weights R (12, diagonal) on e = S − S^d (eq. 20).
    state_weights: tuple[float, ...] = DEFAULT_STATE_WEIGHTS
    #: Terminal cost on e_N: 'lqr' = the infinite-horizon LQ cost-to-go (discrete Riccati
    #: equation of the model linearised at hover, per model, rotated to the reference yaw);
    #: 'scaled' = R × ``terminal_weight_scale`` (the horizon is short, 0.4 s at N = 20, for the
    #: rate-limited rotational dynamics: without a cost-to-go the plan is myopic).
    terminal_cost: str = "lqr"
    #: Multiplier of R on the last stage e_N ('scaled', and the fallback of 'lqr').
    terminal_weight_scale: float = 5.0
    #: Input weights Q (4, diagonal) on (u − u_trim)/σ (eq. 20, deviation from trim).
    input_weights: tuple[float, ...] = DEFAULT_INPUT_WEIGHTS
    #: Input-rate weights (4, diagonal) on (u_k − u_{k−1})/σ.
    input_rate_weights: tuple[float, ...] = DEFAULT_INPUT_RATE_WEIGHTS
    #: Input lower bounds U_min (4,) (eq. 23), hard. None: from the interface.
    u_min: tuple[float, ...] | None = None
    #: Input upper bounds U_max (4,) (eq. 23), hard. None: from the interface.
    u_max: tuple[float, ...] | None = None
    #: Input scale σ (4,) used in the input weights. None: (U_max − U_min)/2, 1 if unbounded.
    input_scale: tuple[float, ...] | None = None
    #: [m/s] NED velocity lower bounds (eq. 24), soft; paper Sec. 4: −1 m/s.
    velocity_min_m_s: tuple[float, ...] = (-1.0, -1.0, -1.0)
    #: [m/s] NED velocity upper bounds (eq. 24), soft; paper Sec. 4: 1 m/s.
    velocity_max_m_s: tuple[float, ...] = (1.0, 1.0, 1.0)
    #: [rad/s] Euler-rate lower bounds (eq. 25), soft; paper Sec. 4: −π/15 rad/s.
    euler_rate_min_rad_s: tuple[float, ...] = (-math.pi / 15,) * 3
    #: [rad/s] Euler-rate upper bounds (eq. 25), soft; paper Sec. 4: π/15 rad/s.
    euler_rate_max_rad_s: tuple[float, ...] = (math.pi / 15,) * 3
    #: L1 (exact) penalty ρ₁ on the slacks of (24)–(25), per unit of violation.
    slack_l1_weight: float = 1.0e3
    #: [m] altitude floor: every predicted state's NED down position z_k ≤ −altitude_floor_m,
    #: i.e. at least this high above the local NED origin (PX4 initialises it on the ground at
    #: the take-off point; the in-process experiments' ground is z = 0). Soft, with the exact
    #: penalty ``altitude_slack_l1_weight``. Not in the paper: product safety (a learned model
    #: has flown the vehicle into the ground). None: no floor (the paper's problem as stated).
    altitude_floor_m: float | None = 0.3
    #: L1 (exact) penalty on the altitude floor's slack, per metre below the floor: ten times
    #: ρ₁, so a plan breaks the velocity and rate limits (24)–(25) before the floor.
    altitude_slack_l1_weight: float = 1.0e4
    #: [s] τ_f: descending at v (NED down, m/s), a predicted state must be τ_f·v above the
    #: floor (0: the floor alone). Without it the nominal MPC alone hit the ground on the
    #: 2 m/s circle with the paper's limits after the mass change (docs/design.md, "Learner
    #: safety").
    floor_time_margin_s: float = 1.0
    #: L2 penalty ρ₂ on the slacks (keeps the QP strictly convex).
    slack_l2_weight: float = 10.0
    #: SQP iterations per step (1 = real-time iteration).
    sqp_iterations: int = 1
    #: Clarabel iteration limit.
    solver_max_iter: int = 50
    #: Clarabel tolerances (gap abs/rel and feasibility).
    solver_tol: float = 1.0e-5
    #: [s] Clarabel time limit; None = no limit (in-process runs stay machine-independent).
    solver_time_limit_s: float | None = None
    #: QP backend through qpsolvers: "clarabel" (the product) or "osqp" (benchmark baseline,
    #: the ``bench`` extra). For OSQP, ``solver_max_iter`` is raised to at least 4000 (ADMM needs
    #: far more, cheaper, iterations) and ``solver_tol`` is its eps_abs/eps_rel.
    solver: str = "clarabel"
    #: With Clarabel: keep one solver and update its data in place each step (skips the
    #: per-solve set-up; the constraint pattern follows the model's structural sparsity). False:
    #: a fresh solve through qpsolvers ``solve_problem(Problem(...), solver="clarabel")``.
    persistent_solver: bool = True

    def __post_init__(self) -> None:
        try:
            iface = Interface(self.interface)
        except ValueError as exc:
            raise ConfigError(f"interface must be one of {list(Interface)}, got "
                              f"{self.interface!r}") from exc
        object.__setattr__(self, "interface", iface)
        if not (isinstance(self.horizon, int) and 1 <= self.horizon <= 500):
            raise ConfigError(f"horizon must be an integer in [1, 500], got {self.horizon!r}")
        for name, n in (
            ("state_weights", NX),
            ("input_weights", NU),
            ("input_rate_weights", NU),
            ("velocity_min_m_s", 3),
            ("velocity_max_m_s", 3),
            ("euler_rate_min_rad_s", 3),
            ("euler_rate_max_rad_s", 3),
        ):
            object.__setattr__(self, name, _tuple_of(name, getattr(self, name), n))
        _nonneg("state_weights", self.state_weights)
        _nonneg("input_weights", self.input_weights)
        _nonneg("input_rate_weights", self.input_rate_weights)
        lo_default, hi_default = input_bounds(iface)
        u_min = _tuple_of("u_min", lo_default if self.u_min is None else self.u_min, NU, True)
        u_max = _tuple_of("u_max", hi_default if self.u_max is None else self.u_max, NU, True)
        object.__setattr__(self, "u_min", u_min)
        object.__setattr__(self, "u_max", u_max)
        if any(lo >= hi for lo, hi in zip(u_min, u_max, strict=True)):
            raise ConfigError(f"u_min {u_min} must be below u_max {u_max} (inverted bounds)")
        if self.input_scale is None:
            scale = [(hi - lo) / 2.0 for lo, hi in zip(u_min, u_max, strict=True)]
            scale = [s if math.isfinite(s) else 1.0 for s in scale]
            object.__setattr__(self, "input_scale", tuple(scale))
        else:
            object.__setattr__(self, "input_scale", _tuple_of("input_scale", self.input_scale, NU))
        assert self.input_scale is not None
        if any(s <= 0.0 for s in self.input_scale):
            raise ConfigError(f"input_scale must be > 0, got {self.input_scale!r}")
        for lo_name, hi_name in (
            ("velocity_min_m_s", "velocity_max_m_s"),
            ("euler_rate_min_rad_s", "euler_rate_max_rad_s"),
        ):
            lo_v, hi_v = getattr(self, lo_name), getattr(self, hi_name)
            if any(a >= b for a, b in zip(lo_v, hi_v, strict=True)):
                raise ConfigError(f"{lo_name} {lo_v} must be below {hi_name} {hi_v}")
        if self.terminal_cost not in TERMINAL_COSTS:
            raise ConfigError(
                f"terminal_cost must be one of {TERMINAL_COSTS}, got {self.terminal_cost!r}"
            )
        floor = self.altitude_floor_m
        if floor is not None and (isinstance(floor, bool) or not isinstance(floor, int | float)
                                  or not (math.isfinite(floor) and 0.0 <= floor <= 100.0)):
            raise ConfigError(f"altitude_floor_m must be None or a height in [0, 100] m, got "
                              f"{floor!r}")
        for name in ("terminal_weight_scale", "slack_l1_weight", "slack_l2_weight",
                     "altitude_slack_l1_weight", "floor_time_margin_s"):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v >= 0.0):
                raise ConfigError(f"{name} must be finite and >= 0, got {v!r}")
        if self.slack_l1_weight + self.slack_l2_weight <= 0.0:
            raise ConfigError("slack_l1_weight and slack_l2_weight must not both be 0")
        for name in ("sqp_iterations", "solver_max_iter"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 1):
                raise ConfigError(f"{name} must be an integer >= 1, got {v!r}")
        if not (math.isfinite(self.solver_tol) and 0.0 < self.solver_tol < 1.0):
            raise ConfigError(f"solver_tol must be in (0, 1), got {self.solver_tol!r}")
        if self.solver not in ("clarabel", "osqp"):
            raise ConfigError(f"solver must be 'clarabel' or 'osqp', got {self.solver!r}")
        lim = self.solver_time_limit_s
        if lim is not None and not (math.isfinite(lim) and lim > 0.0):
            raise ConfigError(f"solver_time_limit_s must be > 0 or None, got {lim!r}")


@dataclass(frozen=True)
class MPCResult:
    """One MPC step: the input to apply, how it was obtained, and the plan behind it."""

    #: Input to apply now (4,), within [u_min, u_max]; never NaN.
    u0: FloatArray
    #: How u0 was obtained.
    status: MPCStatus
    #: Planned inputs u_0..u_{N−1} (N, 4).
    u_plan: FloatArray
    #: Predicted states x_0..x_N (N+1, 12) of the linearised model (row 0 = measured state).
    x_plan: FloatArray
    #: [s] time spent in model.linearize (all SQP iterations).
    linearize_time_s: float
    #: [s] time spent building and solving the QPs.
    solve_time_s: float
    #: [s] total time of the step.
    total_time_s: float
    #: Largest planned violation of the soft constraints: "velocity_m_s", "euler_rate_rad_s"
    #: (over the horizon), "velocity_first_m_s", "euler_rate_first_rad_s" (at x_1),
    #: "altitude_floor_m" (metres of z + τ_f ẑ below the floor over the horizon, with a
    #: floor set), and
    #: "input_bound" (solver's excess over (23) before clipping; u0/u_plan are clipped).
    constraint_violation: dict[str, float] = field(default_factory=dict)
    #: SQP iterations run.
    iterations: int = 0
    #: Clarabel status text of the last QP ("" if none ran).
    solver_status: str = ""
    #: Clarabel interior-point iterations of the last QP.
    solver_iterations: int = 0
    #: QP objective of the last solve (NaN on fallback).
    cost: float = math.nan
    #: The first QP was linearised in the preparation phase (:meth:`LinearTimeVaryingMPC.
    #: prepare_next`, about the predicted state) and only completed and solved here.
    prepared: bool = False
    #: [s] time the preparation phase of this step took (0 if not prepared): linearisation and
    #: constraint data, spent before the state was measured, not in ``total_time_s``.
    preparation_time_s: float = 0.0
    #: The measured state lay beyond ``RTI_TOLERANCE`` of the prepared one: the first stage was
    #: linearised again at it, the later stages kept (as a cold step linearises them).
    first_stage_refreshed: bool = False


def _model_key(model: DiscreteModel) -> object:
    """Return a cache key: equal for nominal models of equal parameters, else the object itself.

    (A caller may rebuild an equal nominal model every tick, e.g. the oracle baseline; the
    per-model caches, terminal weight and sparsity pattern, must not be recomputed then.)
    """
    if isinstance(model, TorqueModel | AttitudeLoopModel | RatesLoopModel):
        return (type(model), model.params, model.dt_s, model.substeps)
    return _Identity(model)


class _Identity:
    """Wraps an object so that == compares identity (learned models are immutable snapshots)."""

    __slots__ = ("obj",)

    def __init__(self, obj: object) -> None:
        self.obj = obj

    def __eq__(self, other: object) -> bool:
        return isinstance(other, _Identity) and other.obj is self.obj

    def __hash__(self) -> int:
        return id(self.obj)


def _check_finite(name: str, a: FloatArray) -> None:
    if not np.all(np.isfinite(a)):
        bad = np.argwhere(~np.isfinite(a))
        raise InputError(f"{name} must be finite; non-finite entries at {bad[:4].tolist()}")


class _QPLayout:
    """Fixed index layout and sparsity pattern of the QP for horizon N (built once)."""

    def __init__(self, cfg: MPCConfig) -> None:
        n = cfg.horizon
        self.n = n
        self.iu = 0
        self.ix = NU * n
        self.is_ = self.ix + NX * n
        #: soft constraints lo ≤ C x_k ≤ hi of every stage (``_soft_rows``)
        self.soft_c, soft_lo, soft_hi, weight = _soft_rows(cfg)
        ns = self.n_soft = int(self.soft_c.shape[0])
        self.nz = self.is_ + ns * n
        assert cfg.input_scale is not None and cfg.u_min is not None and cfg.u_max is not None
        sigma2 = np.asarray(cfg.input_scale) ** 2
        wq = np.asarray(cfg.input_weights) / sigma2
        wr = np.asarray(cfg.input_rate_weights) / sigma2
        self.wq, self.wr = wq, wr
        r = np.asarray(cfg.state_weights)
        self.r_stage = np.tile(r, (n, 1))
        #: diagonal terminal weight of 'scaled' (and the fallback of 'lqr')
        self.p_scaled = np.diag(r * cfg.terminal_weight_scale)

        # --- Hessian P (constant), upper triangle, of ½ zᵀ P z -----------------------------
        rows: list[IntArray] = []
        cols: list[IntArray] = []
        vals: list[FloatArray] = []
        # input block: Σ wq (u_k)² + Σ_{k≥0} wr (u_k − u_{k−1})², u_{−1} fixed
        diag_u = np.tile(wq + wr, n)
        diag_u[: NU * (n - 1)] += np.tile(wr, n - 1)
        iu_all = np.arange(NU * n)
        rows.append(iu_all)
        cols.append(iu_all)
        vals.append(2.0 * diag_u)
        if n > 1:
            a = np.arange(NU * (n - 1))
            rows.append(a)
            cols.append(a + NU)
            vals.append(-2.0 * np.tile(wr, n - 1))
        ix_all = self.ix + np.arange(NX * (n - 1))
        rows.append(ix_all)
        cols.append(ix_all)
        vals.append(2.0 * self.r_stage[:-1].ravel())
        is_all = self.is_ + np.arange(ns * n)
        rows.append(is_all)
        cols.append(is_all)
        vals.append(np.full(ns * n, 2.0 * cfg.slack_l2_weight))
        # terminal block on x_N: dense upper triangle, refreshed per solve
        self.tri_i, self.tri_j = np.triu_indices(NX)
        ix_n = self.ix + NX * (n - 1)
        rows.append(ix_n + self.tri_i)
        cols.append(ix_n + self.tri_j)
        self.p_const = np.concatenate(vals)
        p_rows = np.concatenate(rows)
        p_cols = np.concatenate(cols)
        marker = np.arange(1, p_rows.size + 1, dtype=float)
        p_mat = sp.csc_matrix((marker, (p_rows, p_cols)), shape=(self.nz, self.nz))
        p_mat.sort_indices()
        self.p_perm = np.rint(p_mat.data).astype(np.int64) - 1
        self.P = p_mat

        # --- inequalities G z ≤ h (constant) ------------------------------------------------
        gr: list[IntArray] = []
        gc: list[IntArray] = []
        gv: list[FloatArray] = []
        h: list[FloatArray] = []
        row = 0
        u_lo = np.asarray(cfg.u_min)
        u_hi = np.asarray(cfg.u_max)
        up = np.flatnonzero(np.isfinite(u_hi))
        dn = np.flatnonzero(np.isfinite(u_lo))
        for k in range(n):
            gr += [row + np.arange(up.size), row + up.size + np.arange(dn.size)]
            gc += [self.iu + NU * k + up, self.iu + NU * k + dn]
            gv += [np.ones(up.size), -np.ones(dn.size)]
            h += [u_hi[up], -u_lo[dn]]
            row += up.size + dn.size
        self.soft_lo, self.soft_hi = soft_lo, soft_hi
        hi_i = np.flatnonzero(np.isfinite(soft_hi))
        lo_i = np.flatnonzero(np.isfinite(soft_lo))
        c_row, c_col = np.nonzero(self.soft_c)
        c_val = self.soft_c[c_row, c_col]
        for k in range(n):
            cs = self.is_ + ns * k + np.arange(ns)
            # C x − s ≤ hi ; −C x − s ≤ −lo ; −s ≤ 0
            nh, nl = hi_i.size, lo_i.size
            for rows_i, sign, r0 in ((hi_i, 1.0, row), (lo_i, -1.0, row + nh)):
                pos = np.full(ns, -1)
                pos[rows_i] = np.arange(rows_i.size)
                use = pos[c_row] >= 0
                gr += [r0 + pos[c_row[use]], r0 + np.arange(rows_i.size)]
                gc += [self.ix + NX * k + c_col[use], cs[rows_i]]
                gv += [sign * c_val[use], -np.ones(rows_i.size)]
            gr.append(row + nh + nl + np.arange(ns))
            gc.append(cs)
            gv.append(-np.ones(ns))
            h += [soft_hi[hi_i], -soft_lo[lo_i], np.zeros(ns)]
            row += nh + nl + ns
        self.n_ineq = row
        self.g_rows = np.concatenate(gr)
        self.g_cols = np.concatenate(gc)
        self.g_vals = np.concatenate(gv)
        self.h = np.concatenate(h)
        self.n_eq = NX * n
        self.q_slack = np.tile(weight, n)
        self.u_lo, self.u_hi = u_lo, u_hi
        #: structural sparsity of the Jacobians used in the constraint pattern
        self.a_mask = np.ones((NX, NX), dtype=bool)
        self.b_mask = np.ones((NX, NU), dtype=bool)
        self.pattern_version = 0
        self._build_constraints()

    def _build_constraints(self) -> None:
        """Build the pattern of M = [A_eq; G] (equalities x_{k+1} − A_k x_k − B_k u_k = b_k)."""
        n = self.n
        a_i, a_j = np.nonzero(self.a_mask)
        b_i, b_j = np.nonzero(self.b_mask)
        self.a_flat = np.flatnonzero(self.a_mask.ravel())
        self.b_flat = np.flatnonzero(self.b_mask.ravel())
        er: list[IntArray] = []
        ec: list[IntArray] = []
        for k in range(n):  # +I on x_{k+1}
            er.append(NX * k + np.arange(NX))
            ec.append(self.ix + NX * k + np.arange(NX))
        for k in range(1, n):  # −A_k on x_k (masked entries, row-major)
            er.append(NX * k + a_i)
            ec.append(self.ix + NX * (k - 1) + a_j)
        for k in range(n):  # −B_k on u_k
            er.append(NX * k + b_i)
            ec.append(self.iu + NU * k + b_j)
        rows = np.concatenate([*er, self.n_eq + self.g_rows])
        cols = np.concatenate([*ec, self.g_cols])
        marker = np.arange(1, rows.size + 1, dtype=float)
        m = sp.csc_matrix((marker, (rows, cols)), shape=(self.n_eq + self.n_ineq, self.nz))
        m.sort_indices()
        #: CSC data position -> index into [ones (12N), −A_1..A_{N−1}, −B_0..B_{N−1}, G]
        self.m_perm = np.rint(m.data).astype(np.int64) - 1
        self.M = m
        self.pattern_version += 1

    def widen_pattern(self, a: FloatArray, b: FloatArray) -> bool:
        """Add Jacobian entries that are non-zero outside the current masks; True if changed."""
        a_nz = np.any(a[1:] != 0.0, axis=0) if a.shape[0] > 1 else np.zeros((NX, NX), bool)
        b_nz = np.any(b != 0.0, axis=0)
        new_a = self.a_mask | a_nz
        new_b = self.b_mask | b_nz
        if np.array_equal(new_a, self.a_mask) and np.array_equal(new_b, self.b_mask):
            return False
        self.a_mask, self.b_mask = new_a, new_b
        self._build_constraints()
        return True

    def set_pattern(self, a_mask: NDArray[np.bool_], b_mask: NDArray[np.bool_]) -> None:
        """Set the structural masks (a probe of the model) and rebuild the pattern."""
        if np.array_equal(a_mask, self.a_mask) and np.array_equal(b_mask, self.b_mask):
            return
        self.a_mask, self.b_mask = a_mask.copy(), b_mask.copy()
        self._build_constraints()

    def hessian_data(self, p_terminal: FloatArray) -> FloatArray:
        """Return the CSC data of the Hessian (upper triangle) with terminal weight (12, 12)."""
        raw = np.concatenate([self.p_const, 2.0 * p_terminal[self.tri_i, self.tri_j]])
        return np.asarray(raw[self.p_perm])

    def constraint_data(self, a: FloatArray, b: FloatArray) -> FloatArray:
        """Return the CSC data of M = [A_eq; G] for Jacobians A (N,12,12), B (N,12,4)."""
        n = self.n
        raw = np.concatenate(
            [
                np.ones(self.n_eq),
                -a[1:].reshape(n - 1, NX * NX)[:, self.a_flat].ravel(),
                -b.reshape(n, NX * NU)[:, self.b_flat].ravel(),
                self.g_vals,
            ]
        )
        return np.asarray(raw[self.m_perm])


#: models whose per-model caches (terminal weight, sparsity) a LinearTimeVaryingMPC keeps
_MODEL_CACHE_SIZE: Final = 4


def _remember(cache: dict[Any, Any], key: object, value: Any) -> None:
    """Put key -> value as the newest entry of a small per-model cache (oldest evicted)."""
    cache.pop(key, None)
    cache[key] = value
    while len(cache) > _MODEL_CACHE_SIZE:
        del cache[next(iter(cache))]


@dataclass(frozen=True)
class PreparedModel:
    """Per-model solve data computed off the control tick (:meth:`LinearTimeVaryingMPC.prepare`)."""

    #: cache key of the model (``_model_key``)
    key: object
    #: 'lqr' terminal cost-to-go P0 (12, 12) at hover, yaw 0; None with the 'scaled' terminal
    terminal_p0: FloatArray | None
    #: structural sparsity of ∂f/∂x (12, 12) and ∂f/∂u (12, 4)
    a_mask: NDArray[np.bool_]
    b_mask: NDArray[np.bool_]


@dataclass(frozen=True)
class _Preparation:
    """The preparation phase of one real-time iteration: the next QP up to its initial state.

    Linearised about the previous plan shifted by one step, its first point the *predicted*
    state x̂_0 (the plan's x_1): f_k, A_k, B_k of eq. (19) at (x̄_k, ū_k), the constraint data
    and b_eq without the initial-state term. The feedback phase (:meth:`LinearTimeVaryingMPC.
    solve`) adds A_0 (x_0 − x̂_0) for the measured x_0 (initial-value embedding: exact to first
    order in the prediction error, as the cold linearisation about x_0 is to first order in the
    plan's), builds q from the targets and solves.
    """

    #: ``_model_key`` of the model linearised
    key: object
    #: ``_plan_serial`` of the plan it was shifted from (a newer plan makes it stale)
    plan_serial: int
    #: ``_QPLayout.pattern_version`` the constraint data were built for
    pattern_version: int
    x_bar: FloatArray
    u_bar: FloatArray
    f: FloatArray
    a: FloatArray
    b: FloatArray
    m_data: FloatArray
    #: the Jacobian terms of b_eq (``_structure``)
    beq_jac: FloatArray
    #: [s] time the preparation took
    time_s: float


class _ClarabelQP:
    """Thin adapter: a persistent Clarabel solver whose data are updated in place.

    The pattern of P and M is fixed per structural mask, so successive solves only update the
    numeric data (``DefaultSolver.update``), which skips the set-up (allocation, symbolic
    factorisation) that a fresh solver pays each time. Presolve is off and structural zeros are
    kept, as Clarabel requires for data updates.
    """

    def __init__(self, settings: dict[str, Any]) -> None:
        self._settings = {k: v for k, v in settings.items() if k != "input_sparse_dropzeros"}
        self._solver: Any = None
        self._version = -1
        self._last_p: FloatArray | None = None
        #: the constraint data the solver holds (loaded ahead by ``load_constraints``)
        self._last_m: FloatArray | None = None

    def load_constraints(self, layout: _QPLayout, m_data: FloatArray) -> None:
        """Give the solver the next QP's constraint matrix data now (the preparation phase).

        The next :meth:`solve` with this same array then updates only q, b (and P if changed).
        """
        if self._solver is not None and self._version == layout.pattern_version:
            self._solver.update(A=m_data)
            self._last_m = m_data

    def solve(
        self, layout: _QPLayout, p_data: FloatArray, q: FloatArray, m_data: FloatArray,
        rhs: FloatArray,
    ) -> tuple[FloatArray | None, str, int, float]:
        """Return (z or None, status text, iterations, objective) of min ½zᵀPz + qᵀz."""
        import clarabel  # the adapter is the only place that knows the solver's own types

        if self._solver is None or self._version != layout.pattern_version:
            settings = clarabel.DefaultSettings()
            settings.verbose = False
            settings.presolve_enable = False
            settings.input_sparse_dropzeros = False
            for key, value in self._settings.items():
                setattr(settings, key, value)
            p_mat = layout.P.copy()
            p_mat.data = p_data
            m_mat = layout.M.copy()
            m_mat.data = m_data
            cones = [clarabel.ZeroConeT(layout.n_eq), clarabel.NonnegativeConeT(layout.n_ineq)]
            self._solver = clarabel.DefaultSolver(p_mat, q, m_mat, rhs, cones, settings)
            self._version = layout.pattern_version
        else:
            data: dict[str, FloatArray] = {"q": q, "b": rhs}
            if self._last_p is None or not np.array_equal(p_data, self._last_p):
                data["P"] = p_data  # (unchanged unless the terminal weight's yaw moved)
            if m_data is not self._last_m:
                data["A"] = m_data
            self._solver.update(**data)
        self._last_p = p_data
        self._last_m = m_data
        res = self._solver.solve()
        status = str(res.status)
        return np.asarray(res.x, dtype=float), status, int(res.iterations), float(res.obj_val)


class LinearTimeVaryingMPC:
    """LTV-MPC over N steps solved by RTI/SQP with Clarabel (paper eq. 19–25, Alg. 2).

    Stateful only in the warm start: it keeps the last plan to linearise about (shifted) and to
    fall back on. Not thread-safe; one instance per control loop.
    """

    def __init__(
        self, config: MPCConfig | None = None, time_fn: Callable[[], float] = time.perf_counter
    ) -> None:
        self.config = config if config is not None else MPCConfig()
        self._time_fn = time_fn
        self._qp = _QPLayout(self.config)
        self._plan_u: FloatArray | None = None
        self._plan_x: FloatArray | None = None
        #: ticks since the stored plan was solved (0 = solved on the last call)
        self._plan_age = 0
        #: 'lqr' terminal P0 (at yaw 0) per model key, newest last (a few: the nominal model and
        #: the learned versions the gate alternates with must not each cost a DARE per switch)
        self._terminal: dict[object, FloatArray] = {}
        settings: dict[str, Any] = {
            "max_iter": self.config.solver_max_iter,
            "tol_gap_abs": self.config.solver_tol,
            "tol_gap_rel": self.config.solver_tol,
            "tol_feas": self.config.solver_tol,
            # measured (tools/bench_mpc.py): explicit zeros of structured Jacobians dropped and
            # no iterative refinement of the KKT solves (it only polished digits below the 1e-5
            # tolerance: u0 moved by < 1e-7) cut the time per interior-point iteration
            "input_sparse_dropzeros": True,
            "iterative_refinement_enable": False,
        }
        if self.config.solver_time_limit_s is not None:
            settings["time_limit"] = self.config.solver_time_limit_s
        if self.config.solver == "osqp":
            settings = {
                "max_iter": max(self.config.solver_max_iter, 4000),
                "eps_abs": self.config.solver_tol,
                "eps_rel": self.config.solver_tol,
                "polish": True,
            }
            if self.config.solver_time_limit_s is not None:
                settings["time_limit"] = self.config.solver_time_limit_s
        self._settings = settings
        self._persistent = (
            _ClarabelQP(settings)
            if self.config.solver == "clarabel" and self.config.persistent_solver
            else None
        )
        #: keys of the models whose Jacobian sparsity is in the persistent solver's pattern
        self._probed: dict[object, None] = {}
        #: bumped whenever the stored plan changes (a preparation shifted from it goes stale)
        self._plan_serial = 0
        #: the next step's preparation phase (:meth:`prepare_next`), if any
        self._prepared: _Preparation | None = None
        #: preparations made but not used (model, plan or pattern changed): those steps
        #: linearised the whole horizon
        self.preparations_unused = 0
        #: prepared steps whose measured state lay beyond ``RTI_TOLERANCE`` of the prediction:
        #: only their first stage was linearised again (:meth:`_refresh_first_stage`)
        self.first_stage_refreshes = 0

    def _probe_pattern(self, model: DiscreteModel, x_bar: FloatArray, u_bar: FloatArray) -> None:
        """Set the QP pattern to the Jacobians' structural sparsity (seeded random probe).

        Each solve still widens the pattern if an entry outside it is non-zero, so the QP is
        exact whatever the probe missed.
        """
        a_mask, b_mask = self._sparsity(model, x_bar[:3], u_bar[:3])
        self._add_pattern(_model_key(model), a_mask, b_mask)

    def _sparsity(
        self, model: DiscreteModel, x_pts: FloatArray, u_pts: FloatArray
    ) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
        """Return the structural masks of A and B probed about 3 points (reads config only)."""
        rng = np.random.default_rng(0)
        assert self.config.input_scale is not None
        xs = x_pts + 0.1 * rng.standard_normal((3, NX))
        us = u_pts + 0.1 * np.asarray(self.config.input_scale) * rng.standard_normal((3, NU))
        try:
            _, a, b = (np.asarray(v, dtype=float) for v in model.linearize(xs, us))
            a_mask = np.any(a != 0.0, axis=0) | ~np.isfinite(a).all(axis=0)
            b_mask = np.any(b != 0.0, axis=0) | ~np.isfinite(b).all(axis=0)
        except Exception:
            _LOG.exception("Jacobian sparsity probe failed; using a dense pattern")
            a_mask = np.ones((NX, NX), dtype=bool)
            b_mask = np.ones((NX, NU), dtype=bool)
        return a_mask, b_mask

    def _add_pattern(
        self, key: object, a_mask: NDArray[np.bool_], b_mask: NDArray[np.bool_]
    ) -> None:
        qp = self._qp
        if self._probed:  # later models: grow only (no pattern churn)
            a_mask, b_mask = a_mask | qp.a_mask, b_mask | qp.b_mask
        qp.set_pattern(a_mask, b_mask)
        _remember(self._probed, key, None)

    def prepare(self, model: DiscreteModel) -> PreparedModel:
        """Compute what a solve needs per model, away from the control tick.

        The 'lqr' terminal weight (a DARE) and the Jacobian sparsity probe cost a few ms each
        time the MPC meets a model it has not planned with; a learner publishing a new version
        every few ticks would put that on the tick. This reads only the configuration (safe to
        call from the learner's thread); hand the result to :meth:`adopt` on the control thread.
        """
        x_h = np.zeros((3, NX))
        try:
            u_h = np.tile(np.asarray(model.trim_input(x_h[0]), dtype=float).reshape(NU), (3, 1))
        except Exception:
            u_h = np.zeros((3, NU))
        a_mask, b_mask = self._sparsity(model, x_h, u_h)
        p0 = self._lqr_terminal(model) if self.config.terminal_cost == "lqr" else None
        return PreparedModel(_model_key(model), p0, a_mask, b_mask)

    def adopt(self, prepared: PreparedModel) -> None:
        """Install a :meth:`prepare` result (control thread; cheap: caches and a mask union)."""
        if prepared.terminal_p0 is not None:
            _remember(self._terminal, prepared.key, prepared.terminal_p0)
        if prepared.key not in self._probed:
            self._add_pattern(prepared.key, prepared.a_mask, prepared.b_mask)

    @property
    def horizon(self) -> int:
        """Return the horizon N."""
        return self.config.horizon

    def reset(self) -> None:
        """Forget the stored plan (next solve starts cold from the trim input)."""
        self._plan_u = None
        self._plan_x = None
        self._plan_age = 0
        self._plan_serial += 1
        self._prepared = None

    def last_plan(self) -> FloatArray | None:
        """Return the states x_0..x_N (N+1, 12) of the plan the last solve made, or None.

        None when there is none or the last step fell back (the plan is then a shifted one).
        """
        if self._plan_x is None or self._plan_age != 0:
            return None
        return self._plan_x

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
        if self._plan_u is None or self._plan_x is None:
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
        lin = self._linearize(model, x_bar, u_bar)
        if lin is None:
            return False
        f, a, b = lin
        m_data, beq = self._structure(model, x_bar, u_bar, a, b)
        if self._persistent is not None:
            self._persistent.load_constraints(self._qp, m_data)
        self._prepared = _Preparation(
            _model_key(model), self._plan_serial, self._qp.pattern_version, x_bar, u_bar,
            f, a, b, m_data, beq, self._time_fn() - t0,
        )
        return True

    def _take_preparation(
        self, model: DiscreteModel, x0: FloatArray
    ) -> tuple[_Preparation | None, float | None]:
        """Return (the preparation if it was made for this solve, [s] its first-stage refresh).

        Made for it: same model, plan and pattern. A measured state x0 beyond
        ``RTI_TOLERANCE`` of the predicted one gets its first stage linearised again (the
        time it took; None: not refreshed).
        """
        prep, self._prepared = self._prepared, None
        if prep is None:
            return None, None
        if (
            prep.plan_serial != self._plan_serial
            or prep.pattern_version != self._qp.pattern_version
            or prep.key != _model_key(model)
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
        self, model: DiscreteModel, x0: FloatArray, prep: _Preparation
    ) -> _Preparation | None:
        """Return the preparation with stage 0 of eq. (19) linearised at the measured x0.

        The later stages stay linearised at the shifted plan, the points a cold step (whose
        initial guess is the same shifted plan from x0) linearises them at: the QP is the cold
        step's but for the wrap of the angles, for one model evaluation instead of N. None if
        the model fails there (the step then linearises itself).
        """
        lin = self._linearize(model, x0[None], prep.u_bar[:1])
        if lin is None:
            return None
        f, a, b = prep.f.copy(), prep.a.copy(), prep.b.copy()
        f[0], a[0], b[0] = lin[0][0], lin[1][0], lin[2][0]
        x_bar = prep.x_bar.copy()
        x_bar[0] = x0
        m_data, beq = self._structure(model, x_bar, prep.u_bar, a, b)
        return replace(prep, pattern_version=self._qp.pattern_version, x_bar=x_bar, f=f, a=a,
                       b=b, m_data=m_data, beq_jac=beq)

    def _lqr_terminal(self, model: DiscreteModel) -> FloatArray:
        """Return the DARE cost-to-go P0 (12, 12) of the model linearised at hover, yaw 0."""
        qp = self._qp
        x_h = np.zeros(NX)
        try:
            u_h = np.asarray(model.trim_input(x_h), dtype=float).reshape(NU)
            _, a, b = (np.asarray(v, dtype=float) for v in model.linearize(x_h[None], u_h[None]))
            q_x = np.diag(np.asarray(self.config.state_weights)) + 1e-9 * np.eye(NX)
            r_u = np.diag(qp.wq + qp.wr + 1e-9)
            p0 = np.asarray(sla.solve_discrete_are(a.reshape(NX, NX), b.reshape(NX, NU), q_x, r_u))
            p0 = 0.5 * (p0 + p0.T)
            if not np.all(np.isfinite(p0)) or np.min(np.linalg.eigvalsh(p0)) < -1e-9:
                raise np.linalg.LinAlgError("DARE solution not finite / not PSD")
            return p0
        except Exception as exc:  # a learned model may not be stabilisable: fall back, log
            _LOG.warning("LQR terminal cost unavailable (%s); using the scaled stage weight", exc)
            return qp.p_scaled.copy()

    def terminal_weight(self, model: DiscreteModel, yaw_rad: float) -> FloatArray:
        """Return the terminal weight (12, 12) on e_N for a model at reference yaw (rad).

        'lqr': P(ψ) = Tᵀ P0 T with T rotating the north/east position and velocity errors by
        −ψ (the models are yaw-equivariant); P0 is cached per model object.
        """
        if self.config.terminal_cost == "scaled":
            return self._qp.p_scaled
        key = _model_key(model)
        p0 = self._terminal.get(key)
        if p0 is None:
            p0 = self._lqr_terminal(model)
            _remember(self._terminal, key, p0)
        c, s = math.cos(yaw_rad), math.sin(yaw_rad)
        t = np.eye(NX)
        for i in (0, 3):  # rows: body-yaw frame components = Rz(−ψ) · NED components
            t[i, i], t[i, i + 1] = c, s
            t[i + 1, i], t[i + 1, i + 1] = -s, c
        return np.asarray(t.T @ p0 @ t)

    # ------------------------------------------------------------------------------------
    def _validate(
        self, x0: ArrayLike, x_ref: ArrayLike, model: DiscreteModel, u_prev: ArrayLike | None
    ) -> tuple[FloatArray, FloatArray, FloatArray | None]:
        n = self.config.horizon
        x = np.asarray(x0, dtype=float)
        if x.shape != (NX,):
            raise InputError(f"x0 must have shape ({NX},), got {x.shape}")
        _check_finite("x0", x)
        ref = np.asarray(x_ref, dtype=float)
        if ref.shape == (n + 1, NX):
            ref = ref[1:]
        if ref.shape != (n, NX):
            raise InputError(
                f"x_ref must have shape ({n}, {NX}) or ({n + 1}, {NX}), got {ref.shape}"
            )
        _check_finite("x_ref", ref)
        up: FloatArray | None = None
        if u_prev is not None:
            up = np.asarray(u_prev, dtype=float)
            if up.shape != (NU,):
                raise InputError(f"u_prev must have shape ({NU},), got {up.shape}")
            _check_finite("u_prev", up)
        if Interface(model.interface) is not self.config.interface:
            raise InputError(
                f"model.interface {model.interface!r} does not match the MPC's "
                f"{self.config.interface.value!r}"
            )
        return x, ref, up

    def hover_input(self, x0: FloatArray, model: DiscreteModel) -> FloatArray:
        """Return the model's trim input at x0, clipped to the bounds (nominal if not finite)."""
        qp = self._qp
        try:
            u = np.asarray(model.trim_input(x0), dtype=float).reshape(NU)
        except Exception:  # a broken learned model must not take the fallback down with it
            _LOG.exception("model.trim_input failed; using the nominal hover input")
            u = np.full(NU, np.nan)
        if not np.all(np.isfinite(u)):
            x_safe = np.where(np.isfinite(x0), x0, 0.0)
            u = nominal_model(self.config.interface).trim_input(x_safe)
        return np.clip(u, qp.u_lo, qp.u_hi)

    def _initial_guess(
        self, x0: FloatArray, model: DiscreteModel
    ) -> tuple[FloatArray, FloatArray]:
        """Return the linearisation trajectory (x̄ (N,12), ū (N,4)): the shifted plan, else trim."""
        n = self.config.horizon
        if self._plan_u is not None and self._plan_x is not None and self._plan_age < n - 1:
            s = self._plan_age + 1
            u_bar = np.vstack([self._plan_u[s:], np.repeat(self._plan_u[-1:], s, axis=0)])
            x_tail = np.vstack([self._plan_x[s + 1 :], np.repeat(self._plan_x[-1:], s, axis=0)])
            x_bar = np.vstack([x0[None], x_tail[: n - 1]])
            # keep the angles continuous with the measured state (it is wrapped, the plan is not)
            d = x_bar[1:, _ANGLES] - x0[_ANGLES]
            x_bar[1:, _ANGLES] = x0[_ANGLES] + (d + np.pi) % (2.0 * np.pi) - np.pi
            if self.config.interface is Interface.ATTITUDE:
                du = u_bar[:, 3] - x0[YAW]
                u_bar[:, 3] = x0[YAW] + (du + np.pi) % (2.0 * np.pi) - np.pi
            return x_bar, u_bar
        u_trim = self.hover_input(x0, model)
        u_bar = np.tile(u_trim, (n, 1))
        x_bar = np.empty((n, NX))
        x_bar[0] = x0
        xk = x0[None]
        for k in range(1, n):
            xk = np.asarray(model.predict(xk, u_trim[None]), dtype=float).reshape(1, NX)
            x_bar[k] = xk[0]
        return x_bar, u_bar

    def _linearize(
        self, model: DiscreteModel, x_bar: FloatArray, u_bar: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray] | None:
        """Return (f (N,12), A (N,12,12), B (N,12,4)) of eq. (19) at (x̄, ū), or None.

        None if the model raised (logged) or returned mis-shaped or non-finite values.
        """
        n = len(x_bar)
        try:
            f, a, b = (np.asarray(v, dtype=float) for v in model.linearize(x_bar, u_bar))
        except Exception:
            _LOG.exception("model.linearize failed")
            return None
        ok = (f.shape == (n, NX) and a.shape == (n, NX, NX) and b.shape == (n, NX, NU)
              and all(bool(np.isfinite(v).all()) for v in (f, a, b)))
        return (f, a, b) if ok else None

    def _structure(
        self, model: DiscreteModel, x_bar: FloatArray, u_bar: FloatArray, a: FloatArray,
        b: FloatArray,
    ) -> tuple[FloatArray, FloatArray]:
        """Return (M data, the Jacobian terms of b_eq (N, 12)) of the QP linearised at (x̄, ū).

        The terms are −A_k x̄_k − B_k ū_k (k ≥ 1) and −B_0 ū_0; ``_solve_qp`` adds f_k and the
        initial-state term A_0 (x_0 − x̄_0).
        """
        qp = self._qp
        beq = -np.einsum("kij,kj->ki", b, u_bar)
        beq[1:] -= np.einsum("kij,kj->ki", a[1:], x_bar[1:])
        if self._persistent is not None:
            if _model_key(model) not in self._probed:
                self._probe_pattern(model, x_bar, u_bar)
            qp.widen_pattern(a, b)
        return qp.constraint_data(a, b), beq

    def _solve_qp(
        self,
        x0: FloatArray,
        ref: FloatArray,
        x_bar: FloatArray,
        u_bar: FloatArray,
        f: FloatArray,
        a: FloatArray,
        model: DiscreteModel,
        u_prev: FloatArray | None,
        p_terminal: FloatArray,
        m_data: FloatArray,
        beq_jac: FloatArray,
    ) -> tuple[FloatArray | None, str, int, float]:
        qp = self._qp
        n = self.config.horizon
        # angles of the targets wrapped about the predicted linearisation point
        anchor = f
        ref_adj = ref.copy()
        d = ref[:, _ANGLES] - anchor[:, _ANGLES]
        ref_adj[:, _ANGLES] = anchor[:, _ANGLES] + (d + np.pi) % (2.0 * np.pi) - np.pi
        # one trim per solve (a learned model's trim may be an iterative solve): level hover is
        # translation-invariant; with the attitude interface its yaw set-point follows S^d_k
        try:
            trim = np.asarray(model.trim_input(ref_adj[0]), dtype=float).reshape(NU)
        except Exception:  # a broken model's trim is a fallback, like its linearisation
            _LOG.exception("model.trim_input failed")
            return None, "model.trim_input failed", 0, math.nan
        u_trim = np.tile(trim, (n, 1))
        if self.config.interface is Interface.ATTITUDE:
            u_trim[:, 3] += ref_adj[:, YAW] - ref_adj[0, YAW]
        if not np.all(np.isfinite(u_trim)):
            return None, "non-finite trim input", 0, math.nan
        q = np.zeros(qp.nz)
        q_u = -2.0 * qp.wq * u_trim
        u_first = u_prev if u_prev is not None else u_bar[0]
        q_u[0] += -2.0 * qp.wr * u_first
        q[: qp.ix] = q_u.ravel()
        q_x = -2.0 * qp.r_stage * ref_adj
        q_x[-1] = -2.0 * (p_terminal @ ref_adj[-1])
        q[qp.ix : qp.is_] = q_x.ravel()
        q[qp.is_ :] = qp.q_slack
        # b_k = f_k − A_k x̄_k − B_k ū_k (k ≥ 1); b_0 = f_0 − B_0 ū_0 + A_0 (x_0 − x̄_0): the
        # measured x_0 enters linearly (x̄_0 = x_0 unless the QP was prepared about a prediction)
        beq = f + beq_jac
        beq[0] += a[0] @ state_deviation(x0, x_bar[0])
        p_data = qp.hessian_data(p_terminal)
        const = float(
            np.sum(qp.r_stage[:-1] * ref_adj[:-1] ** 2)
            + ref_adj[-1] @ p_terminal @ ref_adj[-1]
            + np.sum(qp.wq * u_trim**2)
            + np.sum(qp.wr * u_first**2)
        )
        if self._persistent is not None:
            try:
                z, status, iters, obj = self._persistent.solve(
                    qp, p_data, q, m_data, np.concatenate([beq.ravel(), qp.h])
                )
            except Exception as exc:  # solver failures are an outcome, not a crash
                _LOG.warning("Clarabel raised %s: %s", type(exc).__name__, exc)
                self._persistent = _ClarabelQP(self._settings)
                return None, f"error: {type(exc).__name__}", 0, math.nan
            if status not in ("Solved", "AlmostSolved") or z is None or not np.all(np.isfinite(z)):
                return None, status or "failed", iters, math.nan
            return z, status, iters, obj + const
        p_mat = qp.P.copy()
        p_mat.data = p_data
        m_mat = qp.M.copy()
        m_mat.data = m_data
        a_eq = m_mat[: qp.n_eq]
        g_mat = m_mat[qp.n_eq :]
        problem = Problem(p_mat, q, g_mat, qp.h, a_eq, beq.ravel())
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                sol = solve_problem(problem, solver=self.config.solver, **self._settings)
            except Exception as exc:  # solver build failures are an outcome, not a crash
                _LOG.warning("QP solver raised %s: %s", type(exc).__name__, exc)
                return None, f"error: {type(exc).__name__}", 0, math.nan
        for w in caught:
            _LOG.debug("qpsolvers: %s", w.message)
        status = str(sol.extras.get("status", "")) if sol.extras else ""
        iters = int(sol.extras.get("iterations", 0)) if sol.extras else 0
        ok = sol.found or status.endswith("AlmostSolved")
        if not ok or sol.x is None or not np.all(np.isfinite(sol.x)):
            return None, status or "failed", iters, math.nan
        z = np.asarray(sol.x, dtype=float)
        cost = float(sol.obj) + const if sol.obj is not None else math.nan
        return z, status, iters, cost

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
        x, ref, up = self._validate(x0, x_ref, model, u_prev)
        cfg = self.config
        n = cfg.horizon
        qp = self._qp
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
        p_terminal = self.terminal_weight(model, float(ref[-1, YAW]))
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
                lin = self._linearize(model, x_bar, u_bar)
                t1 = self._time_fn()
                lin_time += t1 - t0
                if lin is None:
                    solver_status = "model returned non-finite or mis-shaped linearisation"
                    z = None
                    break
                f, a, b = lin
                m_data, beq_jac = self._structure(model, x_bar, u_bar, a, b)
            z_new, solver_status, solver_iters, cost = self._solve_qp(
                x, ref, x_bar, u_bar, f, a, model, up, p_terminal, m_data, beq_jac
            )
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
            if qp.n_soft > _SOFT_INDICES.size:
                violation["altitude_floor_m"] = float(over[:, 6:].max())
            self._plan_u, self._plan_x, self._plan_age = u_plan, x_plan, 0
            self._plan_serial += 1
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
        n = self.config.horizon
        if self._plan_u is not None and self._plan_x is not None and self._plan_age < n - 1:
            self._plan_age += 1
            self._plan_serial += 1
            s = self._plan_age
            u_plan = np.vstack([self._plan_u[s:], np.repeat(self._plan_u[-1:], s, axis=0)])
            x_plan = np.vstack([x[None], self._plan_x[s + 1 :],
                                np.repeat(self._plan_x[-1:], s, axis=0)])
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


@dataclass(frozen=True)
class BenchmarkReport:
    """Timing and tracking figures of a closed-loop run of the MPC on a model (milliseconds)."""

    steps: int
    horizon: int
    interface: str
    total_ms_p50: float
    total_ms_p99: float
    linearize_ms_p50: float
    linearize_ms_p99: float
    solve_ms_p50: float
    solve_ms_p99: float
    #: fraction of steps with status SOLVED
    solved_fraction: float
    #: [m] RMS position error over the second half of the run
    position_rms_m: float
    #: [m/s] largest velocity excess over (24) of the flown trajectory
    velocity_excess_m_s: float
    #: [rad/s] largest Euler-rate excess over (25) of the flown trajectory
    euler_rate_excess_rad_s: float


def benchmark_closed_loop(
    config: MPCConfig | None = None,
    *,
    steps: int = 500,
    start_offset_ned_m: tuple[float, float, float] = (2.0, 0.0, 0.0),
    model: DiscreteModel | None = None,
    time_fn: Callable[[], float] = time.perf_counter,
) -> BenchmarkReport:
    """Return p50/p99 step timings of the MPC flying the helix (eq. 27) on a model in closed loop.

    The plant is the prediction model itself (nominal by default), started at rest
    ``start_offset_ned_m`` away from the helix's first point. ``tools/bench_mpc.py`` wraps this.
    """
    from pmpc_offboard.algorithm.references import Helix  # local: only the benchmark needs it

    cfg = config if config is not None else MPCConfig()
    if not (isinstance(steps, int) and steps >= 2):
        raise ConfigError(f"steps must be an integer >= 2, got {steps!r}")
    mdl = model if model is not None else nominal_model(cfg.interface)
    ref = Helix()
    mpc = LinearTimeVaryingMPC(cfg, time_fn=time_fn)
    n = cfg.horizon
    x = np.zeros(NX)
    x[:3] = ref.target_states([0.0])[0, :3] + np.asarray(start_offset_ned_m, dtype=float)
    u_prev: FloatArray | None = None
    tot, lin, sol, err = [], [], [], []
    solved = 0
    v_exc = 0.0
    r_exc = 0.0
    soft_lo = np.r_[cfg.velocity_min_m_s, cfg.euler_rate_min_rad_s]
    soft_hi = np.r_[cfg.velocity_max_m_s, cfg.euler_rate_max_rad_s]
    for k in range(steps):
        t_s = k * mdl.dt_s
        targets = ref.target_states(t_s + mdl.dt_s * np.arange(1, n + 1))
        res = mpc.solve(x, targets, mdl, u_prev)
        tot.append(res.total_time_s)
        lin.append(res.linearize_time_s)
        sol.append(res.solve_time_s)
        solved += res.status is MPCStatus.SOLVED
        u_prev = res.u0
        x = np.asarray(mdl.predict(x[None], res.u0[None]), dtype=float)[0]
        over = np.maximum(np.maximum(x[_SOFT_INDICES] - soft_hi, soft_lo - x[_SOFT_INDICES]), 0.0)
        v_exc = max(v_exc, float(over[:3].max()))
        r_exc = max(r_exc, float(over[3:].max()))
        if k >= steps // 2:
            err.append(float(np.sum((x[:3] - ref.target_states([t_s + mdl.dt_s])[0, :3]) ** 2)))

    def pct(v: list[float], q: float) -> float:
        return float(np.percentile(np.asarray(v) * 1e3, q))

    return BenchmarkReport(
        steps=steps,
        horizon=n,
        interface=cfg.interface.value,
        total_ms_p50=pct(tot, 50),
        total_ms_p99=pct(tot, 99),
        linearize_ms_p50=pct(lin, 50),
        linearize_ms_p99=pct(lin, 99),
        solve_ms_p50=pct(sol, 50),
        solve_ms_p99=pct(sol, 99),
        solved_fraction=solved / steps,
        position_rms_m=math.sqrt(float(np.mean(err))),
        velocity_excess_m_s=v_exc,
        euler_rate_excess_rad_s=r_exc,
    )
