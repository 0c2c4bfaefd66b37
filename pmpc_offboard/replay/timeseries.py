"""Raw log channels -> one uniform time series of state and commanded input (``FlightSeries``).

Every reader (ULog, tlog, CSV, flight directory) fills a :class:`RawLog`: one :class:`Channel` per
quantity, each on its own time stamps (topics come at 2-250 Hz). :func:`build_series` then

1. puts everything on one uniform time base (``rate_hz``, default 50 Hz = the control rate):
   states are interpolated linearly (quaternions normalised after component-wise interpolation,
   angles unwrapped first), commanded inputs and flags are held (zero-order hold: the setpoint in
   force at that instant, which is what the vehicle was flying);
2. converts FRD body rates to ZYX Euler-angle rates, the paper's V_a (state layout of eq. (1),
   ``pmpc_offboard.algorithm.layout``);
   Exception — a log already on the grid: the project's own controller log records one row per
   control tick at vehicle times that, in lockstep (and whenever the ticks are regular), are
   already multiples of the control period apart. Resampling them would change every value by
   rounding (and the angle unwrap/wrap), so the replayed transitions would no longer be the ones
   the live pool stored. When a reader gives ``RawLog.tick_t_s`` and at least
   ``TICK_GRID_MIN_FRACTION`` of the gaps between those times are one period of ``rate_hz``
   (within ``TICK_JITTER`` of a period, as ``ParallelMPC`` chains ticks), the time base *is* the
   recorded tick times (missing ticks become invalid points, see :func:`tick_grid`) and the
   state is taken from the rows at those times as is, with no interpolation
   (``FlightSeries.time_base == "recorded_ticks"``); otherwise the log is resampled like any
   other (``"resampled"``). On recorded ticks the log's ``input_delay_s`` column (the
   sample -> in-effect delay d_k of each row's input, real-time flights) is kept, so the
   transitions are rebuilt as ``ParallelMPC.step`` stored them with its delay compensation
   (:func:`tick_transitions`);
3. marks where the data are valid (no channel gap larger than a few of its own periods), where the
   vehicle was airborne, and splits segments at estimator resets and position jumps, so that the
   transitions (S_{k-1}, U_{k-1}, S_k) handed to the experience pool (eq. (7), Alg. 3 steps 7-12)
   never straddle a discontinuity.

Pure numpy: no file access here (the readers do that at the edge).
"""

from __future__ import annotations

import itertools
import logging
import math
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pmpc_offboard.algorithm.layout import NU, NX, POS
from pmpc_offboard.algorithm.parallel_mpc import MAX_DELAY_FRACTION, interpolate_state
from pmpc_offboard.errors import InputError, LogFormatError
from pmpc_offboard.frames import (
    euler_from_quat_array,
    euler_rates_from_body_rates_array,
    wrap_angle,
)

_LOG = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
IntArray = NDArray[np.int64]

#: Replay modes (``pmpc-offboard replay --mode``) and what each needs.
MODE_FIT = "fit"  # state + commanded input in airborne segments
MODE_SHADOW = "shadow"  # state in airborne segments (+ setpoints, or a given trajectory)
MODE_REPORT = "report"  # state
MODES = (MODE_FIT, MODE_SHADOW, MODE_REPORT)

#: Time bases of a ``FlightSeries``: interpolated onto a uniform grid, or the recorded ticks.
TIME_BASE_RESAMPLED = "resampled"
TIME_BASE_TICKS = "recorded_ticks"
#: [s] time-stamp match of a recorded row and a time-base point (float rounding of a CSV).
TICK_GRID_TOL_S = 1e-6
#: a recorded tick gap within this fraction of a period of m periods counts as m periods
#: (``parallel_mpc._TICK_TOLERANCE``: the pool chains such ticks into transitions).
TICK_JITTER = 0.25
#: fraction of the tick gaps that must be one period for the tick time base to be used.
TICK_GRID_MIN_FRACTION = 0.9


