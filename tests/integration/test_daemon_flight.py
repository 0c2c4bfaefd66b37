"""The daemon flies the built-in simulator over loopback UDP, take-off to disarm."""

from __future__ import annotations

import csv
import itertools
import json
import math

import numpy as np
import pytest

from pmpc_offboard.service.flight_config import FlightConfig
from pmpc_offboard.service.runner import fly

pytestmark = pytest.mark.integration


def hover_config(**over) -> FlightConfig:
    base = dict(
        trajectory="hover",
        trajectory_params={"pos_ned_m": (0.0, 0.0, -1.0)},
        duration_s=3.0,
        scenario="nominal",
        sim_time_mode="lockstep",
        track_start_s=None,
    )
    base.update(over)
    return FlightConfig(**base)


def track_errors_m(rows: list[dict[str, str]]) -> np.ndarray:
    """Return the position error [m] of every track row of a controller.csv."""
    track = [r for r in rows if r["phase"] == "track" and r["kind"] == "track"]
    pos = np.array([[float(r[k]) for k in ("x_n_m", "y_e_m", "z_d_m")] for r in track])
    ref = np.array([[float(r[k]) for k in ("ref_x_n_m", "ref_y_e_m", "ref_z_d_m")] for r in track])
    return np.linalg.norm(pos - ref, axis=1) if track else np.empty(0)


@pytest.mark.timeout(120)
async def test_short_flight_take_off_to_disarm_writes_complete_logs(tmp_path):
    # GIVEN the built-in simulator in lockstep and a 3 s hover track
    res = await fly(hover_config(), vehicle_uri=None, out_dir=tmp_path)
    # THEN the full sequence ran and ended landed and disarmed
    assert res.ok, res.reason
    phases = [p for _, p in res.summary["phases"]]
    assert phases[:5] == ["wait_telemetry", "prestream", "arm", "takeoff", "offboard"]
    assert phases[-3:] == ["land", "disarm", "done"]
    modes = [m for _, m in res.summary["mode_changes"]]
    assert "OFFBOARD" in modes and "AUTO_LAND" in modes
    # summary.json and the per-tick log are complete and consistent
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["outcome"] == "completed"
    lat = summary["tick_latency_ms"]
    assert set(lat) == {"p50", "p99", "max"} and 0.0 < lat["p50"] <= lat["p99"] <= lat["max"]
    assert 0 <= summary["deadline_misses"] <= summary["ticks"]
    assert summary["learner_updates"] > 0 and summary["fallbacks"] == 0
    # lockstep ticks have no wall deadline: no start-up step timing, and summary.json says why
    assert summary["step_margin"]["checked"] is False
    assert "lockstep" in summary["step_margin"]["reason"]
    # the summary's RMSE starts after the 5 s settle window, which a 3 s track never reaches
    assert summary["rmse_m"]["full"] is None
    with (tmp_path / "controller.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == (summary["ticks"] + summary["stale_hold_ticks"]
                         + summary["not_sent_ticks"])
    track = [r for r in rows if r["phase"] == "track"]
    assert len(track) >= 0.9 * 3.0 * 50
    # hovering 1 m up: the tracking error stays small and setpoints are finite and in limits
    err = track_errors_m(rows)
    assert err.size == len(track) and float(np.sqrt(np.mean(err**2))) < 0.3
    assert float(err.max()) < 0.5
    for r in rows:
        if r["kind"] == "not_sent":  # the step that ended after the switch off: nothing sent
            continue
        thrust = float(r["u_sent_0"])
        assert math.isfinite(thrust) and 0.05 <= thrust <= 0.9
    assert (tmp_path / "tracking.png").exists()
    # the raw link is a standard .tlog both ways (8-byte BE µs stamp + frame) that pymavlink
    # reads back intact: the vehicle's telemetry in, our setpoints out
    from pymavlink import mavutil

    mlog = mavutil.mavlink_connection(str(tmp_path / "flight.tlog"))
    seen: dict[str, int] = {}
    stamps = []
    try:
        while (m := mlog.recv_match()) is not None:
            seen[m.get_type()] = seen.get(m.get_type(), 0) + 1
            stamps.append(m._timestamp)
    finally:
        mlog.close()
    assert seen.get("BAD_DATA", 0) == 0
    assert seen["HEARTBEAT"] > 2 and seen["LOCAL_POSITION_NED"] > 100
    assert seen["SET_ATTITUDE_TARGET"] >= len(track)
    assert all(b >= a for a, b in itertools.pairwise(stamps))
    cfg = json.loads((tmp_path / "config.json").read_text())
    assert cfg["trajectory"] == "hover" and cfg["rate_hz"] == 50.0


@pytest.mark.slow
@pytest.mark.timeout(900)
async def test_helix_paper_scenario_matches_the_in_process_reproduction(tmp_path):
    """Post-change RMSE within 1.5x of the reproduction; misses <= 1 %; learner ran."""
    from pmpc_offboard.experiment.reproduce import ExperimentConfig, run_experiment

    cfg = FlightConfig(duration_s=40.0, scenario="paper", seed=0, sim_time_mode="lockstep")
    res = await fly(cfg, vehicle_uri=None, out_dir=tmp_path / "fly")
    assert res.ok, res.reason
    s = res.summary
    ref = run_experiment(
        ExperimentConfig(controllers=("pmpc",), duration_s=40.0, seed=0), tmp_path / "repro"
    )
    repro_pc = ref["controllers"]["pmpc"]["rmse_m"]["post_change"]
    fly_pc = s["rmse_m"]["post_change"]
    assert fly_pc is not None and repro_pc is not None
    assert fly_pc <= 1.5 * repro_pc, (fly_pc, repro_pc)
    assert s["deadline_miss_fraction"] <= 0.01, s["deadline_miss_fraction"]
    assert s["learner_updates"] > 0 and len(s["model_versions"]) > 1
