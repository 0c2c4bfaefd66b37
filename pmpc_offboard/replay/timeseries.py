"""The replay data model: raw log channels (``RawLog``) and the uniform ``FlightSeries``.

Every reader (ULog, tlog, CSV, flight directory) fills a :class:`RawLog`: one :class:`Channel`
per quantity, each on its own time stamps (topics come at 2-250 Hz).
``pmpc_offboard.replay.build.build_series`` turns it into a :class:`FlightSeries`: state and
commanded input on one time base, cut into :class:`Segment` s, from which
``FlightSeries.transitions`` gives the (S_{k-1}, U_{k-1}, S_k) pairs of eq. (7) as Alg. 3 would
have stored them online. The frame conversions the readers share are ``pmpc_offboard.frames``'s.

Pure numpy: no file access here (the readers do that at the edge).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from pmpc_offboard.errors import InputError, LogFormatError
from pmpc_offboard.replay.ticks import tick_transitions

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

    ``rate_hz``: uniform output rate (default 50 Hz, the daemon's default control rate);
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
    recorded rows, bit for bit; see ``pmpc_offboard.replay.build``).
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
