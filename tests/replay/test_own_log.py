"""Our own controller log replays on its recorded ticks, bit for bit.

The recorder writes floats with ``repr`` (round trip); when the ticks are one control period
apart the reader uses them as the time base as recorded, so the transitions it derives are the
(S_{k-1}, u_sent_{k-1}, S_k) the live experience pool stored (eq. (7), Alg. 3 steps 7-12).
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np

from pmpc_offboard.replay import read_log
from pmpc_offboard.replay.ticks import tick_grid
from pmpc_offboard.replay.timeseries import TIME_BASE_RESAMPLED, TIME_BASE_TICKS
from pmpc_offboard.service.recorder import ControllerLog, TickRecord

DT = 0.02


def _record(t: float, state: np.ndarray, u: np.ndarray, offboard: bool = True) -> TickRecord:
    return TickRecord(
        t_vehicle_s=t, t_traj_s=math.nan, phase="track", mode="OFFBOARD" if offboard else "POSCTL",
        armed=True, in_air=True, offboard=offboard, kind="track",
        state=tuple(float(v) for v in state), ref_pos_ned_m=(0.0, 0.0, -1.0),
        u_raw=tuple(float(v) for v in u), u_sent=tuple(float(v) for v in u),  # type: ignore[arg-type]
        safety_flags=0, status="solved", model_source="nominal", model_version=0,
        pred_err_m=math.nan, pool_size=0, step_ms=1.0, latency_ms=1.0, pos_age_s=0.0,
        att_age_s=0.0, deadline_miss=False,
    )  # fmt: skip


def _flight(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Return (states (n, 12), inputs (n, 4)): noisy values no decimal format keeps exactly."""
    rng = np.random.default_rng(seed)
    k = np.arange(n)[:, None]
    x = np.hstack([
        np.column_stack([np.sin(0.03 * k), np.cos(0.02 * k), -1.0 - 0.1 * np.sin(0.05 * k)]),
        rng.normal(0.0, 0.3, (n, 3)),
        rng.normal(0.0, 0.1, (n, 2)),
        # yaw sweeping across ±π: a resampler's unwrap/wrap would change its last bits
        ((3.0 + 0.01 * k + math.pi) % (2 * math.pi)) - math.pi,
        rng.normal(0.0, 0.2, (n, 3)),
    ])  # fmt: skip
    u = np.column_stack([0.33 + rng.normal(0, 0.02, n), rng.normal(0, 0.05, (n, 2)), x[:, 8]])
    return x, u


def _write(path: Path, times: np.ndarray, x: np.ndarray, u: np.ndarray,
           offboard: np.ndarray | None = None) -> None:
    with ControllerLog(path) as rec:
        for i, t in enumerate(times):
            ob = True if offboard is None else bool(offboard[i])
            rec.write(_record(float(t), x[i], u[i], ob))


def test_tick_grid_keeps_recorded_times_and_marks_missing_ticks() -> None:
    # GIVEN lockstep-like ticks with the 1 ms jitter seen at phase changes, one lost tick,
    # a real-time tick 0.3 periods after the previous one (after a late sample) and a gap that
    # is no whole number of periods
    ticks = [8.119 + DT * i for i in range(50)]
    ticks[4] += 0.001  # within a quarter period: still the next tick
    del ticks[6]  # lost
    early = ticks[-1] + 0.3 * DT
    odd = early + 1.5 * DT
    grid = tick_grid(np.asarray([*ticks, early, odd]), 50.0)
    # THEN every tick is on the time base at its recorded time
    assert grid is not None
    for v in [*ticks, early, odd]:
        assert v in grid
    # and there is one point for the lost tick, one before the early tick and one inside the
    # 1.5-period gap (ParallelMPC chains neither)
    assert grid.size == len(ticks) + 2 + 1 + 1 + 1
    assert np.all(np.diff(grid) > 0)
    i = int(np.flatnonzero(grid == early)[0])
    assert grid[i - 1] < early and grid[i - 2] == ticks[-1]


def test_stale_hold_rows_are_no_ticks(tmp_path: Path) -> None:
    # GIVEN a log with a stale-hold row between two ticks (it re-sends at the newest sample's
    # time, here 0.3 periods after the last tick; the controller is not stepped)
    n = 200
    x, u = _flight(n, seed=7)
    times = 8.119 + DT * np.arange(n)
    with ControllerLog(tmp_path / "controller.csv") as rec:
        for i in range(n):
            rec.write(_record(float(times[i]), x[i], u[i]))
            if i == 100:
                stale = _record(float(times[i]) + 0.3 * DT, x[i] + 1.0, u[i])
                rec.write(replace(stale, kind="stale_hold"))
    s = read_log(tmp_path)
    # THEN it is not on the time base, and the ticks around it chain as recorded
    assert s.time_base == TIME_BASE_TICKS
    assert np.array_equal(s.t_s, times) and np.array_equal(s.state, x)