@dataclass(frozen=True)
class Channel:
    """One logged quantity on its own time stamps.

    ``t_s`` (n,) strictly increasing vehicle time in s; ``values`` (n, k). ``source`` names the
    topic/message and field it came from (for reports and error messages).
    """

    t_s: FloatArray
    values: FloatArray
    source: str

    def __post_init__(self) -> None:
        t = np.asarray(self.t_s, dtype=float).reshape(-1)
        v = np.asarray(self.values, dtype=float)
        if v.ndim == 1:
            v = v.reshape(-1, 1)
        if v.shape[0] != t.shape[0]:
            raise InputError(
                f"Channel {self.source!r}: t_s has {t.shape[0]} samples, values {v.shape[0]}"
            )
        # Sort and drop duplicate / non-finite time stamps: real logs contain both.
        ok = np.isfinite(t)
        t, v = t[ok], v[ok]
        order = np.argsort(t, kind="stable")
        t, v = t[order], v[order]
        if t.size > 1:
            keep = np.concatenate(([True], np.diff(t) > 0.0))
            t, v = t[keep], v[keep]
        object.__setattr__(self, "t_s", t)
        object.__setattr__(self, "values", v)

    @property
    def n(self) -> int:
        """Return the number of samples."""
        return int(self.t_s.shape[0])

    def median_period_s(self) -> float:
        """Return the median sample period in s (inf with fewer than 2 samples)."""
        if self.n < 2:
            return math.inf
        return float(np.median(np.diff(self.t_s)))


@dataclass
class RawLog:
    """What a reader found in a log, before resampling (mutable while a reader fills it)."""

    source: str
    format: str
    pos_ned_m: Channel | None = None  #: [m] NED position (x_n, y_e, z_d)
    vel_ned_m_s: Channel | None = None  #: [m/s] NED velocity
    q_wxyz: Channel | None = None  #: attitude quaternion FRD -> NED [w, x, y, z]
    euler_rad: Channel | None = None  #: [rad] ZYX Euler angles (used if q_wxyz is None)
    rates_frd_rad_s: Channel | None = None  #: [rad/s] FRD body rates p, q, r
    euler_rates_rad_s: Channel | None = None  #: [rad/s] ZYX Euler-angle rates (if no body rates)
    thrust_norm: Channel | None = None  #: [0..1] commanded collective thrust
    att_sp_euler_rad: Channel | None = None  #: [rad] commanded roll, pitch, yaw
    rates_sp_frd_rad_s: Channel | None = None  #: [rad/s] commanded FRD body rates
    pos_sp_ned_m: Channel | None = None  #: [m] position setpoint (for a shadow reference)
    yaw_sp_rad: Channel | None = None  #: [rad] yaw setpoint of the position controller
    airborne: Channel | None = None  #: 1 = in the air, 0 = landed (held between samples)
    armed: Channel | None = None  #: 1 = armed, 0 = disarmed (held between samples)
    offboard: Channel | None = None  #: 1 = in OFFBOARD mode, 0 = another mode (held)
    reset_t_s: list[float] = field(default_factory=list)  #: estimator reset / time jump instants
    #: (t0, t1) stretches across a reset or jump: interpolation there mixes before and after.
    blank_intervals: list[tuple[float, float]] = field(default_factory=list)
    frames_skipped: int = 0  #: corrupt or undecodable frames the reader skipped
    warnings: list[str] = field(default_factory=list)
    missing_hint: dict[str, str] = field(default_factory=dict)  #: quantity -> what was looked for
    #: [s] a controller log's tick times (one per row): used as the time base if on the grid
    tick_t_s: FloatArray | None = None
    #: [s] a controller log's sample -> in-effect delay of each row's input (vehicle time)
    input_delay_s: Channel | None = None


