"""Resampling of log channels onto the replay's time base: interpolated, held, or matched exactly.

States are interpolated linearly (angles unwrapped first, quaternions sign-aligned and
renormalised, positions by cubic Hermite with the logged velocity); commanded inputs and flags
are held (zero-order hold: the setpoint in force at that instant); on recorded ticks a channel is
read at exactly the tick times. :func:`fresh` says where a channel's samples are close enough to
be trusted.
"""

from __future__ import annotations

import numpy as np

from pmpc_offboard.frames import wrap_angle
from pmpc_offboard.replay.ticks import TICK_GRID_TOL_S
from pmpc_offboard.replay.timeseries import BoolArray, Channel, FloatArray, SeriesConfig


def interp_linear(ch: Channel, t: FloatArray, angle_cols: tuple[int, ...] = ()) -> FloatArray:
    """Return the channel linearly interpolated at ``t`` (NaN outside its span)."""
    out = np.full((t.shape[0], ch.values.shape[1]), np.nan)
    if ch.n == 0:
        return out
    inside = (t >= ch.t_s[0]) & (t <= ch.t_s[-1])
    for j in range(ch.values.shape[1]):
        col = ch.values[:, j]
        ok = np.isfinite(col)
        if ok.sum() == 0:
            continue
        tc, vc = ch.t_s[ok], col[ok]
        if j in angle_cols:
            vc = np.unwrap(vc)
        v = np.interp(t, tc, vc)
        out[:, j] = wrap_angle(v) if j in angle_cols else v
    out[~inside] = np.nan
    return out


def interp_hermite(pos: Channel, vel: Channel, t: FloatArray) -> FloatArray:
    """Return positions at ``t`` by cubic Hermite interpolation with the logged velocity.

    Position and velocity logged together (one estimator output) define a C¹ trajectory; linear
    interpolation of a 10 Hz position would make the position steps disagree with the velocity
    (a velocity staircase in the differences the learner fits). NaN outside the span.
    """
    out = np.full((t.shape[0], 3), np.nan)
    tp = pos.t_s
    i = np.clip(np.searchsorted(tp, t, side="right") - 1, 0, tp.shape[0] - 2)
    inside = (t >= tp[0]) & (t <= tp[-1])
    h = tp[i + 1] - tp[i]
    s = ((t - tp[i]) / h)[:, None]
    h2 = h[:, None]
    p0, p1 = pos.values[i], pos.values[i + 1]
    v0, v1 = vel.values[i], vel.values[i + 1]
    h00 = 2 * s**3 - 3 * s**2 + 1
    h10 = s**3 - 2 * s**2 + s
    h01 = -2 * s**3 + 3 * s**2
    h11 = s**3 - s**2
    out[:] = h00 * p0 + h10 * h2 * v0 + h01 * p1 + h11 * h2 * v1
    out[~inside] = np.nan
    return out


def interp_hold(ch: Channel, t: FloatArray) -> FloatArray:
    """Return the latest sample at or before each ``t`` (zero-order hold; NaN before the first)."""
    # 1 µs of slack: a sample stamped at the tick (up to float rounding) is in force at it.
    idx = np.searchsorted(ch.t_s, t + 1e-6, side="right") - 1
    out = np.full((t.shape[0], ch.values.shape[1]), np.nan)
    ok = idx >= 0
    out[ok] = ch.values[idx[ok]]
    return out


def fresh(ch: Channel, t: FloatArray, cfg: SeriesConfig, hold: bool = False) -> BoolArray:
    """Return where ``ch`` has samples close enough around ``t`` to be trusted.

    Interpolated channels need the bracketing samples no further apart than the gap limit; held
    channels need the latest sample no older than it.
    """
    if ch.n == 0:
        return np.zeros(t.shape[0], dtype=bool)
    max_gap = (
        max(cfg.gap_periods * ch.median_period_s(), cfg.min_gap_s) if ch.n > 1 else cfg.min_gap_s
    )
    hi = np.searchsorted(ch.t_s, t, side="left")
    lo = np.searchsorted(ch.t_s, t, side="right") - 1
    ok = lo >= 0
    if hold:
        ok &= (t - ch.t_s[np.clip(lo, 0, None)]) <= max_gap
        return np.asarray(ok)
    ok &= hi < ch.n
    lo_c = np.clip(lo, 0, ch.n - 1)
    hi_c = np.clip(hi, 0, ch.n - 1)
    ok &= (ch.t_s[hi_c] - ch.t_s[lo_c]) <= max_gap
    return np.asarray(ok)


def interp_quat(ch: Channel, t: FloatArray) -> FloatArray:
    """Return quaternions interpolated at ``t``: sign-aligned, component-wise, renormalised."""
    q = ch.values.copy()
    # q and -q are the same rotation: flip so consecutive samples lie in one hemisphere.
    dots = np.einsum("ij,ij->i", q[1:], q[:-1])
    flips = np.concatenate(([1.0], np.cumprod(np.where(dots < 0.0, -1.0, 1.0))))
    q *= flips[:, None]
    out = interp_linear(Channel(ch.t_s, q, ch.source), t)
    with np.errstate(invalid="ignore", divide="ignore"):
        out /= np.linalg.norm(out, axis=1, keepdims=True)
    return out


def sample_exact(ch: Channel, t: FloatArray) -> FloatArray:
    """Return the channel's samples at exactly the times ``t`` (NaN where it has none)."""
    out = np.full((t.shape[0], ch.values.shape[1]), np.nan)
    if ch.n == 0:
        return out
    idx = np.clip(np.searchsorted(ch.t_s, t - TICK_GRID_TOL_S, side="left"), 0, ch.n - 1)
    hit = np.abs(ch.t_s[idx] - t) <= TICK_GRID_TOL_S
    out[hit] = ch.values[idx[hit]]
    return out