def test_tick_grid_refuses_jittery_ticks() -> None:
    # GIVEN ticks of a real-time link, jittering by up to 40 % of a period
    rng = np.random.default_rng(1)
    t = np.arange(200) * DT + rng.uniform(-0.4, 0.4, 200) * DT
    # THEN they are not a tick time base (the reader resamples them)
    assert tick_grid(t, 50.0) is None
    assert tick_grid(np.arange(100) * 0.01, 50.0) is None  # a 100 Hz log is not a 50 Hz grid


def test_controller_log_replays_bit_for_bit(tmp_path: Path) -> None:
    # GIVEN a controller log written by the recorder, ticks one period apart
    n = 300
    x, u = _flight(n)
    times = 8.119 + DT * np.arange(n)
    _write(tmp_path / "controller.csv", times, x, u)
    # WHEN it is read as replay reads a flight directory
    s = read_log(tmp_path)
    # THEN the time base is the recorded ticks and the state the recorded rows, exactly
    assert s.time_base == TIME_BASE_TICKS
    assert np.array_equal(s.t_s, times)
    assert np.array_equal(s.state, x)
    assert s.offboard is not None and s.offboard.all()
    # and the transitions are (S_{k-1}, u_sent_{k-1}, S_k) of consecutive rows
    (seg,) = s.segment_list
    sp, up, sn = s.transitions(seg)
    assert np.array_equal(sp, x[:-1]) and np.array_equal(up, u[:-1]) and np.array_equal(sn, x[1:])


def test_rows_outside_offboard_carry_no_input(tmp_path: Path) -> None:
    # GIVEN 100 rows before OFFBOARD (PX4 ignored what was sent) then 200 in OFFBOARD
    n = 300
    x, u = _flight(n, seed=2)
    ob = np.arange(n) >= 100
    _write(tmp_path / "controller.csv", 8.119 + DT * np.arange(n), x, u, ob)
    s = read_log(tmp_path)
    # THEN only transitions whose input was flown are replayed
    sp, up, _ = s.transitions(s.segment_list[0])
    assert sp.shape[0] == 199
    assert np.array_equal(up, u[100:-1])


def test_jittery_controller_log_is_resampled(tmp_path: Path) -> None:
    # GIVEN a real-time flight's log: ticks jitter by up to 40 % of a period
    n = 300
    x, u = _flight(n, seed=3)
    rng = np.random.default_rng(4)
    times = 8.0 + DT * np.arange(n) + rng.uniform(-0.4, 0.4, n) * DT
    _write(tmp_path / "controller.csv", times, x, u)
    s = read_log(tmp_path)
    # THEN it is resampled onto the uniform grid like any other log, and says so
    assert s.time_base == TIME_BASE_RESAMPLED
    assert np.allclose(np.diff(s.t_s), DT)
    assert any("not on the 50 Hz grid" in w for w in s.warnings)


def test_a_lost_tick_breaks_the_chain(tmp_path: Path) -> None:
    # GIVEN a log with one tick missing (the pool stores no transition across it)
    n, lost = 300, 150
    x, u = _flight(n, seed=5)
    keep = np.arange(n) != lost
    _write(tmp_path / "controller.csv", (8.119 + DT * np.arange(n))[keep], x[keep], u[keep])
    s = read_log(tmp_path)
    assert s.time_base == TIME_BASE_TICKS
    # THEN no replayed transition spans the lost tick
    pairs = [s.transitions(seg) for seg in s.segments()]
    sp = np.concatenate([p[0] for p in pairs])
    sn = np.concatenate([p[2] for p in pairs])
    assert sp.shape[0] == n - 1 - 2
    before, after = x[lost - 1], x[lost + 1]
    assert not any((a == before).all() and (b == after).all() for a, b in zip(sp, sn, strict=True))


def test_a_log_of_mostly_hover_rows_keeps_every_row(tmp_path: Path) -> None:
    # GIVEN a short flight's log: most rows hover (empty status and model source), a stale
    # hold at the same time stamp as the tick before it (a repeated time)
    n = 200
    x, u = _flight(n, seed=8)
    times = 8.119 + DT * np.arange(n)
    with ControllerLog(tmp_path / "controller.csv") as rec:
        for i in range(n):
            r = _record(float(times[i]), x[i], u[i])
            rec.write(r if i >= 150 else replace(r, kind="hover", status="", model_source=""))
            if i == 160:
                rec.write(replace(r, kind="stale_hold", status="", model_source=""))
    s = read_log(tmp_path)
    # THEN no row is taken for a cut line, and the ticks replay as recorded
    assert s.frames_skipped == 0, s.warnings
    assert s.time_base == TIME_BASE_TICKS
    assert np.array_equal(s.state, x)
    sp, up, sn = s.transitions(s.segment_list[0])
    assert np.array_equal(sp, x[:-1]) and np.array_equal(up, u[:-1]) and np.array_equal(sn, x[1:])
