"""Recorded control ticks: the time base of a log already on the control grid, its transitions.

The project's own controller log records one row per control tick at vehicle times that, in
lockstep (and whenever the ticks are regular), are already multiples of the control period
apart. :func:`tick_grid` makes those recorded times the replay's time base (missing ticks become
invalid points) instead of resampling them, and :func:`tick_transitions` rebuilds the
transitions a pool stored along consecutive ticks, with the real-time input delays
``ParallelMPC.step`` compensates (eq. (7), Alg. 3 steps 7-12).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pmpc_offboard.algorithm.delay_compensation import (
    MAX_DELAY_FRACTION,
    TICK_TOLERANCE,
    interpolate_state,
)
from pmpc_offboard.algorithm.layout import NU, NX
from pmpc_offboard.errors import InputError

FloatArray = NDArray[np.float64]

#: [s] time-stamp match of a recorded row and a time-base point (float rounding of a CSV).
TICK_GRID_TOL_S = 1e-6
#: a recorded tick gap within this fraction of a period of m periods counts as m periods
#: (the tolerance with which ``ParallelMPC`` chains ticks into transitions).
TICK_JITTER = TICK_TOLERANCE
#: fraction of the tick gaps that must be one period for the tick time base to be used.
TICK_GRID_MIN_FRACTION = 0.9


def tick_grid(tick_t_s: ArrayLike, rate_hz: float) -> FloatArray | None:
    """Return the time base of recorded control ticks at ``rate_hz``, or None if they are not.

    Consecutive ticks one period apart (within ``TICK_JITTER`` of a period: the tolerance with
    which ``ParallelMPC`` chains two steps into a transition) follow each other on the time
    base at their recorded times. A gap of m periods gets the m - 1 missing grid points; a gap
    that is no whole number of periods, or less than one (a real-time tick after a late sample,
    which ``ParallelMPC`` does not chain either but starts a new chain from), gets one point in
    between, so no transition spans it (missing points become invalid rows). The caller leaves
    out rows that are no control steps (a controller log's stale holds). None when fewer than
    ``TICK_GRID_MIN_FRACTION`` of the row-to-row gaps are one period: jittery or other-rate
    ticks are resampled instead.
    """
    tt = np.asarray(tick_t_s, dtype=float).reshape(-1)
    ticks = np.unique(tt[np.isfinite(tt)])
    if ticks.size < 2:
        return None
    dt = 1.0 / rate_hz
    tol = TICK_JITTER * dt
    out: list[float] = [float(ticks[0])]
    n_one = 0
    n_gaps = 0
    for tk in ticks[1:].tolist():
        gap = tk - out[-1]
        n_gaps += 1
        m = round(gap / dt)
        if m >= 1 and abs(gap - m * dt) <= tol:
            if m == 1:
                n_one += 1
            out.extend(out[-1] + j * dt for j in range(1, m))
        else:
            out.append(out[-1] + 0.5 * gap)
        out.append(tk)
    # every row counts: many rows between ticks (e.g. a 100 Hz log read at 50 Hz) would make
    # the held input change inside a period
    if n_gaps == 0 or n_one < TICK_GRID_MIN_FRACTION * (ticks.size - 1):
        return None
    return np.asarray(out)


def tick_transitions(
    state: ArrayLike, u: ArrayLike, input_delay_s: ArrayLike | None, dt_s: float
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Return the transitions a pool stores along consecutive ticks: (S_a, U, S_b), (n-1, ·).

    ``state`` (n, 12) and ``u`` (n, 4): S_k and the input sent at tick k, on consecutive
    control ticks ``dt_s`` apart; ``input_delay_s`` (n,) [s]: d_k, how long after t_k the input
    took effect (None: 0, the inputs act at the sample instants). Row k - 1 is what
    ``ParallelMPC.step`` stores at tick k (Alg. 3 steps 7-12, eq. (7)), by the same rule:

    - alpha_j = min(d_j / dt_s, ``MAX_DELAY_FRACTION``); when alpha_{k-1} = 0 and (k = 1 or
      alpha_{k-2} = 0): (S_{k-1}, U_{k-1}, S_k);
    - else, for k >= 2: the transition between the instants U_{k-2} and U_{k-1} took effect,
      (interp(S_{k-2}, S_{k-1}, alpha_{k-2}), U_{k-2}, interp(S_{k-1}, S_k, alpha_{k-1}))
      (``delay_compensation.interpolate_state``: Euler angles along the short arc);
    - else (k = 1 with a delay, or an unknown NaN delay): a NaN row (nothing stored).

    Rows with a NaN state or input come out NaN where used (the pool rejects them).
    """
    s = np.asarray(state, dtype=float)
    uu = np.asarray(u, dtype=float)
    n = s.shape[0] if s.ndim == 2 else -1
    if s.ndim != 2 or s.shape[1] != NX or uu.shape != (n, NU):
        raise InputError(f"state must be (n, {NX}) and u (n, {NU}), got {s.shape}, {uu.shape}")
    if not (math.isfinite(dt_s) and dt_s > 0.0):
        raise InputError(f"dt_s must be finite and > 0, got {dt_s!r}")
    m = max(n - 1, 0)
    s_a, u_a, s_b = np.full((m, NX), np.nan), np.full((m, NU), np.nan), np.full((m, NX), np.nan)
    if n < 2:
        return s_a, u_a, s_b
    if input_delay_s is None:
        return s[:-1].copy(), uu[:-1].copy(), s[1:].copy()
    d = np.asarray(input_delay_s, dtype=float).reshape(-1)
    if d.shape != (n,):
        raise InputError(f"input_delay_s must have shape ({n},), got {d.shape}")
    if np.any(d[np.isfinite(d)] < 0.0):
        raise InputError("input_delay_s must be >= 0 where finite")
    # the same float operations as ParallelMPC._delay_fraction: bit-equal alphas
    alpha = [min(v / dt_s, MAX_DELAY_FRACTION) if math.isfinite(v) else math.nan
             for v in d.tolist()]
    for k in range(1, n):
        a1 = alpha[k - 1]
        a2 = alpha[k - 2] if k >= 2 else None
        if a1 == 0.0 and (a2 is None or a2 == 0.0):
            s_a[k - 1], u_a[k - 1], s_b[k - 1] = s[k - 1], uu[k - 1], s[k]
        elif a2 is not None and math.isfinite(a1) and math.isfinite(a2):
            s_a[k - 1] = interpolate_state(s[k - 2], s[k - 1], a2)
            u_a[k - 1] = uu[k - 2]
            s_b[k - 1] = interpolate_state(s[k - 1], s[k], a1)
    return s_a, u_a, s_b