@dataclass(frozen=True)
class SeriesConfig:
    """How a log is resampled and cut into segments.

    ``rate_hz``: uniform output rate (default 50 Hz, the control rate of DESIGN.md);
    ``include_ground``: keep segments on the ground / on the bench too;
    ``min_segment_s``: shorter airborne stretches are dropped (too short to learn or predict from;
    not on a controller log's recorded ticks, where every stretch the live pool learned from is
    kept);
    ``gap_periods`` / ``min_gap_s``: a channel is invalid where two consecutive samples are further
    apart than max(gap_periods * its median period, min_gap_s);
    ``jump_m``: a position step this much larger than the velocity explains is an estimator
    jump and splits segments; ``takeoff_height_m``: height above the arming point that counts as
    airborne when a log carries no land detector.
    """

    rate_hz: float = 50.0
    include_ground: bool = False
    min_segment_s: float = 1.0
    gap_periods: float = 4.0
    min_gap_s: float = 0.25
    jump_m: float = 1.0
    takeoff_height_m: float = 0.3

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rate_hz) and 1.0 <= self.rate_hz <= 1000.0):
            raise InputError(f"rate_hz must be in [1, 1000] Hz, got {self.rate_hz!r}")
        for name in ("min_segment_s", "gap_periods", "min_gap_s", "jump_m", "takeoff_height_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise InputError(f"{name} must be finite and > 0, got {v!r}")


@dataclass(frozen=True)
class Segment:
    """A stretch of valid, continuous data: grid indices ``start`` (incl.) to ``stop`` (excl.)."""

    id: int
    start: int
    stop: int
    t_start_s: float
    t_end_s: float
    airborne: bool

    @property
    def n(self) -> int:
        """Return the number of samples."""
        return self.stop - self.start

    @property
    def duration_s(self) -> float:
        """Return the duration in s."""
        return self.t_end_s - self.t_start_s


@dataclass(frozen=True)
class FlightSeries:
    """One flight on a uniform time base, ready for replay through the learner and the MPC.

    Arrays (T = number of samples):

    - ``t_s`` (T,): [s] vehicle time, uniform at ``rate_hz`` (recorded ticks: one period apart
      up to the ticks' jitter);
    - ``state`` (T, 12): the paper's S of eq. (1) in ``layout`` order (NED position, NED velocity,
      ZYX Euler angles, Euler-angle rates); NaN where invalid;
    - ``u`` (T, 4): commanded input of the ``attitude`` interface [thrust_norm, roll_sp, pitch_sp,
      yaw_sp] (0..1, rad); NaN where the log has none;
    - ``u_rates`` (T, 4): commanded input of the ``rates`` interface [thrust_norm, p, q, r]
      (0..1, rad/s FRD); NaN where the log has none;
    - ``pos_sp_ned_m`` (T, 3), ``yaw_sp_rad`` (T,): position-controller setpoints (NaN if absent);
    - ``airborne`` (T,) bool; ``valid`` (T,) bool (all state channels fresh);
    - ``segment_id`` (T,) int: segment index, -1 outside every used segment;
    - ``offboard`` (T,) bool or None: in OFFBOARD mode (None: the log has no flight mode);
    - ``input_delay_s`` (T,) or None: [s] how long after the sample t_k the input ``u[k]`` took
      effect (the controller log's ``input_delay_s``, recorded ticks only; NaN: unknown).
      None: the inputs act at the sample instants (lockstep, or no such column).

    ``time_base``: ``"resampled"`` (interpolated onto the uniform grid) or ``"recorded_ticks"``
    (a controller log already on the grid: ``t_s`` are the recorded tick times and ``state`` the
    recorded rows, bit for bit; see the module docstring).
    """

    t_s: FloatArray
    state: FloatArray
    u: FloatArray
    u_rates: FloatArray
    pos_sp_ned_m: FloatArray
    yaw_sp_rad: FloatArray
    airborne: BoolArray
    valid: BoolArray
    segment_id: IntArray
    rate_hz: float
    source: str
    format: str
    frames_skipped: int
    warnings: tuple[str, ...]
    available_modes: tuple[str, ...]
    unavailable: dict[str, str]  #: mode -> why it is unavailable
    channel_sources: dict[str, str]  #: quantity -> topic/field it came from
    segment_list: tuple[Segment, ...]
    time_base: str = TIME_BASE_RESAMPLED
    #: (T,) bool: the vehicle was in OFFBOARD mode; None if the log does not record the mode
    offboard: BoolArray | None = None
    #: (T,) [s] sample -> in-effect delay of ``u`` per row; None: no delay (see above)
    input_delay_s: FloatArray | None = None

    @property
    def dt_s(self) -> float:
        """Return the sample period in s."""
        return 1.0 / self.rate_hz

    @property
    def duration_s(self) -> float:
        """Return the span of the time base in s."""
        return float(self.t_s[-1] - self.t_s[0]) if self.t_s.size else 0.0

    @property
    def airborne_duration_s(self) -> float:
        """Return the total duration of the used segments in s."""
        return float(sum(s.n for s in self.segment_list)) / self.rate_hz

    @property
    def has_input(self) -> bool:
        """Return True if any attitude-interface input is logged inside a segment."""
        return any(
            np.isfinite(self.u[s.start : s.stop]).all(axis=1).any() for s in self.segment_list
        )

    def segments(self) -> Iterator[Segment]:
        """Yield the used segments in time order."""
        yield from self.segment_list

    def transitions(
        self, segment: Segment | int, interface: str = "attitude"
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Return (S_prev, U_prev, S), each (n, ·), of one segment in time order.

        These are the data pairs Alg. 3 steps 8-11 store in the experience pool (eq. (7)): at tick
        k the controller sees S_k and stores (S_{k-1}, U_{k-1}, S_k), U_{k-1} being the input in
        force from t_{k-1} to t_k; with recorded input delays (a real-time flight) the delayed
        transitions ``ParallelMPC.step`` stored instead (:func:`tick_transitions`). Pairs whose
        input is not logged (NaN) are left out, as the pool would reject them. ``interface`` is
        ``attitude`` (``u``) or ``rates`` (``u_rates``).
        """
        s_prev, u_prev, s_next = self.tick_transitions(segment, interface)
        ok = (
            np.isfinite(s_prev).all(axis=1)
            & np.isfinite(u_prev).all(axis=1)
            & np.isfinite(s_next).all(axis=1)
        )
        return s_prev[ok].copy(), u_prev[ok].copy(), s_next[ok].copy()

    def tick_transitions(
        self, segment: Segment | int, interface: str = "attitude"
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Return the transition stored at each tick of a segment: (S_a, U, S_b), each (n-1, ·).

        Row i is what the pool stores at the segment's tick i + 1 (NaN rows: none), see
        :func:`tick_transitions`.
        """
        seg = self.segment_list[segment] if isinstance(segment, int) else segment
        if interface == "attitude":
            u = self.u
        elif interface == "rates":
            u = self.u_rates
        else:
            raise InputError(f"interface must be 'attitude' or 'rates', got {interface!r}")
        delay = None if self.input_delay_s is None else self.input_delay_s[seg.start : seg.stop]
        return tick_transitions(
            self.state[seg.start : seg.stop], u[seg.start : seg.stop], delay, self.dt_s
        )

    def require(self, mode: str) -> None:
        """Raise ``LogFormatError`` naming what is missing if ``mode`` cannot run on this log."""
        if mode not in MODES:
            raise InputError(f"mode must be one of {MODES}, got {mode!r}")
        if mode in self.available_modes:
            return
        remain = ", ".join(self.available_modes) if self.available_modes else "none"
        raise LogFormatError(
            f"{self.source}: replay mode {mode!r} is not possible:"
            f" {self.unavailable.get(mode, '?')}."
            f" Modes still possible with this log: {remain}."
        )


# --------------------------------------------------------------------------------------------
# Resampling


def _interp_linear(ch: Channel, t: FloatArray, angle_cols: tuple[int, ...] = ()) -> FloatArray:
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


def _interp_hermite(pos: Channel, vel: Channel, t: FloatArray) -> FloatArray:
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


def _interp_hold(ch: Channel, t: FloatArray) -> FloatArray:
    """Return the latest sample at or before each ``t`` (zero-order hold; NaN before the first)."""
    # 1 µs of slack: a sample stamped at the tick (up to float rounding) is in force at it.
    idx = np.searchsorted(ch.t_s, t + 1e-6, side="right") - 1
    out = np.full((t.shape[0], ch.values.shape[1]), np.nan)
    ok = idx >= 0
    out[ok] = ch.values[idx[ok]]
    return out


def _fresh(ch: Channel, t: FloatArray, cfg: SeriesConfig, hold: bool = False) -> BoolArray:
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


def _interp_quat(ch: Channel, t: FloatArray) -> FloatArray:
    """Return quaternions interpolated at ``t``: sign-aligned, component-wise, renormalised."""
    q = ch.values.copy()
    # q and -q are the same rotation: flip so consecutive samples lie in one hemisphere.
    dots = np.einsum("ij,ij->i", q[1:], q[:-1])
    flips = np.concatenate(([1.0], np.cumprod(np.where(dots < 0.0, -1.0, 1.0))))
    q *= flips[:, None]
    out = _interp_linear(Channel(ch.t_s, q, ch.source), t)
    with np.errstate(invalid="ignore", divide="ignore"):
        out /= np.linalg.norm(out, axis=1, keepdims=True)
    return out


def _jump_times(pos: Channel, vel: Channel | None, cfg: SeriesConfig) -> list[tuple[float, float]]:
    """Return (t_before, t_after) sample pairs where the position jumps.

    A jump is a step between consecutive samples further than the velocity explains.
    """
    if pos.n < 2 or vel is None:
        return []
    v = _interp_linear(vel, pos.t_s)
    dt = np.diff(pos.t_s)
    dp = np.diff(pos.values, axis=0)
    v_mid = 0.5 * (v[1:] + v[:-1])
    err = np.linalg.norm(dp - v_mid * dt[:, None], axis=1)
    speed_dist = np.linalg.norm(v_mid, axis=1) * dt
    bad = np.isfinite(err) & (err > cfg.jump_m + 0.5 * np.nan_to_num(speed_dist))
    # Only a jump when the samples are close in time (a long gap is a gap, handled elsewhere).
    bad &= dt <= max(cfg.gap_periods * pos.median_period_s(), cfg.min_gap_s)
    return [(float(a), float(b)) for a, b in zip(pos.t_s[:-1][bad], pos.t_s[1:][bad], strict=True)]


def _airborne_from_height(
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
      (``parallel_mpc.interpolate_state``: Euler angles along the short arc);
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


def _sample_exact(ch: Channel, t: FloatArray) -> FloatArray:
    """Return the channel's samples at exactly the times ``t`` (NaN where it has none)."""
    out = np.full((t.shape[0], ch.values.shape[1]), np.nan)
    if ch.n == 0:
        return out
    idx = np.clip(np.searchsorted(ch.t_s, t - TICK_GRID_TOL_S, side="left"), 0, ch.n - 1)
    hit = np.abs(ch.t_s[idx] - t) <= TICK_GRID_TOL_S
    out[hit] = ch.values[idx[hit]]
    return out


def _runs(mask: BoolArray) -> list[tuple[int, int]]:
    """Return [start, stop) index pairs of the True runs of ``mask``."""
    edges = np.flatnonzero(np.diff(np.concatenate(([0], mask.astype(np.int8), [0]))))
    return [(int(a), int(b)) for a, b in zip(edges[0::2], edges[1::2], strict=True)]


def build_series(raw: RawLog, cfg: SeriesConfig | None = None) -> FlightSeries:
    """Return the uniform-rate ``FlightSeries`` of a reader's ``RawLog``.

    Raises ``LogFormatError`` when the log lacks the state (position and attitude): then no
    replay mode is possible, and the message says what was looked for.
    """
    cfg = cfg or SeriesConfig()
    warnings = list(raw.warnings)
    sources: dict[str, str] = {}

    missing = []
    if raw.pos_ned_m is None or raw.pos_ned_m.n < 2:
        missing.append("position (" + raw.missing_hint.get("position", "local position") + ")")
    if (raw.q_wxyz is None or raw.q_wxyz.n < 2) and (raw.euler_rad is None or raw.euler_rad.n < 2):
        missing.append("attitude (" + raw.missing_hint.get("attitude", "attitude") + ")")
    if missing:
        raise LogFormatError(
            f"{raw.source}: the {raw.format} log has no vehicle state: missing "
            + " and ".join(missing)
            + ". No replay mode (fit, shadow, report) is possible without position and attitude."
        )
    assert raw.pos_ned_m is not None
    pos = raw.pos_ned_m
    att: Channel = raw.q_wxyz if raw.q_wxyz is not None and raw.q_wxyz.n >= 2 else raw.euler_rad  # type: ignore[assignment]
    sources["position"] = pos.source
    sources["attitude"] = att.source

    state_channels: list[Channel] = [pos, att]
    vel = raw.vel_ned_m_s if raw.vel_ned_m_s is not None and raw.vel_ned_m_s.n >= 2 else None
    if vel is None:
        warnings.append("no velocity logged: velocity differentiated from position")
        d = np.gradient(pos.values, pos.t_s, axis=0)
        vel = Channel(pos.t_s, d, pos.source + " (differentiated)")
    else:
        state_channels.append(vel)
    sources["velocity"] = vel.source
    rates = (
        raw.rates_frd_rad_s
        if raw.rates_frd_rad_s is not None and raw.rates_frd_rad_s.n >= 2
        else None
    )
    eul_rates = None
    if rates is not None:
        state_channels.append(rates)
        sources["body_rates"] = rates.source
    elif raw.euler_rates_rad_s is not None and raw.euler_rates_rad_s.n >= 2:
        eul_rates = raw.euler_rates_rad_s
        state_channels.append(eul_rates)
        sources["euler_rates"] = eul_rates.source

    t0 = max(ch.t_s[0] for ch in state_channels)
    t1 = min(ch.t_s[-1] for ch in state_channels)
    if not t1 > t0:
        raise LogFormatError(
            f"{raw.source}: position, attitude and velocity do not overlap in time"
            f" (position {pos.t_s[0]:.1f}-{pos.t_s[-1]:.1f} s, attitude"
            f" {att.t_s[0]:.1f}-{att.t_s[-1]:.1f} s); no replay mode is possible"
        )
    grid = tick_grid(raw.tick_t_s, cfg.rate_hz) if raw.tick_t_s is not None else None
    exact = grid is not None
    if grid is not None:
        t = grid[(grid >= t0 - TICK_GRID_TOL_S) & (grid <= t1 + TICK_GRID_TOL_S)]
        n = t.shape[0]
        if n < 2:
            raise LogFormatError(f"{raw.source}: fewer than 2 control ticks with a state")
    else:
        n = math.floor((t1 - t0) * cfg.rate_hz + 1e-9) + 1
        t = t0 + np.arange(n) / cfg.rate_hz
        if raw.tick_t_s is not None:
            warnings.append(
                f"controller-log ticks are not on the {cfg.rate_hz:g} Hz grid: resampled"
            )

    state = np.full((n, NX), np.nan)
    if exact:
        # the recorded rows as they are (module docstring): no interpolation, no re-wrapping
        state[:, POS] = _sample_exact(pos, t)
    elif vel is not raw.vel_ned_m_s or not np.array_equal(vel.t_s, pos.t_s):
        state[:, POS] = _interp_linear(pos, t)
    else:
        state[:, POS] = _interp_hermite(pos, vel, t)
    state[:, 3:6] = _sample_exact(vel, t) if exact else _interp_linear(vel, t)
    if att is raw.q_wxyz:
        q_t = _sample_exact(att, t) if exact else _interp_quat(att, t)
        euler = euler_from_quat_array(q_t)
    else:
        euler = _sample_exact(att, t) if exact else _interp_linear(att, t, angle_cols=(0, 1, 2))
    state[:, 6:9] = euler
    if rates is not None:
        pqr = _sample_exact(rates, t) if exact else _interp_linear(rates, t)
        state[:, 9:12] = euler_rates_from_body_rates_array(euler, pqr)
    elif eul_rates is not None:
        state[:, 9:12] = _sample_exact(eul_rates, t) if exact else _interp_linear(eul_rates, t)
    else:
        warnings.append("no body rates logged: Euler-angle rates differentiated from attitude")
        un = np.unwrap(np.nan_to_num(euler), axis=0)
        state[:, 9:12] = np.gradient(un, t, axis=0) if n > 1 else 0.0
        sources["body_rates"] = att.source + " (differentiated)"

    valid = np.ones(n, dtype=bool)
    if not exact:  # on recorded ticks a missing tick is a NaN row: the isfinite test below
        for ch in state_channels:
            valid &= _fresh(ch, t, cfg)
    valid &= np.isfinite(state).all(axis=1)

    # Commanded input, held (the setpoint in force at t).
    u = np.full((n, NU), np.nan)
    u_rates = np.full((n, NU), np.nan)
    if raw.thrust_norm is not None and raw.thrust_norm.n > 0:
        thr = _interp_hold(raw.thrust_norm, t)[:, 0]
        thr[~_fresh(raw.thrust_norm, t, cfg, hold=True)] = np.nan
        sources["thrust"] = raw.thrust_norm.source
        if raw.att_sp_euler_rad is not None and raw.att_sp_euler_rad.n > 0:
            u[:, 0] = thr
            u[:, 1:4] = _interp_hold(raw.att_sp_euler_rad, t)
            u[~_fresh(raw.att_sp_euler_rad, t, cfg, hold=True)] = np.nan
            sources["attitude_setpoint"] = raw.att_sp_euler_rad.source
        if raw.rates_sp_frd_rad_s is not None and raw.rates_sp_frd_rad_s.n > 0:
            u_rates[:, 0] = thr
            u_rates[:, 1:4] = _interp_hold(raw.rates_sp_frd_rad_s, t)
            u_rates[~_fresh(raw.rates_sp_frd_rad_s, t, cfg, hold=True)] = np.nan
            sources["rates_setpoint"] = raw.rates_sp_frd_rad_s.source

    pos_sp = np.full((n, 3), np.nan)
    yaw_sp = np.full(n, np.nan)
    if raw.pos_sp_ned_m is not None and raw.pos_sp_ned_m.n > 0:
        pos_sp = _interp_hold(raw.pos_sp_ned_m, t)
        sources["position_setpoint"] = raw.pos_sp_ned_m.source
    if raw.yaw_sp_rad is not None and raw.yaw_sp_rad.n > 0:
        yaw_sp = _interp_hold(raw.yaw_sp_rad, t)[:, 0]

    input_delay = None
    # a column of NaN only records no delay at all (e.g. ticks written without one): as absent
    if raw.input_delay_s is not None and np.isfinite(raw.input_delay_s.values).any():
        if exact:
            # held like the input it belongs to (the same row, the same rule)
            input_delay = _interp_hold(raw.input_delay_s, t)[:, 0]
            sources["input_delay"] = raw.input_delay_s.source
        elif np.nan_to_num(raw.input_delay_s.values).any():
            warnings.append("input delays are used on recorded ticks only: resampled log,"
                            " transitions taken at the sample instants")

    offboard = None
    if raw.offboard is not None and raw.offboard.n > 0:
        offboard = np.nan_to_num(_interp_hold(raw.offboard, t)[:, 0], nan=0.0) > 0.5
        sources["offboard"] = raw.offboard.source

    # Airborne.
    armed = None
    if raw.armed is not None and raw.armed.n > 0:
        armed = np.nan_to_num(_interp_hold(raw.armed, t)[:, 0], nan=0.0) > 0.5
    if raw.airborne is not None and raw.airborne.n > 0:
        air_raw = _interp_hold(raw.airborne, t)[:, 0]
        # Before the first land-detector sample: unknown -> take the first sample's value.
        first = float(raw.airborne.values[0, 0])
        airborne = np.nan_to_num(air_raw, nan=first) > 0.5
        if armed is not None:
            airborne &= armed
        sources["airborne"] = raw.airborne.source
    else:
        airborne = _airborne_from_height(t, state[:, 2], armed, cfg)
        warnings.append(
            f"no land detector in the log: airborne = armed and > {cfg.takeoff_height_m} m above"
            " the arming point"
            + ("" if armed is not None else " (no armed flag: above the lowest point)")
        )
        sources["airborne"] = "height above arming point"

    # Segments: valid (and airborne) runs, split at resets and jumps.
    jumps = _jump_times(pos, raw.vel_ned_m_s, cfg)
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
    for a, b in _runs(usable):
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

    unavailable: dict[str, str] = {}
    where = "airborne" if not cfg.include_ground else "usable"
    if not segs:
        msg = f"no {where} segment of valid state data"
        unavailable[MODE_FIT] = msg
        unavailable[MODE_SHADOW] = msg
    else:
        has_u = any(np.isfinite(u[s.start : s.stop]).all(axis=1).sum() >= 2 for s in segs)
        has_ur = any(np.isfinite(u_rates[s.start : s.stop]).all(axis=1).sum() >= 2 for s in segs)
        if not (has_u or has_ur):
            looked = raw.missing_hint.get("input", "thrust and attitude/rates setpoints")
            unavailable[MODE_FIT] = f"no commanded input logged (looked for {looked})"
            warnings.append(f"no commanded input: fit mode unavailable (looked for {looked})")
        if not np.isfinite(pos_sp[segment_id >= 0]).all(axis=1).any():
            warnings.append("no position setpoints: shadow mode needs a given trajectory")
    available = tuple(m for m in MODES if m not in unavailable)

    for w in warnings:
        _LOG.info("%s: %s", raw.source, w)
    return FlightSeries(
        t_s=t,
        state=state,
        u=u,
        u_rates=u_rates,
        pos_sp_ned_m=pos_sp,
        yaw_sp_rad=yaw_sp,
        airborne=airborne,
        valid=valid,
        segment_id=segment_id,
        rate_hz=cfg.rate_hz,
        source=raw.source,
        format=raw.format,
        frames_skipped=raw.frames_skipped,
        warnings=tuple(warnings),
        available_modes=available,
        unavailable=unavailable,
        channel_sources=sources,
        segment_list=tuple(segs),
        time_base=TIME_BASE_TICKS if exact else TIME_BASE_RESAMPLED,
        offboard=offboard,
        input_delay_s=input_delay,
    )
