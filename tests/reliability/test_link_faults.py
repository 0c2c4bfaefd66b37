"""Link faults: the daemon flies the built-in simulator through an impaired UDP link.

Each flight is a real ``fly()`` (take-off, 3 s hover track, landing) in real time through
:class:`ImpairedRelay`; the simulator's offboard-loss action is LAND. The table of all
impairments with their RMSE against the clean run is ``tools/soak.py --link-faults``.
"""

from __future__ import annotations

import pytest

from pmpc_offboard.reliability.daemon_faults import LinkFaultCase, run_link_fault
from pmpc_offboard.reliability.relay import LinkImpairment

pytestmark = [pytest.mark.integration, pytest.mark.timeout(180)]

DURATION_S = 3.0


def _flew_through(o, max_error_m: float = 0.5) -> None:
    assert o.outcome == "completed", o
    assert o.failsafe is None and o.offboard_entries == 1 and o.arm_events == 1, o
    assert o.max_error_m < max_error_m, o
    assert o.landed_disarmed, o


def _failsafe_handled(o) -> None:
    # PX4's failsafe took the vehicle, the daemon stopped commanding and did not fight it
    assert o.outcome == "failsafe", o
    assert o.failsafe == "offboard_loss" and o.stale_limit_hit, o
    assert o.offboard_entries == 1, o  # never re-engaged OFFBOARD after the failsafe
    assert o.arm_events == 1, o  # no second arm after the link came back
    assert "AUTO.LAND" in o.modes and o.landed_disarmed, o


async def test_30pct_packet_loss_keeps_tracking(tmp_path):
    o = await run_link_fault(LinkFaultCase("loss_30pct", LinkImpairment(loss=0.3),
                                           duration_s=DURATION_S), tmp_path)
    # measured on the idle machine: RMSE 0.02-0.06 m, worst 0.04-0.25 m (8 flights); once, in
    # the full CI run, RMSE 0.14 m and worst 0.515 m: a real-time flight with a third of the
    # frames gone varies with the machine's timing. Bounded, not flown away:
    _flew_through(o, max_error_m=1.0)
    assert o.rmse_m < 0.3, o
    assert o.relay["up_lost"] > 0 and o.relay["down_lost"] > 0


async def test_short_outage_is_held_without_failsafe(tmp_path):
    # GIVEN a 0.3 s outage both ways mid-track (< COM_OF_LOSS_T = 1 s)
    o = await run_link_fault(LinkFaultCase("outage_0.3s", outage_s=0.3, duration_s=DURATION_S),
                             tmp_path)
    # THEN the daemon held (stale-hold ticks) and the flight completed in OFFBOARD
    _flew_through(o)
    assert o.stale_hold_ticks > 0


async def test_2s_outage_hands_over_to_the_px4_failsafe(tmp_path):
    o = await run_link_fault(LinkFaultCase("outage_2s", outage_s=2.0, duration_s=DURATION_S),
                             tmp_path)
    _failsafe_handled(o)


@pytest.mark.slow
@pytest.mark.parametrize(("case", "max_error_m"), [
    (LinkFaultCase("loss_10pct", LinkImpairment(loss=0.1), duration_s=DURATION_S), 0.5),
    # measured: 50 ms each way + 0-20 ms jitter costs ~12x the clean RMSE (0.4 m vs 0.034 m,
    # worst 0.67 m): the MPC's model has no transport delay
    (LinkFaultCase("latency_50ms_jitter", LinkImpairment(latency_s=0.05, jitter_s=0.02),
                   duration_s=DURATION_S), 1.0),
    (LinkFaultCase("reorder_20pct", LinkImpairment(reorder=0.2), duration_s=DURATION_S), 0.5),
], ids=lambda c: getattr(c, "name", str(c)))
async def test_degraded_links_keep_tracking(tmp_path, case, max_error_m):
    _flew_through(await run_link_fault(case, tmp_path), max_error_m)


@pytest.mark.slow
async def test_10s_outage_lands_and_reconnects_without_a_second_arm(tmp_path):
    o = await run_link_fault(LinkFaultCase("outage_10s", outage_s=10.0, duration_s=DURATION_S),
                             tmp_path)
    _failsafe_handled(o)
