"""A real-time flight's log replays the delayed transitions its live pool stored.

With an input delay d_k (``controller.csv``'s ``input_delay_s``) ``ParallelMPC.step`` stores
(interp(S_{k-2}, S_{k-1}, alpha_{k-2}), U_{k-2}, interp(S_{k-1}, S_k, alpha_{k-1})) at tick k
(Alg. 3 steps 7-12 at the instants the inputs took effect). The reader rebuilds exactly those
from the rows (``ticks.tick_transitions``, sharing ``delay_compensation.interpolate_state``).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from pmpc_offboard.algorithm.delay_compensation import MAX_DELAY_FRACTION, interpolate_state
from pmpc_offboard.algorithm.layout import Interface
from pmpc_offboard.algorithm.mpc_config import MPCConfig
from pmpc_offboard.algorithm.parallel_mpc import nominal_parallel_mpc
from pmpc_offboard.algorithm.pmpc_config import PMPCConfig
from pmpc_offboard.algorithm.references import Hover
from pmpc_offboard.errors import InputError
from pmpc_offboard.replay import read_log
from pmpc_offboard.replay.fit import FitConfig, replay_fit
from pmpc_offboard.replay.ticks import tick_transitions
from pmpc_offboard.replay.timeseries import TIME_BASE_TICKS
from pmpc_offboard.service.recorder import COLUMNS, ControllerLog, TickRecord

DT = 0.02


def _flight(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Return (states (n, 12), inputs (n, 4)) of a smooth hover with noise; yaw crosses ±π."""
    rng = np.random.default_rng(seed)
    k = np.arange(n)[:, None]
    x = np.hstack([
        np.column_stack([0.1 * np.sin(0.03 * k), 0.1 * np.cos(0.02 * k),
                         -1.0 - 0.05 * np.sin(0.05 * k)]),
        rng.normal(0.0, 0.05, (n, 3)),
        rng.normal(0.0, 0.02, (n, 2)),
        ((3.1 + 0.002 * k + math.pi) % (2 * math.pi)) - math.pi,
        rng.normal(0.0, 0.05, (n, 3)),
    ])  # fmt: skip
    u = np.column_stack([0.33 + rng.normal(0, 0.01, n), rng.normal(0, 0.02, (n, 2)), x[:, 8]])
    return x, u


def _delays(n: int, seed: int) -> np.ndarray:
    """Return d_k [s]: lockstep-like zeros, then real-time delays of 3-15 ms, some > 0.95 dt."""
    rng = np.random.default_rng(seed)
    d = rng.uniform(0.003, 0.015, n)
    d[:40] = 0.0  # delay compensation off at first: the two rules meet at tick 40
    d[200:205] = 0.05  # late setpoints: clipped to 0.95 dt
    return d


def _record(t: float, x: np.ndarray, u: np.ndarray, d: float) -> TickRecord:
    return TickRecord(
        t_vehicle_s=t, t_traj_s=math.nan, phase="track", mode="OFFBOARD", armed=True,
        in_air=True, offboard=True, kind="track", state=tuple(float(v) for v in x),
        ref_pos_ned_m=(0.0, 0.0, -1.0), u_raw=tuple(float(v) for v in u),  # type: ignore[arg-type]
        u_sent=tuple(float(v) for v in u),  # type: ignore[arg-type]
        safety_flags=0, status="solved", model_source="nominal", model_version=0,
        pred_err_m=math.nan, pool_size=0, step_ms=1.0, latency_ms=1.0, pos_age_s=0.0,
        att_age_s=0.0, deadline_miss=False, input_delay_s=d,
    )  # fmt: skip


def _keys(s: np.ndarray, u: np.ndarray, s_next: np.ndarray) -> set[bytes]:
    return {np.concatenate([a, b, c]).tobytes() for a, b, c in zip(s, u, s_next, strict=True)}


def test_recorder_writes_the_input_delay_column(tmp_path: Path) -> None:
    assert COLUMNS[-1] == "input_delay_s"
    with ControllerLog(tmp_path / "c.csv") as rec:
        rec.write(_record(1.0, np.zeros(12), np.zeros(4), 0.0123456789012345))
        rec.write(_record(1.02, np.zeros(12), np.zeros(4), math.nan))
    rows = (tmp_path / "c.csv").read_text().splitlines()
    assert rows[1].endswith(",0.0123456789012345") and rows[2].endswith(",nan")


