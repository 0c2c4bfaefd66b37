"""Build a ``FlightSeries`` from a reader's ``RawLog``: time base, state, inputs, segments.

A reader's :class:`~pmpc_offboard.replay.timeseries.RawLog` holds one channel per quantity, each
on its own time stamps (topics come at 2-250 Hz). :func:`build_series` then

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
   recorded tick times (missing ticks become invalid points, see ``ticks.tick_grid``) and the
   state is taken from the rows at those times as is, with no interpolation
   (``FlightSeries.time_base == "recorded_ticks"``); otherwise the log is resampled like any
   other (``"resampled"``). On recorded ticks the log's ``input_delay_s`` column (the
   sample -> in-effect delay d_k of each row's input, real-time flights) is kept, so the
   transitions are rebuilt as ``ParallelMPC.step`` stored them with its delay compensation
   (``ticks.tick_transitions``);
3. marks where the data are valid (no channel gap larger than a few of its own periods), where the
   vehicle was airborne, and splits segments at estimator resets and position jumps, so that the
   transitions (S_{k-1}, U_{k-1}, S_k) handed to the experience pool (eq. (7), Alg. 3 steps 7-12)
   never straddle a discontinuity.

Pure numpy: no file access here (the readers do that at the edge).
"""

from __future__ import annotations

import logging
import math

import numpy as np

from pmpc_offboard.algorithm.layout import NU, NX, POS
from pmpc_offboard.errors import LogFormatError
from pmpc_offboard.frames import euler_from_quat_array, euler_rates_from_body_rates_array
from pmpc_offboard.replay.resample import (
    fresh,
    interp_hermite,
    interp_hold,
    interp_linear,
    interp_quat,
    sample_exact,
)
from pmpc_offboard.replay.segments import airborne_from_height, cut_segments
from pmpc_offboard.replay.ticks import TICK_GRID_TOL_S, tick_grid
from pmpc_offboard.replay.timeseries import (
    MODE_FIT,
    MODE_SHADOW,
    MODES,
    TIME_BASE_RESAMPLED,
    TIME_BASE_TICKS,
    Channel,
    FlightSeries,
    RawLog,
    SeriesConfig,
)

_LOG = logging.getLogger(__name__)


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
        state[:, POS] = sample_exact(pos, t)
    elif vel is not raw.vel_ned_m_s or not np.array_equal(vel.t_s, pos.t_s):
        state[:, POS] = interp_linear(pos, t)
    else:
        state[:, POS] = interp_hermite(pos, vel, t)
    state[:, 3:6] = sample_exact(vel, t) if exact else interp_linear(vel, t)
    if att is raw.q_wxyz:
        q_t = sample_exact(att, t) if exact else interp_quat(att, t)
        euler = euler_from_quat_array(q_t)
    else:
        euler = sample_exact(att, t) if exact else interp_linear(att, t, angle_cols=(0, 1, 2))
    state[:, 6:9] = euler
    if rates is not None:
        pqr = sample_exact(rates, t) if exact else interp_linear(rates, t)
        state[:, 9:12] = euler_rates_from_body_rates_array(euler, pqr)
    elif eul_rates is not None:
        state[:, 9:12] = sample_exact(eul_rates, t) if exact else interp_linear(eul_rates, t)
    else:
        warnings.append("no body rates logged: Euler-angle rates differentiated from attitude")
        un = np.unwrap(np.nan_to_num(euler), axis=0)
        state[:, 9:12] = np.gradient(un, t, axis=0) if n > 1 else 0.0
        sources["body_rates"] = att.source + " (differentiated)"

    valid = np.ones(n, dtype=bool)
    if not exact:  # on recorded ticks a missing tick is a NaN row: the isfinite test below
        for ch in state_channels:
            valid &= fresh(ch, t, cfg)
    valid &= np.isfinite(state).all(axis=1)

    # Commanded input, held (the setpoint in force at t).
    u = np.full((n, NU), np.nan)
    u_rates = np.full((n, NU), np.nan)
    if raw.thrust_norm is not None and raw.thrust_norm.n > 0:
        thr = interp_hold(raw.thrust_norm, t)[:, 0]
        thr[~fresh(raw.thrust_norm, t, cfg, hold=True)] = np.nan
        sources["thrust"] = raw.thrust_norm.source
        if raw.att_sp_euler_rad is not None and raw.att_sp_euler_rad.n > 0:
            u[:, 0] = thr
            u[:, 1:4] = interp_hold(raw.att_sp_euler_rad, t)
            u[~fresh(raw.att_sp_euler_rad, t, cfg, hold=True)] = np.nan
            sources["attitude_setpoint"] = raw.att_sp_euler_rad.source
        if raw.rates_sp_frd_rad_s is not None and raw.rates_sp_frd_rad_s.n > 0:
            u_rates[:, 0] = thr
            u_rates[:, 1:4] = interp_hold(raw.rates_sp_frd_rad_s, t)
            u_rates[~fresh(raw.rates_sp_frd_rad_s, t, cfg, hold=True)] = np.nan
            sources["rates_setpoint"] = raw.rates_sp_frd_rad_s.source

    pos_sp = np.full((n, 3), np.nan)
    yaw_sp = np.full(n, np.nan)
    if raw.pos_sp_ned_m is not None and raw.pos_sp_ned_m.n > 0:
        pos_sp = interp_hold(raw.pos_sp_ned_m, t)
        sources["position_setpoint"] = raw.pos_sp_ned_m.source
    if raw.yaw_sp_rad is not None and raw.yaw_sp_rad.n > 0:
        yaw_sp = interp_hold(raw.yaw_sp_rad, t)[:, 0]

    input_delay = None
    # a column of NaN only records no delay at all (e.g. ticks written without one): as absent
    if raw.input_delay_s is not None and np.isfinite(raw.input_delay_s.values).any():
        if exact:
            # held like the input it belongs to (the same row, the same rule)
            input_delay = interp_hold(raw.input_delay_s, t)[:, 0]
            sources["input_delay"] = raw.input_delay_s.source
        elif np.nan_to_num(raw.input_delay_s.values).any():
            warnings.append("input delays are used on recorded ticks only: resampled log,"
                            " transitions taken at the sample instants")

    offboard = None
    if raw.offboard is not None and raw.offboard.n > 0:
        offboard = np.nan_to_num(interp_hold(raw.offboard, t)[:, 0], nan=0.0) > 0.5
        sources["offboard"] = raw.offboard.source

    # Airborne.
    armed = None
    if raw.armed is not None and raw.armed.n > 0:
        armed = np.nan_to_num(interp_hold(raw.armed, t)[:, 0], nan=0.0) > 0.5
    if raw.airborne is not None and raw.airborne.n > 0:
        air_raw = interp_hold(raw.airborne, t)[:, 0]
        # Before the first land-detector sample: unknown -> take the first sample's value.
        first = float(raw.airborne.values[0, 0])
        airborne = np.nan_to_num(air_raw, nan=first) > 0.5
        if armed is not None:
            airborne &= armed
        sources["airborne"] = raw.airborne.source
    else:
        airborne = airborne_from_height(t, state[:, 2], armed, cfg)
        warnings.append(
            f"no land detector in the log: airborne = armed and > {cfg.takeoff_height_m} m above"
            " the arming point"
            + ("" if armed is not None else " (no armed flag: above the lowest point)")
        )
        sources["airborne"] = "height above arming point"

    # Segments: valid (and airborne) runs, split at resets and jumps.
    valid, segs, segment_id, seg_warnings = cut_segments(raw, t, valid, airborne, cfg, exact)
    warnings += seg_warnings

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
