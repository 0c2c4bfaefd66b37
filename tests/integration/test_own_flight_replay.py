"""Our own flight, recorded, then replayed: the replay sees what the live pool saw.

One short lockstep flight of the built-in simulator (module fixture, ~15 s) is shared by:
the checkpoint it leaves (``DIR/model.ckpt``, the live experience pool), the replay reader's
transitions (the code path of ``replay --mode fit``), the ``.tlog`` read back by pymavlink, the
warm start of ``fly --model DIR/model.ckpt`` and ``replay --mode shadow --trajectory``. One short
real-time flight (~15 s wall) checks the same for the delayed transitions the pool stores when
setpoints act d_k after their sample (``controller.csv``'s ``input_delay_s``).
"""

from __future__ import annotations

import asyncio
import csv
import itertools
import json
from pathlib import Path

import numpy as np
import pytest

from pmpc_offboard.algorithm.layout import STATE_NAMES
from pmpc_offboard.checkpoint import FLIGHT_CHECKPOINT, load_checkpoint
from pmpc_offboard.replay.detect import read_log
from pmpc_offboard.replay.run import run_replay
from pmpc_offboard.replay.timeseries import TIME_BASE_TICKS
from pmpc_offboard.service.controller_setup import build_controller, build_reference
from pmpc_offboard.service.flight_config import FlightConfig
from pmpc_offboard.service.runner import FlightSummary, fly
from pmpc_offboard.service.step_margin import DISCARDED_STEPS, WARMUP_STEPS

pytestmark = pytest.mark.integration

HOVER_NED_M = (0.0, 0.0, -1.0)


def _cfg(**over: object) -> FlightConfig:
    base: dict[str, object] = dict(
        trajectory="hover",
        trajectory_params={"pos_ned_m": HOVER_NED_M},
        duration_s=3.0,
        scenario="nominal",
        seed=0,
        sim_time_mode="lockstep",
        track_start_s=None,
    )
    base.update(over)
    return FlightConfig(**base)  # type: ignore[arg-type]


@pytest.fixture(scope="module")
def flight(tmp_path_factory: pytest.TempPathFactory) -> FlightSummary:
    out = tmp_path_factory.mktemp("own_flight")
    res = asyncio.run(fly(_cfg(), vehicle_uri=None, out_dir=out))
    assert res.ok, res.reason
    return res


def _key(s: np.ndarray, u: np.ndarray, s_next: np.ndarray) -> bytes:
    return np.concatenate([s, u, s_next]).tobytes()


def _replayed_transitions(series, d, tmp_path) -> set:
    """Return the reader's transitions of flight directory ``d`` as keys.

    Also checks that `replay --mode fit`'s own pool (𝒩 = 2000 > these flights) holds exactly them.
    """
    parts = [series.transitions(seg, "attitude") for seg in series.segments()]
    s_r, u_r, n_r = (np.concatenate([p[i] for p in parts]) for i in range(3))
    replayed = {_key(a, b, c) for a, b, c in zip(s_r, u_r, n_r, strict=True)}
    run_replay(d, "fit", tmp_path / "fit")
    _, fit_pool = load_checkpoint(tmp_path / "fit" / "model.npz")
    assert {_key(a, b, c) for a, b, c in zip(fit_pool.s, fit_pool.u, fit_pool.s_next,
                                             strict=True)} == replayed  # fmt: skip
    return replayed



