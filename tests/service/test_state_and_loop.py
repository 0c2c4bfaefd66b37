"""State assembly, vehicle-time ticks (lockstep style), the recorder and FlightConfig.

The control-loop tests run on a virtual clock (tests/virtual_time.py): a slow step declares its
compute time, so what a step overlaps is the same on an idle and on a busy machine.
"""

from __future__ import annotations

import asyncio
import csv
import math

import numpy as np
import pytest

from pmpc_offboard.algorithm.layout import Interface
from pmpc_offboard.errors import ConfigError
from pmpc_offboard.frames import body_rates_from_euler_rates, quat_from_euler
from pmpc_offboard.service.control_loop import ControlLoop
from pmpc_offboard.service.flight_config import FlightConfig
from pmpc_offboard.service.loop_types import LoopMode
from pmpc_offboard.service.plan import FlightPlan
from pmpc_offboard.service.recorder import COLUMNS, ControllerLog
from pmpc_offboard.service.safety import SafetyLimits
from pmpc_offboard.service.state_assembly import AttitudeSample, PositionSample, StateAssembler
from tests.service.fakes import FakeController
from tests.service.test_supervisor import LineTrajectory
from tests.virtual_time import spend, virtual_time
from tests.waiting import until


def test_assembler_builds_state_with_euler_rates_and_ages():
    a = StateAssembler()
    assert a.assemble() is None
    euler = np.array([0.1, -0.2, 0.3])
    euler_rates = np.array([0.05, -0.02, 0.1])
    rates = body_rates_from_euler_rates(euler, euler_rates)
    assert a.on_position(PositionSample(1.00, np.array([1.0, 2.0, -3.0]), np.ones(3), 5.0))
    assert a.assemble() is None
    q = quat_from_euler(*euler)
    assert a.on_attitude(AttitudeSample.from_quaternion(1.02, q, rates, 5.1))
    s = a.assemble()
    assert s is not None
    np.testing.assert_allclose(s.x[0:3], [1.0, 2.0, -3.0])
    np.testing.assert_allclose(s.x[6:9], euler, atol=1e-12)
    np.testing.assert_allclose(s.x[9:12], euler_rates, atol=1e-12)
    assert s.t_s == 1.00 and s.t_newest_s == 1.02
    assert s.pos_age_s == pytest.approx(0.02) and s.att_age_s == 0.0
    assert s.rx_s == 5.1


def test_assembler_drops_non_finite_and_out_of_order():
    a = StateAssembler()
    a.on_position(PositionSample(2.0, np.zeros(3), np.zeros(3), 0.0))
    assert not a.on_position(PositionSample(1.0, np.zeros(3), np.zeros(3), 0.0))
    assert not a.on_position(PositionSample(3.0, np.array([math.nan, 0, 0]), np.zeros(3), 0.0))
    assert not a.on_attitude(AttitudeSample(3.0, np.zeros(3), np.array([0, math.inf, 0]), 0.0))
    assert a.dropped == {"out_of_order": 1, "non_finite": 2}
    assert a.position.t_s == 2.0


class LockstepSim:
    """Advances one period per setpoint, then publishes telemetry (like the sim's lockstep)."""

    def __init__(self, assembler, dt=0.02, steps_per_setpoint=1):
        self.a = assembler
        self.dt = dt
        self.t = 0.0
        self.n = steps_per_setpoint
        self.sent = []
        self.loop = None

    def publish(self):
        rx = asyncio.get_running_loop().time()
        self.a.on_position(PositionSample(self.t, np.array([0, 0, -1.0]), np.zeros(3), rx))
        self.a.on_attitude(AttitudeSample(self.t, np.zeros(3), np.zeros(3), rx))
        self.loop.notify()

    def send_setpoint(self, u, interface, t_vehicle_s):
        self.sent.append((t_vehicle_s, np.array(u)))
        self.t = round(self.t + self.dt * self.n, 9)
        asyncio.get_running_loop().call_soon(self.publish)


def _loop(assembler, sink, ctrl, rate_hz=50.0, recorder=None, step_in_thread=False):
    limits = SafetyLimits(altitude_floor_m=None)
    plan = FlightPlan(LineTrajectory(), limits)
    plan.hold([0, 0, -1.0], 0.0)
    return ControlLoop(
        controller=ctrl,
        assembler=assembler,
        plan=plan,
        sink=sink,
        limits=limits,
        interface=Interface.ATTITUDE,
        period_s=1.0 / rate_hz,
        hover_thrust_fn=lambda x: 0.4,
        recorder=recorder,
        step_in_thread=step_in_thread,
        time_scale=1.0,
        stale_limit_s=5.0,
        clock=asyncio.get_running_loop().time,
    )