def test_replayed_delayed_transitions_equal_a_parallel_mpcs_pool(tmp_path: Path) -> None:
    # GIVEN a ParallelMPC stepped as the daemon steps it in real time: state S_k, the input
    # flown since the previous tick (u_sent_{k-1}) and the delay it acted with (d_{k-1})
    n = 300
    x, u = _flight(n, seed=11)
    d = _delays(n, seed=12)
    t0 = 8.119
    times = t0 + DT * np.arange(n)
    cfg = PMPCConfig(mpc=MPCConfig(interface=Interface.ATTITUDE), pool_capacity=1000)
    pm = nominal_parallel_mpc(Interface.ATTITUDE, Hover(pos_ned_m=(0.0, 0.0, -1.0)), cfg)
    try:
        for k in range(n):
            pm.step(x[k], float(times[k]), u_applied=None if k == 0 else u[k - 1],
                    input_delay_s=float(d[k]),
                    applied_delay_s=None if k == 0 else float(d[k - 1]))
        pool = pm.pool.snapshot()
    finally:
        pm.close()
    assert len(pool) >= 250, len(pool)
    # ... and the controller log of those ticks (the recorder's repr floats)
    with ControllerLog(tmp_path / "controller.csv") as rec:
        for k in range(n):
            rec.write(_record(float(times[k]), x[k], u[k], float(d[k])))
    # WHEN the flight directory is read as `replay --mode fit` reads it
    series = read_log(tmp_path)
    assert series.time_base == TIME_BASE_TICKS
    assert series.input_delay_s is not None and np.array_equal(series.input_delay_s, d)
    (seg,) = series.segment_list
    replayed = _keys(*series.transitions(seg))
    # THEN every transition of the live pool is among the replayed ones, bit for bit
    live = _keys(pool.s, pool.u, pool.s_next)
    assert live <= replayed, f"{len(live - replayed)} of {len(live)} pool transitions missing"
    # (the delayed ones matter: read as lockstep, almost none would match)
    lockstep = _keys(x[:-1], u[:-1], x[1:])
    assert len(live & lockstep) <= 40
    # and replay fit's pool holds exactly the replayed transitions (its 𝒩 exceeds the log)
    res = replay_fit(series, FitConfig(pool_capacity=2000, warmup_transitions=0))
    fp = res.final_pool
    assert _keys(fp.s, fp.u, fp.s_next) == replayed


def test_tick_transitions_follow_the_controllers_rule() -> None:
    # GIVEN 5 ticks: no delay, no delay, then 5 ms, 40 ms (clipped) and unknown (NaN)
    rng = np.random.default_rng(3)
    s = rng.normal(size=(6, 12))
    s[:, 8] = [3.1, -3.1, 3.0, -3.0, 3.1, 0.0]  # yaw across ±π: the short arc
    u = rng.normal(size=(6, 4))
    d = np.array([0.0, 0.0, 0.005, 0.04, math.nan, 0.01])
    sa, ua, sb = tick_transitions(s, u, d, DT)
    assert sa.shape == (5, 12) and ua.shape == (5, 4)
    # tick 1 and 2: the delay before the input was 0 -> (S_{k-1}, U_{k-1}, S_k)
    for k in (1, 2):
        assert np.array_equal(sa[k - 1], s[k - 1]) and np.array_equal(ua[k - 1], u[k - 1])
        assert np.array_equal(sb[k - 1], s[k])
    # tick 3: U_1 from its instant (alpha 0: S_1, angles wrapped) to U_2's (alpha 0.25)
    assert np.allclose(sa[2], s[1], rtol=0.0, atol=1e-15)
    assert np.array_equal(sa[2], interpolate_state(s[1], s[2], 0.0))
    assert np.array_equal(ua[2], u[1])
    assert np.array_equal(sb[2], interpolate_state(s[2], s[3], 0.005 / DT))
    # tick 4: clipped alpha of the 40 ms delay; yaw interpolated the short way
    assert np.array_equal(sa[3], interpolate_state(s[2], s[3], 0.005 / DT))
    assert np.array_equal(sb[3], interpolate_state(s[3], s[4], MAX_DELAY_FRACTION))
    assert abs(sb[3][8]) > 3.0
    # tick 5: U_4 acted with an unknown delay: nothing stored
    assert np.isnan(sa[4]).all()
    # no delay column: the lockstep pairs
    sa0, ua0, sb0 = tick_transitions(s, u, None, DT)
    assert np.array_equal(sa0, s[:-1]) and np.array_equal(ua0, u[:-1])
    assert np.array_equal(sb0, s[1:])
    # the first tick of a delayed chain stores nothing (no S_{k-2})
    sa1, _, _ = tick_transitions(s[2:], u[2:], d[2:], DT)
    assert np.isnan(sa1[0]).all() and np.isfinite(sa1[1]).all()


def test_tick_transitions_reject_bad_input() -> None:
    s, u = np.zeros((4, 12)), np.zeros((4, 4))
    with pytest.raises(InputError, match="input_delay_s"):
        tick_transitions(s, u, np.array([0.0, -0.001, 0.0, 0.0]), DT)
    with pytest.raises(InputError, match="input_delay_s"):
        tick_transitions(s, u, np.zeros(3), DT)
    with pytest.raises(InputError, match="dt_s"):
        tick_transitions(s, u, None, 0.0)
    with pytest.raises(InputError, match="state"):
        tick_transitions(np.zeros((4, 11)), u, None, DT)


def test_a_log_without_delays_replays_lockstep_pairs(tmp_path: Path) -> None:
    # GIVEN ticks recorded without a delay (all nan: as an older log without the column)
    n = 100
    x, u = _flight(n, seed=5)
    with ControllerLog(tmp_path / "controller.csv") as rec:
        for k in range(n):
            rec.write(_record(8.0 + DT * k, x[k], u[k], math.nan))
    series = read_log(tmp_path)
    # THEN the transitions are the sample-instant pairs
    assert series.input_delay_s is None
    sp, up, sn = series.transitions(series.segment_list[0])
    assert np.array_equal(sp, x[:-1]) and np.array_equal(up, u[:-1])
    assert np.array_equal(sn, x[1:])
