"""The input flown on a tick without a fresh step: the last step's plan, then the last setpoint.

A step over its budget (or still running) is replaced within its tick by the last fresh step's
input plan (eq. 19) as of this tick, i.e. what the MPC meant to apply now; once the plan is used
up (N ticks), by the last setpoint sent; before any, by hover. Pure.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pmpc_offboard.service.step_result import input_plan

FloatArray = NDArray[np.float64]


class PlanFallback:
    """The last fresh step's input plan and the ticks flown since it was solved."""

    def __init__(self) -> None:
        self._plan_u: FloatArray | None = None
        self._age = 0

    def remember(self, res: Any) -> None:
        """Keep a fresh step's input plan (N, 4) for the fallback of later late ticks."""
        self._plan_u = input_plan(res)
        self._age = 0

    def clear(self) -> None:
        """Forget the plan (it is for a state before a gap or a hover)."""
        self._plan_u = None

    def next_input(
        self, last_sent_u: FloatArray | None, hover_u: Callable[[], FloatArray]
    ) -> FloatArray:
        """Return the input for this tick without a fresh step (module docstring).

        ``last_sent_u`` is the last setpoint sent (None before any), ``hover_u()`` the hover
        setpoint at the current yaw.
        """
        self._age += 1
        plan = self._plan_u
        if plan is not None and self._age < len(plan):
            return np.asarray(plan[self._age], dtype=float).copy()
        if last_sent_u is not None:
            return last_sent_u.copy()
        return hover_u()
