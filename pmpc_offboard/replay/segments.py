"""Segment detection: where a flight is airborne, and its valid stretches split at discontinuities.

Transitions (S_{k-1}, U_{k-1}, S_k) handed to the experience pool (eq. (7), Alg. 3 steps 7-12)
must never straddle an estimator reset or a position jump, so segments end there; a log
without a land detector is airborne where it is armed and above the arming point.
"""

from __future__ import annotations

import itertools
import math

import numpy as np

from pmpc_offboard.replay.resample import interp_linear
from pmpc_offboard.replay.timeseries import (
    BoolArray,
    Channel,
    FloatArray,
    IntArray,
    RawLog,
    Segment,
    SeriesConfig,
)


def jump_times(pos: Channel, vel: Channel | None, cfg: SeriesConfig) -> list[tuple[float, float]]:
    """Return (t_before, t_after) sample pairs where the position jumps.

    A jump is a step between consecutive samples further than the velocity explains.
    """
    if pos.n < 2 or vel is None:
        return []
    v = interp_linear(vel, pos.t_s)
    dt = np.diff(pos.t_s)
    dp = np.diff(pos.values, axis=0)
    v_mid = 0.5 * (v[1:] + v[:-1])
    err = np.linalg.norm(dp - v_mid * dt[:, None], axis=1)
    speed_dist = np.linalg.norm(v_mid, axis=1) * dt
    bad = np.isfinite(err) & (err > cfg.jump_m + 0.5 * np.nan_to_num(speed_dist))
    # Only a jump when the samples are close in time (a long gap is a gap, handled elsewhere).
    bad &= dt <= max(cfg.gap_periods * pos.median_period_s(), cfg.min_gap_s)
    return [(float(a), float(b)) for a, b in zip(pos.t_s[:-1][bad], pos.t_s[1:][bad], strict=True)]


def airborne_from_height(
    t: FloatArray, z_d_m: FloatArray, armed: BoolArray | None, cfg: SeriesConfig
) -> BoolArray:
    """Return an airborne estimate when a log has no land detector.

    Airborne = armed and higher than ``takeoff_height_m`` above the point where the vehicle was
    armed (NED: up is -z). Without an armed flag the lowest point of the log is the ground.
    """
    air = np.zeros(t.shape[0], dtype=bool)
    if armed is None:
        ground = np.nanmax(z_d_m) if np.isfinite(z_d_m).any() else np.nan
        return np.asarray(np.nan_to_num(ground - z_d_m, nan=-1.0) > cfg.takeoff_height_m)
    edges = np.flatnonzero(np.diff(np.concatenate(([0], armed.astype(np.int8), [0]))))
    for a, b in zip(edges[0::2], edges[1::2], strict=True):
        zs = z_d_m[a:b]
        finite = np.flatnonzero(np.isfinite(zs))
        if finite.size == 0:
            continue
        ground = zs[finite[0]]
        air[a:b] = np.nan_to_num(ground - zs, nan=-1.0) > cfg.takeoff_height_m
    return air


def runs(mask: BoolArray) -> list[tuple[int, int]]:
    """Return [start, stop) index pairs of the True runs of ``mask``."""
    edges = np.flatnonzero(np.diff(np.concatenate(([0], mask.astype(np.int8), [0]))))
    return [(int(a), int(b)) for a, b in zip(edges[0::2], edges[1::2], strict=True)]


def cut_segments(
    raw: RawLog,
    t: FloatArray,
    valid: BoolArray,
    airborne: BoolArray,
    cfg: SeriesConfig,
    exact: bool,
) -> tuple[BoolArray, list[Segment], IntArray, list[str]]:
    """Return (valid, segments, segment_id, warnings) of a series on the time base ``t``.

    Segments are the valid (and, unless ``cfg.include_ground``, airborne) runs, split at the
    log's estimator resets and at position jumps; ``valid`` comes back with the stretches across
    a reset or jump (``raw.blank_intervals``) cleared. ``exact``: the time base is the recorded
    ticks, where every chained stretch of two ticks or more is kept.
    """
    assert raw.pos_ned_m is not None
    pos = raw.pos_ned_m
    n = t.shape[0]
    valid = valid.copy()
    warnings: list[str] = []
    jumps = jump_times(pos, raw.vel_ned_m_s, cfg)
    cuts = sorted(set(raw.reset_t_s) | {b for _, b in jumps})
    for a, b in [*raw.blank_intervals, *jumps]:
        valid &= ~((t > a) & (t < b))
    usable = valid & (airborne | cfg.include_ground)
    cut_idx = (
        np.searchsorted(t, np.asarray(cuts, dtype=float), side="left")
        if cuts
        else np.array([], dtype=int)
    )
    breaks = np.zeros(n, dtype=bool)  # True at index i: a discontinuity between i-1 and i
    breaks[cut_idx[(cut_idx > 0) & (cut_idx < n)]] = True
    # on recorded ticks every chained stretch counts, however short: the live pool learned
    # from it (a real-time flight's late samples cut many short ones)
    n_min = 2 if exact else max(2, math.ceil(cfg.min_segment_s * cfg.rate_hz))
    segs: list[Segment] = []
    segment_id = np.full(n, -1, dtype=np.int64)
    dropped = 0
    for a, b in runs(usable):
        starts = [a, *[int(i) for i in np.flatnonzero(breaks[a + 1 : b]) + a + 1], b]
        for s0, s1 in itertools.pairwise(starts):
            if s1 - s0 < n_min:
                dropped += 1
                continue
            seg = Segment(
                len(segs), s0, s1, float(t[s0]), float(t[s1 - 1]), bool(airborne[s0:s1].all())
            )
            segment_id[s0:s1] = seg.id
            segs.append(seg)
    n_splits = int(breaks[usable].sum())
    if cuts:
        warnings.append(
            f"{len(cuts)} estimator reset(s)/jump(s) found; {n_splits} split a used stretch"
        )
    if dropped:
        short = "of a single tick" if exact else f"shorter than {cfg.min_segment_s} s"
        warnings.append(f"{dropped} stretch(es) {short} dropped")
    if not segs:
        warnings.append(
            "no airborne segment found"
            + ("" if cfg.include_ground else " (include_ground=True keeps ground time)")
        )
    return valid, segs, segment_id, warnings
