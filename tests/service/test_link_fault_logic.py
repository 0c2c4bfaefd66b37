"""The daemon's answers to link faults, deterministic: supervisor + control loop + fake vehicle.

The link between the daemon and the fake vehicle loses telemetry, heartbeats and setpoints
(30 % each, seeded) or is cut both ways for a while; everything runs on a virtual clock
(tests/virtual_time.py), so the outcome is the same on an idle and on a busy machine. The same
cases fly the built-in simulator in real time through a UDP relay in
tests/reliability/test_link_faults.py.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from pmpc_offboard.service.flight_outcome import Outcome, Phase
from tests.service.test_supervisor import build, fly
from tests.virtual_time import virtual_time
from tests.waiting import until

pytestmark = pytest.mark.timeout(60)


def _rmse(loop) -> float:
    err = [float(np.linalg.norm(p - r)) for _, p, r in loop.track_log]
    return math.sqrt(float(np.mean(np.square(err))))


def _cut_during_track(sup, vehicle, after_s: float, length_s: float):
    async def cut():
        await until(lambda: sup.phase is Phase.TRACK)
        t = vehicle.t_s + after_s
        vehicle.link_cut = (t, t + length_s)

    return cut


@virtual_time
async def test_30pct_loss_both_ways_keeps_tracking():
    # GIVEN the clean flight for reference
    sup, loop, vehicle = build(duration_s=3.0)
    assert (await fly(sup, loop, vehicle)).outcome is Outcome.COMPLETED
    clean_rmse = _rmse(loop)
    # WHEN the same flight loses 30 % of the telemetry, heartbeats and setpoints
    sup, loop, vehicle = build(duration_s=3.0)
    vehicle.link_loss = 0.3
    report = await fly(sup, loop, vehicle)
    # THEN it completes in OFFBOARD (entered once), without a failsafe or the stale limit
    assert report.outcome is Outcome.COMPLETED, report.reason
    assert vehicle.failsafe is None and not report.stale_limit_hit
    assert vehicle.commands.count("offboard") == 1 and vehicle.commands.count("arm") == 1
    assert vehicle.setpoints_lost > 50 and vehicle.telemetry_lost > 50
    # AND it tracked as well as without the loss (each lost sample skips a tick, nothing else)
    assert report.track_end_s - report.track_start_s == pytest.approx(3.0, abs=0.1)
    assert _rmse(loop) < 1.1 * clean_rmse
    assert not vehicle.armed and vehicle.landed_state == 1


@virtual_time
async def test_short_outage_both_ways_is_held_without_failsafe():
    # GIVEN a 0.3 s outage both ways, 1 s into the track (< COM_OF_LOSS_T = 1 s)
    sup, loop, vehicle = build(duration_s=3.0)
    report = await fly(sup, loop, vehicle, during=_cut_during_track(sup, vehicle, 1.0, 0.3))
    # THEN the daemon held: after 3 silent periods one hover setpoint per period (all lost
    # on the cut link), PX4 stayed in OFFBOARD, and tracking resumed to the end
    assert report.outcome is Outcome.COMPLETED, report.reason
    assert vehicle.failsafe is None and not report.stale_limit_hit
    assert loop.stats.stale_events == 1
    assert loop.stats.stale_hold_ticks == round(0.3 / 0.02) - 3
    assert vehicle.setpoints_lost == loop.stats.stale_hold_ticks
    assert vehicle.commands.count("offboard") == 1
    cut_end = vehicle.link_cut[1]
    resumed = [s for s in vehicle.sent if s.t_vehicle_s > cut_end and s.mode == "OFFBOARD"]
    assert len(resumed) > 50


@virtual_time
async def test_long_outage_both_ways_hands_over_to_the_px4_failsafe():
    # GIVEN a 2 s outage both ways, 1 s into the track; after it an operator lands
    sup, loop, vehicle = build(duration_s=8.0)
    cut = _cut_during_track(sup, vehicle, 1.0, 2.0)

    async def outage_then_operator():
        await cut()
        await until(lambda: vehicle.link_cut is not None and vehicle.t_s > vehicle.link_cut[1])
        await vehicle.land()

    report = await fly(sup, loop, vehicle, during=outage_then_operator)
    # THEN PX4's offboard-loss failsafe took the vehicle, the daemon stopped commanding at
    # the stale limit, reported the failsafe and never re-engaged OFFBOARD
    assert vehicle.failsafe == "offboard_loss"
    assert report.outcome is Outcome.FAILSAFE, report.reason
    assert report.stale_limit_hit and loop.off_reason == "stale_limit"
    assert vehicle.commands.count("offboard") == 1 and vehicle.commands.count("arm") == 1
    # AND once the link was back, no setpoint of the daemon reached the vehicle
    assert not [s for s in vehicle.sent if s.t_vehicle_s >= vehicle.link_cut[0]]