@pytest.mark.parametrize("rate_hz,steps", [(50.0, 1), (100.0, 1), (50.0, 2), (50.0, 3)])
@pytest.mark.timeout(30)
@virtual_time
async def test_loop_ticks_once_per_period_of_vehicle_time_in_lockstep(rate_hz, steps):
    # GIVEN a lockstep simulator (time advances only when a setpoint arrives)
    a = StateAssembler()
    sim = LockstepSim(a, dt=1.0 / rate_hz, steps_per_setpoint=steps)
    ctrl = FakeController()
    loop = _loop(a, sim, ctrl, rate_hz=rate_hz, step_in_thread=True)
    sim.loop = loop
    loop.set_mode(LoopMode.TRACK)
    task = asyncio.create_task(loop.run())
    sim.publish()
    # WHEN it runs for 2 s of vehicle time
    await until(lambda: sim.t >= 2.0, what="2 s of vehicle time")
    task.cancel()
    with pytest.raises(asyncio.CancelledError):
        await task
    # THEN exactly one tick per telemetry sample at each period boundary, no stale holds
    times = [t for t, _ in sim.sent]
    assert np.allclose(np.diff(times), steps / rate_hz)
    assert loop.stats.stale_hold_ticks == 0
    assert loop.stats.track_ticks == len(times)
    assert ctrl.calls - len(times) in (0, 1)  # one step may be running at the cancel
    # skipped boundaries are counted when the vehicle advances two periods per setpoint
    n = len(times)
    assert loop.stats.skipped_boundaries in ((n - 1) * (steps - 1), n * (steps - 1))
    # boundaries lost while the step was quick are not an overrun (the vehicle skipped them, as
    # packet loss does); only those lost while a step was busy are (test_supervisor)
    assert not loop.overrun_event.is_set()


class AheadLockstepSim(LockstepSim):
    """A LockstepSim that, once, also free-runs one period while a step is running.

    That is what the built-in simulator does when lockstep begins while a free-running sample
    is still unanswered: from then on one sample too many is in flight. ``answered_newest``
    records, per setpoint, whether it answered the newest sample published.
    """

    def __init__(self, assembler, glitch_at: int) -> None:
        super().__init__(assembler)
        self.glitch_at = glitch_at
        self.answered_newest: list[bool] = []

    def send_setpoint(self, u, interface, t_vehicle_s):
        self.answered_newest.append(abs(t_vehicle_s - self.t) < 1e-9)
        super().send_setpoint(u, interface, t_vehicle_s)
        if len(self.sent) == self.glitch_at:
            asyncio.get_running_loop().call_later(0.002, self._free_run)

    def _free_run(self):
        self.t = round(self.t + self.dt, 9)
        self.publish()


@pytest.mark.parametrize("lockstep", [True, False])
@pytest.mark.timeout(30)
@virtual_time
async def test_lockstep_loop_leaves_a_sample_unanswered_when_the_simulator_is_a_step_ahead(
    lockstep,
):
    # GIVEN a lockstep simulator that once publishes a sample of its own during a 10 ms step
    a = StateAssembler()
    sim = AheadLockstepSim(a, glitch_at=10)

    class SlowCtrl(FakeController):
        def step(self, x, t_s, u_applied=None, **_):
            spend(0.01)
            return super().step(x, t_s)

    loop = _loop(a, sim, SlowCtrl(), step_in_thread=True)
    loop.lockstep = lockstep
    sim.loop = loop
    loop.set_mode(LoopMode.TRACK)
    task = asyncio.create_task(loop.run())
    sim.publish()
    await until(lambda: len(sim.sent) >= 40, what="40 setpoints")
    task.cancel()
    with pytest.raises(asyncio.CancelledError):
        await task
    # THEN in lockstep the loop leaves that one sample unanswered and every later setpoint
    # answers the newest sample; without it, every later setpoint answers a sample one period
    # old (the simulator stays a step ahead)
    later = sim.answered_newest[12:]
    if lockstep:
        assert loop.stats.lockstep_resyncs == 1
        assert all(later), sim.answered_newest
    else:
        assert loop.stats.lockstep_resyncs == 0
        assert not any(later), sim.answered_newest
    assert all(sim.answered_newest[:10])


