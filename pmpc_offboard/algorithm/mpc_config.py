"""Configuration of the LTV-MPC (paper Sec. 3.3 and Sec. 4): weights, bounds, slacks, solver.

The paper's weights (26) are 2×2 matrices Q = 10·I (input) and R = I (tracking) of unstated
dimensions; they cannot be applied literally to a 12-state, 4-input problem. The defaults keep their
roles (R weighs the tracking error, Q the input) and were tuned by closed-loop simulation (see
``DEFAULT_STATE_WEIGHTS``); inputs are weighted after scaling by σ (half the input range), so the
input weights are interface-independent.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Final

from pmpc_offboard.algorithm.layout import NU, NX, Interface
from pmpc_offboard.algorithm.quadrotor import input_bounds
from pmpc_offboard.errors import ConfigError

TERMINAL_COSTS: Final = ("lqr", "scaled")
#: QP backends ``MPCConfig.solver`` selects (``qp_backends.make_backend``): 'clarabel' (the
#: reference, persistent), 'condensed_daqp' (inputs only, active set, exact), 'piqp' (persistent,
#: sparse), and fresh solves through qpsolvers of
#: 'osqp', 'proxqp', 'highs', 'daqp' (benchmark candidates).
SOLVERS: Final = ("clarabel", "condensed_daqp", "piqp", "osqp", "proxqp", "highs", "daqp")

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
    #: QP backend (``SOLVERS``, ``qp_backends``): "clarabel" (the reference and default),
    #: "condensed_daqp", "piqp", or a candidate solved afresh through qpsolvers ("osqp",
    #: "proxqp", "highs", "daqp", warm-started from the shifted plan where the solver takes
    #: one). For OSQP, ``solver_max_iter`` is raised to at least 4000 (ADMM needs far more,
    #: cheaper, iterations) and ``solver_tol`` is its eps_abs/eps_rel.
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
        if self.solver not in SOLVERS:
            raise ConfigError(f"solver must be one of {SOLVERS}, got {self.solver!r}")
        lim = self.solver_time_limit_s
        if lim is not None and not (math.isfinite(lim) and lim > 0.0):
            raise ConfigError(f"solver_time_limit_s must be > 0 or None, got {lim!r}")


