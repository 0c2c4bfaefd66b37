"""Safety events: the event log, the control loop's spans, and tracking.png."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest

from pmpc_offboard.metrics import PhaseSchedule
from pmpc_offboard.service.events import EventLog
from pmpc_offboard.service.flight_figures import tracking_figure
from pmpc_offboard.service.loop_types import LoopMode
from pmpc_offboard.service.state_assembly import StateAssembler
from tests.service.fakes import FakeController, FakeStep
from tests.service.test_state_and_loop import LockstepSim, _loop


def test_spans_merge_details_instants_stand_alone_and_the_log_is_capped():
    log = EventLog(max_events=3)
    log.span("safety_filter", True, 1.0, "THRUST", 0.5)
    log.span("safety_filter", True, 1.02, "TILT", 0.52)
    log.span("safety_filter", False, 1.04)
    log.note(2.0, "stop_commanding", "landing", 1.5)
    log.span("safety_filter", True, 3.0, "THRUST")
    log.span("stale_hold", True, 4.0)  # over the cap: counted, not stored
    ev = log.as_list()
    assert [e["kind"] for e in ev] == ["safety_filter", "stop_commanding", "safety_filter"]
    assert ev[0] == {"t_s": 1.0, "kind": "safety_filter", "detail": "THRUST,TILT",
                     "t_traj_s": 0.5, "t_end_s": 1.02, "t_traj_end_s": 0.52}
    assert ev[1]["t_end_s"] is None and log.dropped == 1


class ThrustBurst(FakeController):
    """Asks for full thrust between 0.4 s and 0.6 s of vehicle time (the filter clips it)."""

    def step(self, x, t_s, u_applied=None, **_):
        self.calls += 1
        thrust = 1.0 if 0.4 <= t_s < 0.6 else 0.4
        return FakeStep(u=np.array([thrust, 0.0, 0.0, 0.0]))


@pytest.mark.timeout(30)
async def test_the_loop_records_safety_filter_interventions_as_spans():
    a = StateAssembler()
    sim = LockstepSim(a)
    loop = _loop(a, sim, ThrustBurst(), step_in_thread=False)
    sim.loop = loop
    loop.set_mode(LoopMode.TRACK)
    task = asyncio.create_task(loop.run())
    sim.publish()
    for _ in range(5000):
        if sim.t >= 1.0:
            break
        await asyncio.sleep(0.001)
    loop.stop_commanding("done")
    task.cancel()
    with pytest.raises(asyncio.CancelledError):
        await task
    ev = loop.events.as_list()
    spans = [e for e in ev if e["kind"] == "safety_filter"]
    assert len(spans) == 1 and spans[0]["detail"] == "THRUST"
    assert spans[0]["t_s"] == pytest.approx(0.4) and spans[0]["t_end_s"] == pytest.approx(0.58)
    assert ev[-1]["kind"] == "stop_commanding" and ev[-1]["detail"] == "done"
    assert loop.stats.safety_limited["THRUST"] == 10


def test_tracking_png_shows_altitude_and_the_events(tmp_path):
    t = np.arange(0.0, 20.0, 0.02)
    ref = np.stack([np.cos(t), np.sin(t), -1.0 - 0.1 * t], axis=1)
    pos = ref.copy()
    pos[t > 12, 2] = 0.0  # on the ground after 12 s
    events = [{"t_s": 20.0, "kind": "safety_filter", "detail": "THRUST", "t_traj_s": 12.0,
               "t_end_s": 28.0, "t_traj_end_s": 20.0},
              {"t_s": 9.0, "kind": "stale_hold", "detail": "", "t_traj_s": 1.0,
               "t_end_s": None, "t_traj_end_s": None},
              {"t_s": 1.0, "kind": "before_tracking", "t_traj_s": None}]
    name = tracking_figure(tmp_path, t, pos, ref, PhaseSchedule(), events)
    assert name == "tracking.png" and (tmp_path / name).stat().st_size > 20_000