@pytest.mark.timeout(120)
def test_replayed_transitions_equal_the_live_pools(
    flight: FlightSummary, tmp_path: Path
) -> None:
    d = flight.out_dir
    # GIVEN the checkpoint the flight left: the live pool's latest <= capacity transitions
    assert flight.summary["checkpoint"] == FLIGHT_CHECKPOINT
    assert json.loads((d / "summary.json").read_text())["checkpoint"] == FLIGHT_CHECKPOINT
    _, pool = load_checkpoint(d / FLIGHT_CHECKPOINT)
    assert len(pool) >= 200, "too short a flight to compare anything"
    assert pool.first_seq > 0, "the pool should have wrapped (FIFO of eq. 7 exercised)"
    # WHEN the flight directory is read as `replay --mode fit` reads it
    series = read_log(d)
    assert series.time_base == TIME_BASE_TICKS  # lockstep ticks: no resampling
    replayed = _replayed_transitions(series, d, tmp_path)
    # THEN every pool transition is among the replayed ones, bit for bit (repr in the CSV)
    with (d / "controller.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    logged_states = {np.array([float(r[k]) for k in STATE_NAMES]).tobytes() for r in rows}
    # (lockstep: no delay compensation, every setpoint acts at its sample instant)
    assert {r["input_delay_s"] for r in rows if r["kind"] in ("track", "hover")} == {"0.0"}
    missing = [
        i
        for i, (a, b, c) in enumerate(zip(pool.s, pool.u, pool.s_next, strict=True))
        if _key(a, b, c) not in replayed
    ]
    # The one tolerated exception: the newest transition, when the loop was switched off
    # (landing) while that step ran: the step stored it, but its tick was never recorded, so
    # no log can hold its S_k. Any other miss is a reader or recorder bug.
    for i in missing:
        assert i == len(pool) - 1, f"pool transition {i} of {len(pool)} not replayed"
        assert pool.s_next[i].tobytes() not in logged_states
        assert pool.s[i].tobytes() in logged_states
    assert len(pool) - len(missing) >= len(pool) - 1


@pytest.fixture(scope="module")
def realtime_flight(tmp_path_factory: pytest.TempPathFactory) -> FlightSummary:
    out = tmp_path_factory.mktemp("own_flight_rt")
    # a loaded machine may make steps late: that is part of what is replayed (held inputs,
    # broken chains), so the overrun abort is off and the flight need not end "ok". Without
    # estimator noise (what is checked is the replay): with it most samples lie beyond
    # RTI_TOLERANCE of the prediction and the step relinearises its first stage, which costs
    # time (one flight under a load of 6.5 on 2 cores: 182 refreshes in 300 ticks, 50
    # transitions left in the pool)
    res = asyncio.run(fly(_cfg(sim_time_mode="realtime", overrun_abort_fraction=2.0,
                               sim_sensor_noise="off"),
                          vehicle_uri=None, out_dir=out))
    assert (out / FLIGHT_CHECKPOINT).exists(), res.reason
    return res


@pytest.mark.timeout(120)
def test_realtime_flights_replay_the_pools_delayed_transitions(
    realtime_flight: FlightSummary, tmp_path: Path
) -> None:
    d = realtime_flight.out_dir
    # a real-time flight timed its steps before arming (structure only: the figures are this
    # machine's)
    margin = realtime_flight.summary["step_margin"]
    assert margin["checked"] and margin["rate_hz"] == 50.0
    assert margin["steps"] == WARMUP_STEPS - DISCARDED_STEPS
    assert margin["step_high_ms"] >= margin["step_p50_ms"] > 0.0
    # GIVEN the live pool of a real-time flight (setpoints act d_k after their sample)
    # (a loaded machine holds inputs and so breaks chains: the pool then holds fewer, each
    # still compared bit for bit)
    _, pool = load_checkpoint(d / FLIGHT_CHECKPOINT)
    assert len(pool) >= 20, "too short a flight to compare anything"
    with (d / "controller.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    track = [float(r["input_delay_s"]) for r in rows if r["kind"] == "track"]
    assert track and min(track) > 0.0, "real time: every track setpoint acts after its sample"
    logged_states = {np.array([float(r[k]) for k in STATE_NAMES]).tobytes() for r in rows}
    # its transitions are the delayed ones, between interpolated states, not logged rows
    interpolated = sum(s.tobytes() not in logged_states for s in pool.s)
    assert interpolated >= 0.9 * len(pool), (interpolated, len(pool))
    # WHEN the flight directory is read as `replay --mode fit` reads it
    series = read_log(d)
    assert series.time_base == TIME_BASE_TICKS
    assert series.input_delay_s is not None
    replayed = _replayed_transitions(series, d, tmp_path)
    # THEN every pool transition is among the replayed ones, bit for bit
    missing = [
        i
        for i, (a, b, c) in enumerate(zip(pool.s, pool.u, pool.s_next, strict=True))
        if _key(a, b, c) not in replayed
    ]
    assert not missing, f"{len(missing)} of {len(pool)} pool transitions not replayed: {missing}"


@pytest.mark.timeout(60)
def test_tlog_opens_in_pymavlink_with_every_frame_intact(flight: FlightSummary) -> None:
    from pymavlink import mavutil

    path = flight.out_dir / "flight.tlog"
    data = path.read_bytes()
    # GIVEN the records as written: 8-byte big-endian µs stamp + one MAVLink frame each
    pos, frames = 0, 0
    while pos + 10 <= len(data):
        magic, length = data[pos + 8], data[pos + 9]
        if magic == 0xFD:
            size = 12 + length + (13 if data[pos + 10] & 1 else 0)
        else:
            assert magic == 0xFE, f"record at byte {pos} has no MAVLink magic"
            size = 8 + length
        pos += 8 + size
        frames += 1
    assert pos == len(data), "trailing bytes: a record is cut"
    # WHEN pymavlink reads the file
    mlog = mavutil.mavlink_connection(str(path))
    seen: dict[str, int] = {}
    stamps: list[float] = []
    try:
        while (m := mlog.recv_match()) is not None:
            seen[m.get_type()] = seen.get(m.get_type(), 0) + 1
            stamps.append(m._timestamp)
    finally:
        mlog.close()
    # THEN it decodes every frame (none bad), in time order, both directions
    assert seen.get("BAD_DATA", 0) == 0
    assert sum(seen.values()) == frames
    assert seen["LOCAL_POSITION_NED"] > 100 and seen["SET_ATTITUDE_TARGET"] > 100
    assert all(b >= a for a, b in itertools.pairwise(stamps))
    # and the replay reader finds the OFFBOARD stretch in it (PX4 HEARTBEAT custom_mode)
    series = read_log(path)
    assert series.offboard is not None and series.offboard.any()


@pytest.mark.timeout(60)
def test_fly_model_starts_from_the_flights_own_pool(flight: FlightSummary) -> None:
    ckpt = flight.out_dir / FLIGHT_CHECKPOINT
    _, pool = load_checkpoint(ckpt)
    cfg = _cfg(model_path=str(ckpt))
    pm, _ = build_controller(cfg, build_reference(cfg))
    try:
        seeded = pm.pool.snapshot()
        n = min(len(pool), pm.pool.capacity)
        assert len(seeded) == n
        assert np.array_equal(seeded.s, pool.s[-n:])
        assert np.array_equal(seeded.u, pool.u[-n:])
        assert np.array_equal(seeded.s_next, pool.s_next[-n:])
    finally:
        pm.close()


@pytest.mark.timeout(120)
def test_shadow_with_the_flown_trajectory_matches_the_flight(
    flight: FlightSummary, tmp_path: Path
) -> None:
    d = flight.out_dir
    # GIVEN the trajectory the flight tracked (hover 1 m up, as `fly --config` builds it), from
    # the tracking start on, where fly flew it
    from pmpc_offboard.replay.run import trajectory_spec

    cfg_toml = tmp_path / "fly.toml"
    cfg_toml.write_text('[fly]\ntrajectory = "hover"\n[fly.trajectory_params]\n'
                        "pos_ned_m = [0.0, 0.0, -1.0]\n")  # fmt: skip
    t_track = next(t for t, p in flight.summary["phases"] if p == "track")
    spec = trajectory_spec("hover", cfg_toml, t0_s=t_track, anchor="origin")
    # WHEN shadow mode runs the MPC on the logged states against it, and against a helix
    # aligned by default
    hov = run_replay(d, "shadow", tmp_path / "hover", trajectory=spec)
    hel = run_replay(d, "shadow", tmp_path / "helix", trajectory="helix")
    # THEN the references are named, and the default alignment is the first OFFBOARD sample
    assert hov["reference"] == "trajectory:hover" and hel["reference"] == "trajectory:helix"
    assert hov["alignment"]["t0_rule"] == "given" and hov["alignment"]["t0_s"] == t_track
    al = hel["alignment"]
    assert al["t0_rule"].startswith("first OFFBOARD") and al["anchor"] == "start"
    offb_t = [t for t, m in flight.summary["mode_changes"] if m == "OFFBOARD"]
    assert offb_t and abs(al["t0_s"] - offb_t[0]) < 0.1
    for name, t0 in (("hover", t_track), ("helix", al["t0_s"])):
        t_cmd = np.genfromtxt(tmp_path / name / "shadow_commands.csv", delimiter=",",
                              names=True)["t_s"]  # fmt: skip
        assert t_cmd.min() >= t0
    # and the MPC's thrust against the flown reference is close to what was flown (measured
    # 0.026; the log's own setpoints give 0.039), against the helix (2 m away, moving) it is
    # not (0.57): the comparison sees the trajectory
    rh = hov["shadow"]["command_rmse"]["thrust_norm"]
    rx = hel["shadow"]["command_rmse"]["thrust_norm"]
    assert rh < 0.05, rh
    assert rx > 5.0 * rh, (rx, rh)
