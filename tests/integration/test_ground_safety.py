"""Ground safety end to end: the built-in simulator in lockstep, a push that drives it down.

A 2 N downward push (three times the 70 g vehicle's weight, more than its thrust can hold)
acts while the daemon tracks a hover 1 m up: the MPC's altitude floor and the safety filter
cannot keep it up, the ground watch reports the breach of the floor (or, when the vehicle falls
through the 0.2-0.1 m band between two ticks, the ground contact that follows it), and the
daemon lands and reports a safety stop (exit status 4) with no ground sample in the experience
pool. Which of the two comes first depends on where the ticks fall on a 3-5 m/s fall, and that
depends on when the learner thread's fits land (wall clock): both are the same safety stop.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from pmpc_offboard.checkpoint import load_checkpoint
from pmpc_offboard.commands.exit_codes import exit_code_of_outcome
from pmpc_offboard.service.flight_outcome import Outcome
from pmpc_offboard.service.runner import SimHooks, fly
from sim_bridge.core.airframe import Airframe, TrueParams
from sim_bridge.core.scenario import Scenario
from sim_bridge.core.scenario_events import Impulse
from tests.integration.test_daemon_flight import hover_config

pytestmark = pytest.mark.integration


@pytest.mark.timeout(180)
async def test_a_push_into_the_ground_is_a_safety_stop_that_lands(tmp_path):
    # GIVEN a hover 1 m up, tracking from t = 8 s, and a 2 N push down from 1.5 s into it
    push = Impulse(t_s=1.5, duration_s=3.0, force_ned_n=(0.0, 0.0, 2.0))
    scenario = Scenario("push_down", [push], nominal=TrueParams.nominal(Airframe()))
    cfg = hover_config(duration_s=10.0, track_start_s=8.0)
    res = await fly(cfg, vehicle_uri=None, out_dir=tmp_path,
                    sim_hooks=SimHooks(scenario=scenario))
    # THEN the flight ends as a safety stop: the first ground event is reported and it landed
    assert res.outcome is Outcome.SAFETY_STOP, res.reason
    assert exit_code_of_outcome(res.outcome) == 4
    summary = json.loads((tmp_path / "summary.json").read_text())
    safety = summary["safety"]
    assert summary["outcome"] == "safety_stop" and safety["safety_stop"] is True
    (event,) = safety["events"]
    assert event["kind"] in ("altitude_floor_breach", "ground_contact")
    assert event["kind"] in res.reason
    assert event["height_m"] < 0.3 - 0.1
    assert 9.5 <= event["t_s"] <= 12.5  # during the push (vehicle time; tracking from 8 s)
    assert safety["ticks_below_floor"] >= 1
    assert safety["min_height_m"] < 0.2
    phases = [p for _, p in summary["phases"]]
    assert phases[-3:] == ["safety_stop", "land", "disarm"]
    modes = [m for _, m in summary["mode_changes"]]
    assert modes[-1] == "AUTO_LAND" or "AUTO_LAND" in modes
    # AND the safety filter had kept climbing setpoints near the floor before the stop
    assert summary["safety_limited"].get("ALTITUDE_FLOOR", 0) >= 1
    # AND no transition below the ground guard's 0.1 m ever entered the experience pool
    _, snap = load_checkpoint(tmp_path / "model.ckpt")
    assert len(snap) > 0
    assert float(np.min(-np.concatenate([snap.s[:, 2], snap.s_next[:, 2]]))) >= 0.1
