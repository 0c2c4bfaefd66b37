"""Reading a controller step's result (a ``ControlStep`` or a fake): its fields, status, plan.

The loop treats the result as duck-typed: a missing field reads as its default, so a test's
fake controller or the controller process's reply work alike.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


def step_field(obj: Any, name: str, default: Any) -> Any:
    """Return ``obj.name``, or ``default`` if ``obj`` is None or has no such field."""
    return getattr(obj, name, default) if obj is not None else default


def float_or_nan(v: Any) -> float:
    """Return ``v`` as a float, NaN if it is None or not a number."""
    try:
        return float(v) if v is not None else math.nan
    except (TypeError, ValueError):
        return math.nan


def status_name(status: Any) -> str:
    """Return the lower-case name of a step status (an enum or a string; "" for None)."""
    if status is None:
        return ""
    return str(getattr(status, "name", status)).lower()


def input_plan(res: Any) -> FloatArray | None:
    """Return the step's input plan (N, 4) (eq. 19), or None if it has no finite one."""
    plan = step_field(step_field(res, "mpc", None), "u_plan", None)
    try:
        arr = np.asarray(plan, dtype=float)
    except (TypeError, ValueError):
        arr = np.empty(0)
    ok = arr.ndim == 2 and arr.shape[1] == 4 and bool(np.isfinite(arr).all())
    return arr if ok else None
