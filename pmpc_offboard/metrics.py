"""Tracking metrics shared by the in-process reproduction, the daemon's summary and the benchmarks.

Every figure is computed from sampled time series; one definition serves every caller so that
``rmse_m.post_change`` means the same thing in ``reproduce``, ``fly`` and ``bench``.

Phase windows follow the paper's experiment (Sec. 4): with a dynamics change at ``change_t_s``
(10 s) and a disturbance at ``disturbance_t_s`` (20 s):

- ``full``: t >= ``settle_t_s`` (5 s) — the first seconds are the approach to the reference;
- ``pre_change``: [5 s, change);
- ``change_transient``: [change, change + 2 s) — where the speed of adaptation shows;
- ``post_change``: [change + 2 s, disturbance);
- ``disturbance_transient``: [disturbance, disturbance + 3 s);
- ``post_disturbance``: [disturbance + 3 s, end].

A phase that starts after the end of the run has no RMSE (None).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pmpc_offboard.errors import InputError

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class PhaseSchedule:
    """Event times that define the metric phases, in s of experiment time."""

    #: [s] end of the initial approach; ``full`` starts here.
    settle_t_s: float = 5.0
    #: [s] time of the in-flight dynamics change (None: no change).
    change_t_s: float | None = 10.0
    #: [s] time of the external disturbance (None: no disturbance).
    disturbance_t_s: float | None = 20.0
    #: [s] settling margin after the change excluded from ``post_change``.
    post_change_margin_s: float = 2.0
    #: [s] settling margin after the disturbance excluded from ``post_disturbance``.
    post_disturbance_margin_s: float = 3.0

    def windows(self, t_end_s: float) -> dict[str, tuple[float, float]]:
        """Return half-open windows ``{phase: (t_start_s, t_stop_s)}``."""
        out: dict[str, tuple[float, float]] = {"full": (self.settle_t_s, math.inf)}
        change = self.change_t_s
        dist = self.disturbance_t_s
        first_event = min((e for e in (change, dist) if e is not None), default=math.inf)
        out["pre_change"] = (self.settle_t_s, min(first_event, t_end_s + 1.0))
        if change is not None:
            stop = dist if dist is not None and dist > change else math.inf
            out["change_transient"] = (change, min(change + self.post_change_margin_s, stop))
            out["post_change"] = (change + self.post_change_margin_s, stop)
        if dist is not None:
            out["disturbance_transient"] = (dist, dist + self.post_disturbance_margin_s)
            out["post_disturbance"] = (dist + self.post_disturbance_margin_s, math.inf)
        return out


def _as_series(t_s: ArrayLike, values: ArrayLike, name: str) -> tuple[FloatArray, FloatArray]:
    t = np.asarray(t_s, dtype=float)
    v = np.asarray(values, dtype=float)
    if t.ndim != 1 or v.shape[0] != t.shape[0]:
        raise InputError(f"{name}: expected {t.shape[0]} samples matching t_s, got shape {v.shape}")
    if t.size and np.any(np.diff(t) < 0):
        raise InputError("t_s must be non-decreasing")
    return t, v


def position_error_m(pos_ned_m: ArrayLike, ref_pos_ned_m: ArrayLike) -> FloatArray:
    """Return the 3-D Euclidean position error in m per sample, shape (T,)."""
    p = np.asarray(pos_ned_m, dtype=float)
    r = np.asarray(ref_pos_ned_m, dtype=float)
    if p.shape != r.shape or p.ndim != 2 or p.shape[1] != 3:
        raise InputError(f"positions must both be (T, 3); got {p.shape} and {r.shape}")
    return np.asarray(np.linalg.norm(p - r, axis=1))


def rolling_mean(t_s: FloatArray, values: FloatArray, window_s: float) -> FloatArray:
    """Return the trailing mean of ``values`` over ``window_s`` seconds at every sample."""
    csum = np.concatenate([[0.0], np.cumsum(values)])
    start = np.searchsorted(t_s, t_s - window_s, side="right")
    idx = np.arange(t_s.size)
    count = idx + 1 - start
    return np.asarray((csum[idx + 1] - csum[start]) / np.maximum(count, 1))


def convergence_time_s(
    t_s: FloatArray, err_m: FloatArray, threshold_m: float = 0.1, hold_s: float = 2.0
) -> float | None:
    """Return the first time after which the error stays below threshold for ``hold_s``, else None.

    With the defaults: the first time after which the error stays below 0.1 m for 2 s.
    """
    below = err_m < threshold_m
    n = t_s.size
    i = 0
    while i < n:
        if not below[i]:
            i += 1
            continue
        j = i
        while j < n and below[j]:
            if t_s[j] - t_s[i] >= hold_s:
                return float(t_s[i])
            j += 1
        i = j + 1
    return None


def recovery_time_s(
    t_s: FloatArray,
    err_m: FloatArray,
    event_t_s: float,
    until_t_s: float,
    floor_m: float = 0.0,
    factor: float = 1.2,
    window_s: float = 1.0,
) -> float | None:
    """Return the time [s] from an event until the 1 s rolling error is back at its pre-event level.

    Threshold = max(``floor_m``, ``factor`` x the rolling error just before the event): back
    within 20 % of how well the vehicle tracked before it, however small that was. The error is
    "back" at the first time after which the rolling error stays below the threshold until
    ``until_t_s`` (the next event or the end); 0.0 if it never rose above it, None if it never
    came back before ``until_t_s`` (a controller that settles worse than before never recovers).
    """
    roll = rolling_mean(t_s, err_m, window_s)
    before = np.nonzero(t_s < event_t_s)[0]
    pre_level = float(roll[before[-1]]) if before.size else 0.0
    threshold = max(floor_m, factor * pre_level)
    mask = (t_s >= event_t_s) & (t_s < until_t_s)
    idx = np.nonzero(mask)[0]
    if idx.size == 0:
        return None
    above = idx[roll[idx] >= threshold]
    if above.size == 0:
        return 0.0
    last = int(above[-1])
    if last == idx[-1]:
        return None
    return float(t_s[last + 1] - event_t_s)


def percentiles_ms(samples_s: Sequence[float] | FloatArray) -> dict[str, float | None]:
    """Return ``{"p50", "p99", "max"}`` in ms of durations given in s (None where empty)."""
    a = np.asarray(samples_s, dtype=float) * 1e3
    if a.size == 0:
        return {"p50": None, "p99": None, "max": None}
    return {
        "p50": float(np.percentile(a, 50)),
        "p99": float(np.percentile(a, 99)),
        "max": float(np.max(a)),
    }


def tracking_metrics(
    t_s: ArrayLike,
    pos_ned_m: ArrayLike,
    ref_pos_ned_m: ArrayLike,
    schedule: PhaseSchedule | None = None,
) -> dict[str, Any]:
    """Return the tracking figures of one run (JSON-ready; m and s).

    Keys: ``rmse_m`` {phase: RMSE of the 3-D position error}, ``mean_err_m``, ``max_err_m`` (over
    ``full``), ``convergence_time_s``, ``recovery_time_s`` {``change``, ``disturbance``: None
    if the error never came back to its pre-event level; an event after the end of the run
    has no key}.
    """
    sched = schedule or PhaseSchedule()
    t, pos = _as_series(t_s, pos_ned_m, "pos_ned_m")
    err = position_error_m(pos, ref_pos_ned_m)
    if not np.all(np.isfinite(err)):
        raise InputError("position or reference contains non-finite values")
    t_end = float(t[-1]) if t.size else 0.0
    rmse: dict[str, float | None] = {}
    for phase, (lo, hi) in sched.windows(t_end).items():
        m = (t >= lo) & (t < hi)
        rmse[phase] = float(np.sqrt(np.mean(err[m] ** 2))) if np.any(m) and lo <= t_end else None
    full = t >= sched.settle_t_s
    out: dict[str, Any] = {
        "rmse_m": rmse,
        "mean_err_m": float(np.mean(err[full])) if np.any(full) else None,
        "max_err_m": float(np.max(err[full])) if np.any(full) else None,
        "convergence_time_s": convergence_time_s(t, err),
    }
    recovery: dict[str, float | None] = {}
    events = [("change", sched.change_t_s), ("disturbance", sched.disturbance_t_s)]
    times = sorted(e for _, e in events if e is not None)
    for name, ev in events:
        if ev is None or ev > t_end:
            continue
        later = [e for e in times if e > ev]
        until = later[0] if later else t_end + 1e-9
        recovery[name] = recovery_time_s(t, err, ev, until)
    out["recovery_time_s"] = recovery
    return out


def constraint_violation(
    state: ArrayLike,
    u: ArrayLike,
    vel_max_m_s: float,
    euler_rate_max_rad_s: float,
    u_min: ArrayLike,
    u_max: ArrayLike,
) -> dict[str, float]:
    """Return the largest excess over the constraints (23)–(25) along a run (0 when met).

    ``state`` is (T, 12) in ``layout`` order and ``u`` is (T, 4); units as the constraints.
    """
    s = np.asarray(state, dtype=float)
    uu = np.asarray(u, dtype=float)
    vel = np.abs(s[:, 3:6]) - vel_max_m_s
    rates = np.abs(s[:, 9:12]) - euler_rate_max_rad_s
    lo = np.asarray(u_min, dtype=float) - uu
    hi = uu - np.asarray(u_max, dtype=float)
    return {
        "velocity_m_s": float(max(0.0, np.max(vel, initial=0.0))),
        "euler_rate_rad_s": float(max(0.0, np.max(rates, initial=0.0))),
        "input": float(max(0.0, np.max(lo, initial=0.0), np.max(hi, initial=0.0))),
    }


#: [m] a run whose 3-D position error exceeds this has lost its reference: diverged. The
#: paper's helix has a 2 m radius and starts 2 m from the vehicle; 3 m off is no tracking.
DIVERGENCE_ERROR_M = 3.0


def divergence(
    t_s: ArrayLike,
    err_m: ArrayLike,
    on_ground: ArrayLike,
    bound_m: float = DIVERGENCE_ERROR_M,
    sim_failure: str | None = None,
) -> dict[str, Any]:
    """Return whether and when a run diverged (JSON-ready).

    Diverged at the first sample where the 3-D position error exceeds ``bound_m`` [m]
    ('position_error') or the vehicle touches the ground ('ground_contact', physical contact
    in flight), or at the last sample when the simulation stopped early ('simulation',
    ``sim_failure`` says why). Keys: ``diverged``, ``diverged_at_s`` [s], ``divergence_reason``.
    """
    t = np.asarray(t_s, dtype=float)
    err = np.asarray(err_m, dtype=float)
    ground = np.asarray(on_ground, dtype=bool)
    candidates: list[tuple[float, str]] = []
    lost = np.nonzero(~(err <= bound_m))[0]  # NaN counts as lost
    if lost.size:
        candidates.append((float(t[lost[0]]), "position_error"))
    down = np.nonzero(ground)[0] if ground.shape == t.shape else np.empty(0, dtype=int)
    if down.size:
        candidates.append((float(t[down[0]]), "ground_contact"))
    if sim_failure is not None and t.size:
        candidates.append((float(t[-1]), "simulation"))
    if not candidates:
        return {"diverged": False, "diverged_at_s": None, "divergence_reason": None}
    when, why = min(candidates)
    return {"diverged": True, "diverged_at_s": when, "divergence_reason": why}
