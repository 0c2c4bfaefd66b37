"""Scalar helpers of the autopilot's 1 kHz loops: clamping, degrees, checked inputs."""

from __future__ import annotations

import math
from typing import Final

import numpy as np
from numpy.typing import ArrayLike

from pmpc_offboard.errors import InputError

__all__ = ["DEG", "clamp", "finite_scalar", "finite_vec"]

#: [rad/deg] PX4 gives angles and rate limits in degrees.
DEG: Final = math.pi / 180.0


def clamp(v: float, lo: float, hi: float) -> float:
    """Return ``v`` limited to [lo, hi] (floats only: cheaper than min/max at 1 kHz)."""
    return lo if v < lo else hi if v > hi else v


def finite_vec(name: str, value: ArrayLike | None, n: int) -> tuple[float, ...] | None:
    """Return ``value`` as ``n`` finite floats (None stays None); InputError naming ``name``."""
    if value is None:
        return None
    try:
        arr = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name}: {value!r} is not a vector of {n} numbers") from exc
    if arr.shape != (n,):
        raise InputError(f"{name}: expected {n} values, got shape {np.shape(value)}")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{name}: {arr.tolist()} is not finite")
    return tuple(float(v) for v in arr)


def finite_scalar(name: str, value: float) -> float:
    """Return ``value`` as a finite float; InputError naming ``name`` otherwise."""
    try:
        v = float(value)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name}: {value!r} is not a number") from exc
    if not math.isfinite(v):
        raise InputError(f"{name}: {value!r} is not finite")
    return v
