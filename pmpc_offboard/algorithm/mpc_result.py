"""Outcome of one LTV-MPC step: its status (solved or which fallback) and the plan behind it."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


class MPCStatus(StrEnum):
    """Outcome of one MPC step (a value, not an exception: an infeasible QP is expected)."""

    #: The QP was solved; u0 is its first input.
    SOLVED = "solved"
    #: The QP failed; u0 is the next input of the last solved plan.
    FALLBACK_PREVIOUS = "fallback_previous"
    #: The QP failed and no usable plan was left; u0 is the model's hover (trim) input.
    FALLBACK_HOVER = "fallback_hover"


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