@pytest.mark.timeout(30)
@virtual_time
async def test_off_mode_sends_nothing_even_if_step_running(tmp_path):
    # GIVEN a lockstep simulator and steps of 50 ms that the tick waits for (no budget: vehicle
    # time waits for the setpoint, as in the built-in simulator's lockstep)
    a = StateAssembler()
    sim = LockstepSim(a)
    log_path = tmp_path / "controller.csv"
    rec = ControllerLog(log_path)
    rec.open()

    class SlowCtrl(FakeController):
        def step(self, x, t_s, u_applied=None, **_):
            spend(0.05)
            return super().step(x, t_s)

    ctrl = SlowCtrl()
    loop = _loop(a, sim, ctrl, recorder=rec, step_in_thread=True)
    loop.step_budget_s = None
    sim.loop = loop
    try:
        loop.set_mode(LoopMode.TRACK)
        task = asyncio.create_task(loop.run())
        sim.publish()
        await until(lambda: len(sim.sent) >= 3, what="3 setpoints")
        await asyncio.sleep(0.01)
        assert ctrl.calls == len(sim.sent) + 1  # a step is running now
        n = len(sim.sent)
        # WHEN commanding stops while that step runs
        loop.stop_commanding("mode_exit")
        loop.set_mode(LoopMode.TRACK)  # latched: ignored
        await asyncio.sleep(0.15)
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task
    finally:
        rec.close()
    # THEN its result is not sent, and nothing after it
    assert len(sim.sent) == n and ctrl.calls == n + 1
    assert loop.mode is LoopMode.OFF and loop.off_reason == "mode_exit"
    assert loop.stats.not_sent_ticks == 1
    # AND the log has every sent tick, then that step's tick marked not sent (u_sent NaN)
    with log_path.open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == n + 1 and tuple(rows[0].keys()) == COLUMNS
    assert [r["kind"] for r in rows] == ["track"] * n + ["not_sent"]
    assert float(rows[-2]["u_sent_0"]) == pytest.approx(0.4, abs=0.1)
    assert math.isnan(float(rows[-1]["u_sent_0"]))
    assert float(rows[0]["latency_ms"]) == pytest.approx(50.0)  # the step's 50 ms


def test_flight_config_from_dict_and_validation():
    cfg = FlightConfig.from_dict(
        {"rate_hz": 100, "interface": "rates", "trajectory": "helix", "duration_s": 20,
         "safety": {"geofence_min_ned_m": [-5, -5, -8]}, "pmpc": {"pool_capacity": 300}}
    )
    assert cfg.rate_hz == 100.0 and cfg.interface is Interface.RATES
    assert cfg.period_s == 0.01 and cfg.pmpc == {"pool_capacity": 300}
    # the [fly.safety] table is the SafetyLimits the filter applies; unset limits keep their
    # defaults (the 0.3 m altitude floor among them)
    assert cfg.safety == SafetyLimits(geofence_min_ned_m=(-5.0, -5.0, -8.0))
    assert cfg.safety.altitude_floor_m == 0.3
    for bad, field in [
        ({"rate_hz": 0}, "rate_hz"),
        ({"interface": "torque"}, "interface"),
        ({"interface": "banana"}, "interface"),
        ({"safety": {"tilt_max_rad": math.nan}}, "safety: tilt_max_rad"),
        ({"safety": {"thrust_min_norm": 0.9, "thrust_max_norm": 0.5}}, "safety: thrust"),
        ({"safety": {"geofence_min_ned_m": [0, 0, 0], "geofence_max_ned_m": [0, 1, 1]}},
         "safety: geofence"),
        ({"safety": {"altitude_floor_m": 0.9}}, "safety.altitude_floor_m .* below 0.8"),
        ({"safety": {"nonsense": 1}}, "safety.nonsense"),
        # a limit at the top of the [fly] table names the key it belongs under
        ({"tilt_max_rad": 0.4}, r"\[fly.safety\] table: tilt_max_rad -> safety.tilt_max_rad"),
        ({"geofence_brake_m_s2": 3.0}, "geofence_brake_m_s2 -> safety.brake_m_s2"),
        ({"altitude_floor_m": 0.5}, "altitude_floor_m -> safety.altitude_floor_m"),
        ({"prestream_s": 0.5}, "prestream_s"),
        ({"track_start_s": -1.0}, "track_start_s"),
        ({"nonsense": 1}, "nonsense"),
        ({"takeoff_alt_m": 20.0}, "takeoff_alt_m"),
    ]:
        with pytest.raises(ConfigError, match=field):
            FlightConfig.from_dict(bad)


class ClosingSim(LockstepSim):
    """A LockstepSim that closes the loop's tracking window at its 25th setpoint, stops at 50."""

    def send_setpoint(self, u, interface, t_vehicle_s):
        if len(self.sent) == 25:
            self.tracked_before_close = len(self.loop.track_log)
            self.loop.end_tracking()
        if len(self.sent) < 50:
            super().send_setpoint(u, interface, t_vehicle_s)


@pytest.mark.timeout(30)
@virtual_time
async def test_ticks_after_the_tracking_window_closes_are_sent_but_not_tracking_figures():
    # GIVEN a loop tracking a trajectory in lockstep
    a = StateAssembler()
    sim = ClosingSim(a)
    loop = _loop(a, sim, FakeController())
    loop.plan.track(0.0)
    sim.loop = loop
    loop.set_mode(LoopMode.TRACK)
    task = asyncio.create_task(loop.run())
    sim.publish()
    # WHEN the tracking window closes after 25 setpoints (the supervisor asked PX4 to land)
    # and the loop streams 25 more
    await until(lambda: len(sim.sent) >= 50, what="50 setpoints")
    task.cancel()
    with pytest.raises(asyncio.CancelledError):
        await task
    # THEN the tracking figures hold the ticks before the close only
    assert sim.tracked_before_close == 25
    assert len(loop.track_log) == 25  # 50 without the close
