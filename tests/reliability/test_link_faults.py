"""Link faults: the daemon flies the built-in simulator through an impaired UDP link.

Each flight is a real ``fly()`` (take-off, 3 s hover track, landing) in real time through
:class:`ImpairedRelay`; the simulator's offboard-loss action is LAND. The table of all
impairments with their RMSE against the clean run is ``tools/soak.py --link-faults``.

A real-time flight needs the CPU for its control rate. These fly at 25 Hz: the link faults
act in vehicle time, so the rate does not change what they test, and a 40 ms period leaves a
step room on a loaded machine. When the machine cannot give the daemon even that, the daemon
lands (its control-loop overrun abort: on a real vehicle, flying on with lost ticks is worse);
such a flight checks that landing and is inconclusive about the link, reported as a skip. The
same faults are checked deterministically, on a virtual clock, in
tests/service/test_link_fault_logic.py.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from pmpc_offboard.reliability.daemon_faults import LinkFaultCase, run_link_fault
from pmpc_offboard.reliability.relay import LinkImpairment
from tests.realtime import OVERRUN, skip_if_overrun

pytestmark = [pytest.mark.integration, pytest.mark.timeout(180)]

DURATION_S = 3.0
RATE_HZ = 25.0


def _kept_its_control_rate(o, out_dir: Path) -> None:
    """Skip the link checks of a flight the daemon ended for a control-loop overrun.

    That outcome says this machine could not give the daemon the CPU for its control rate
    (module docstring). What must hold then is checked: the daemon handed the vehicle to
    PX4's landing cleanly (one arm, one OFFBOARD entry, no failsafe, landed and disarmed).
    """
    if not (o.outcome == "aborted" and OVERRUN in o.reason):
        return
    assert o.failsafe is None and o.offboard_entries == 1 and o.arm_events == 1, o
    assert "AUTO.LAND" in o.modes and o.landed_disarmed, o
    step_ms = json.loads((out_dir / "summary.json").read_text())["step_time_ms"]
    skip_if_overrun(o.reason, f"step p50 {step_ms['p50']:.0f} ms, p99 {step_ms['p99']:.0f} ms, "
                              f"period {1e3 / RATE_HZ:.0f} ms")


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
                                           duration_s=DURATION_S, rate_hz=RATE_HZ), tmp_path)
    _kept_its_control_rate(o, tmp_path)
    # a real-time flight with a third of the frames gone varies with the machine's timing:
    # bounded, not flown away
    _flew_through(o, max_error_m=1.0)
    assert o.rmse_m < 0.3, o
    assert o.relay["up_lost"] > 0 and o.relay["down_lost"] > 0


async def test_short_outage_is_held_without_failsafe(tmp_path):
    # GIVEN a 0.3 s outage both ways mid-track (< COM_OF_LOSS_T = 1 s)
    o = await run_link_fault(LinkFaultCase("outage_0.3s", outage_s=0.3, duration_s=DURATION_S,
                                           rate_hz=RATE_HZ), tmp_path)
    _kept_its_control_rate(o, tmp_path)
    # THEN the daemon held (stale-hold ticks) and the flight completed in OFFBOARD
    _flew_through(o)
    assert o.stale_hold_ticks > 0


async def test_2s_outage_hands_over_to_the_px4_failsafe(tmp_path):
    o = await run_link_fault(LinkFaultCase("outage_2s", outage_s=2.0, duration_s=DURATION_S,
                                           rate_hz=RATE_HZ), tmp_path)
    _kept_its_control_rate(o, tmp_path)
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
