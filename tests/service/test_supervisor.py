"""Supervisor + control loop against an in-process fake vehicle (4x real time, virtual clock)."""

from __future__ import annotations

import asyncio
import dataclasses
import math

import numpy as np
import pytest

from pmpc_offboard.algorithm.layout import Interface
from pmpc_offboard.service.control_loop import ControlLoop
from pmpc_offboard.service.flight_config import FlightConfig
from pmpc_offboard.service.flight_outcome import Outcome, Phase
from pmpc_offboard.service.plan import FlightPlan
from pmpc_offboard.service.state_assembly import StateAssembler
from pmpc_offboard.service.supervisor import Supervisor
from pmpc_offboard.service.vehicle_status import VehicleStatus
from tests.service.fakes import FakeController, FakeVehicle
from tests.virtual_time import spend, virtual_time
from tests.waiting import until

SPEED = 4.0


class LineTrajectory:
    """Hover at (1, 0, -1.2) moving east at 0.2 m/s (a Reference-like fake)."""

    def sample(self, t_s):
        class S:
            pos_ned_m = np.array([1.0, 0.2 * t_s, -1.2])
            vel_ned_m_s = np.array([0.0, 0.2, 0.0])
            acc_ned_m_s2 = np.zeros(3)
            yaw_rad = 0.0
            yaw_rate_rad_s = 0.0

        return S()

    def target_states(self, t_s):
        t = np.atleast_1d(np.asarray(t_s, float))
        out = np.zeros((t.size, 12))
        out[:, 0] = 1.0
        out[:, 1] = 0.2 * t
        out[:, 2] = -1.2
        out[:, 4] = 0.2
        return out


def build(is_simulator=True, step_in_thread=False, **over):
    cfg = FlightConfig(duration_s=over.pop("duration_s", 3.0), phase_timeout_s=10.0, **over)
    assembler = StateAssembler()
    status = VehicleStatus()
    vehicle = FakeVehicle(assembler, status, speed=SPEED)
    # the flight's limits without the altitude floor (these flights start on the ground)
    limits = dataclasses.replace(cfg.safety, altitude_floor_m=None)
    plan = FlightPlan(LineTrajectory(), limits)
    ctrl = FakeController(plan)
    loop = ControlLoop(
        controller=ctrl,
        assembler=assembler,
        plan=plan,
        sink=vehicle,
        limits=limits,
        interface=Interface.ATTITUDE,
        period_s=cfg.period_s,
        hover_thrust_fn=lambda x: 0.4,
        step_in_thread=step_in_thread,
        stale_hold_periods=cfg.stale_hold_periods,
        stale_limit_s=cfg.stale_limit_s,
        time_scale=SPEED,
        clock=asyncio.get_running_loop().time,
    )
    vehicle.notify = loop.notify
    sup = Supervisor(
        config=cfg,
        vehicle=vehicle,
        status=status,
        assembler=assembler,
        loop=loop,
        plan=plan,
        is_simulator=is_simulator,
        time_scale=SPEED,
    )
    return sup, loop, vehicle


async def fly(sup, loop, vehicle, during=None):
    stop = asyncio.Event()
    async with asyncio.TaskGroup() as tg:
        tv = tg.create_task(vehicle.run(stop))
        tl = tg.create_task(loop.run())
        extra = tg.create_task(during()) if during is not None else None
        report = await sup.run()
        # Let the fake run a little so late setpoints (a bug) would show.
        await asyncio.sleep(0.3 / SPEED)
        stop.set()
        tl.cancel()
        if extra is not None:
            extra.cancel()
        await tv
    return report


@pytest.mark.timeout(60)
@virtual_time
async def test_full_flight_sequence_completes_and_lands():
    # GIVEN a fake PX4 vehicle WHEN the supervisor flies a 3 s track
    sup, loop, vehicle = build()
    report = await fly(sup, loop, vehicle)
    # THEN the sequence is complete, in order, and ends landed and disarmed
    assert report.outcome is Outcome.COMPLETED
    phases = [p for _, p in report.phases]
    assert phases == [
        "wait_telemetry", "prestream", "arm", "takeoff", "offboard", "approach", "track",
        "land", "disarm", "done",
    ]
    assert vehicle.commands[:3] == ["arm", "takeoff", "offboard"]
    assert vehicle.commands.count("offboard") == 1
    assert "land" in vehicle.commands
    assert not vehicle.armed and vehicle.landed_state == 1
    # setpoints were streamed > 1 s before OFFBOARD was asked for (PX4 rule)
    offboard = [s for s in vehicle.sent if s.mode == "OFFBOARD"]
    assert len(offboard) > 3.0 * 50 * 0.8
    # the track lasted the configured duration of vehicle time
    assert report.track_end_s - report.track_start_s == pytest.approx(3.0, abs=0.1)
    # nothing was sent after the land command
    land_idx = [s for s in vehicle.sent if s.mode in ("AUTO_LAND",)]
    assert len(land_idx) <= 1
    assert loop.stats.track_ticks > 100
    assert loop.stats.model_versions  # versions seen


@pytest.mark.timeout(60)
@virtual_time
async def test_operator_takeover_stops_setpoints_and_never_reenters():
    # GIVEN a flight WHEN a ground station switches the vehicle to AUTO_LOITER mid-track
    sup, loop, vehicle = build(duration_s=6.0)
    switched = {}

    async def gcs():
        await until(lambda: sup.phase is Phase.TRACK)
        await asyncio.sleep(0.5 / SPEED)
        switched["t"] = vehicle.t_s
        vehicle.gcs_set_mode("AUTO_LOITER")
        # the operator later lands and disarms the vehicle
        await asyncio.sleep(1.0 / SPEED)
        await vehicle.land()

    report = await fly(sup, loop, vehicle, during=gcs)
    # THEN no setpoint is sent after the mode change and offboard is never asked again
    assert report.outcome is Outcome.TAKEN_OVER
    after = [s for s in vehicle.sent if s.t_vehicle_s > switched["t"] + 0.02]
    assert after == []
    assert vehicle.commands.count("offboard") == 1
    assert "land" in vehicle.commands  # the operator's
    assert loop.off_reason == "mode_exit"


@pytest.mark.timeout(60)
@virtual_time
async def test_short_telemetry_cut_holds_then_resumes():
    # GIVEN a flight WHEN telemetry stops for 0.5 s during the track
    sup, loop, vehicle = build(duration_s=5.0)

    async def cut():
        await until(lambda: sup.phase is Phase.TRACK)
        t = vehicle.t_s + 0.5
        vehicle.telemetry_cut = (t, t + 0.5)

    report = await fly(sup, loop, vehicle, during=cut)
    # THEN hold setpoints bridge the gap (PX4 stays in OFFBOARD) and the track completes
    assert report.outcome is Outcome.COMPLETED
    assert loop.stats.stale_events >= 1
    assert loop.stats.stale_hold_ticks >= 5
    assert vehicle.failsafe is None
    t0 = vehicle.telemetry_cut[1]
    resumed = [s for s in vehicle.sent if s.t_vehicle_s > t0 + 0.1 and s.mode == "OFFBOARD"]
    assert len(resumed) > 50


@pytest.mark.timeout(60)
@virtual_time
async def test_long_telemetry_cut_lets_px4_failsafe_act():
    # GIVEN a flight WHEN telemetry stops for 3 s
    sup, loop, vehicle = build(duration_s=8.0)

    async def cut():
        await until(lambda: sup.phase is Phase.TRACK)
        t = vehicle.t_s + 0.3
        vehicle.telemetry_cut = (t, t + 3.0)
        await until(lambda: vehicle.mode != "OFFBOARD")
        await asyncio.sleep(2.5 / SPEED)
        await vehicle.land()  # PX4's hold, then the operator lands

    report = await fly(sup, loop, vehicle, during=cut)
    # THEN the daemon stopped commanding, the vehicle's own failsafe acted, and it was reported
    assert vehicle.failsafe == "offboard_loss"
    assert report.outcome is Outcome.FAILSAFE
    assert report.stale_limit_hit
    assert loop.off_reason == "stale_limit"
    assert vehicle.commands.count("offboard") == 1
    cut_end = vehicle.telemetry_cut[1]
    assert not [s for s in vehicle.sent if s.t_vehicle_s >= cut_end]


@pytest.mark.timeout(60)
@virtual_time
async def test_stop_request_mid_track_lands_and_disarms():
    sup, loop, vehicle = build(duration_s=20.0)

    async def interrupt():
        await until(lambda: sup.phase is Phase.TRACK)
        await asyncio.sleep(0.5 / SPEED)
        sup.request_stop()

    report = await fly(sup, loop, vehicle, during=interrupt)
    assert report.outcome is Outcome.INTERRUPTED
    assert "land" in vehicle.commands
    assert not vehicle.armed and vehicle.landed_state == 1
    assert [p for _, p in report.phases][-1] == "done"


@pytest.mark.timeout(30)
@virtual_time
async def test_real_vehicle_needs_confirmation_to_arm():
    sup, loop, vehicle = build(is_simulator=False)
    report = await fly(sup, loop, vehicle)
    assert report.outcome is Outcome.ABORTED
    assert "confirm_real_vehicle" in report.reason
    assert "arm" not in vehicle.commands
    assert vehicle.sent == []


@pytest.mark.timeout(60)
@virtual_time
async def test_step_exception_falls_back_to_hover_and_flight_goes_on():
    sup, loop, vehicle = build(duration_s=2.0)
    # GIVEN a controller whose step always raises
    loop.controller.fail_at = -math.inf
    report = await fly(sup, loop, vehicle)
    # THEN every track tick fell back to a finite hover setpoint and the flight still completed
    assert report.outcome is Outcome.COMPLETED
    assert loop.stats.step_errors == loop.stats.track_ticks > 50
    assert loop.stats.fallbacks == loop.stats.step_errors
    offboard = [s for s in vehicle.sent if s.mode == "OFFBOARD"]
    assert all(abs(s.u[0] - 0.4) < 1e-12 and s.u[1] == 0.0 and s.u[2] == 0.0 for s in offboard)


@pytest.mark.timeout(60)
@virtual_time
async def test_overrun_lands_instead_of_flying_on_held_inputs():
    # GIVEN a step that takes 4 control periods (in its worker thread)
    sup, loop, vehicle = build(duration_s=20.0, step_in_thread=True)

    class Slow(FakeController):
        def step(self, x, t_s, u_applied=None, **_):
            spend(4 * 0.02 / SPEED)
            return super().step(x, t_s)

    loop.controller = Slow(loop.plan)
    report = await fly(sup, loop, vehicle)
    # THEN the supervisor aborts the track and lets PX4 land the vehicle
    assert report.outcome is Outcome.ABORTED and "overrun" in report.reason
    assert "land" in vehicle.commands and not vehicle.armed
    # every tick over budget flew on the previous (held) setpoint: counted as overruns
    assert loop.stats.skipped_boundaries + loop.stats.step_overruns > 25


# -- the resume path (a daemon restarted mid-flight) ------------------------

HOLD_NED_M = (0.9, 0.1, -1.2)


def airborne(vehicle, mode="AUTO_LOITER", landed_state=2, vel=(0.0, 0.0, 0.0)):
    """Put the fake vehicle where a dead daemon left it: armed, in the air, in ``mode``."""
    vehicle.armed = True
    vehicle.mode = mode
    vehicle.landed_state = landed_state
    vehicle.pos = np.array(HOLD_NED_M)
    vehicle.vel = np.array(vel, dtype=float)


@pytest.mark.timeout(60)
@virtual_time
async def test_resume_takes_back_a_holding_vehicle_without_arming():
    # GIVEN a vehicle armed and holding (AUTO_LOITER) in the air, and a daemon with the flag
    sup, loop, vehicle = build(resume_airborne=True)
    airborne(vehicle)
    positions = []

    async def watch():
        while True:
            positions.append((str(sup.phase), vehicle.mode, vehicle.pos.copy()))
            await asyncio.sleep(0.01 / SPEED)

    # WHEN it flies
    report = await fly(sup, loop, vehicle, during=watch)
    # THEN it resumed: no ARM, no take-off, one OFFBOARD switch, the track, a landing
    assert report.outcome is Outcome.COMPLETED and report.resumed, report.reason
    phases = [p for _, p in report.phases]
    assert phases == ["wait_telemetry", "resume", "prestream", "offboard", "hold", "approach",
                      "track", "land", "disarm", "done"]
    assert "arm" not in vehicle.commands and "takeoff" not in vehicle.commands
    assert vehicle.commands.count("offboard") == 1 and "land" in vehicle.commands
    assert not vehicle.armed and vehicle.landed_state == 1
    # setpoints were streamed > 1 s (vehicle time) before the switch, as level hover setpoints
    pre = [s for s in vehicle.sent if s.mode == "AUTO_LOITER"]
    assert pre and pre[-1].t_vehicle_s - pre[0].t_vehicle_s > 1.0
    assert all(s.u[0] == pytest.approx(0.4) and s.u[1] == 0.0 and s.u[2] == 0.0 for s in pre)
    # the vehicle held where it was when it was taken (no jump at the switch)
    held = [p for ph, m, p in positions if m == "OFFBOARD" and ph in ("offboard", "hold")]
    assert held
    dev = max(float(np.linalg.norm(p - np.array(HOLD_NED_M))) for p in held)
    assert dev < 0.05
    assert report.track_end_s - report.track_start_s == pytest.approx(3.0, abs=0.1)


@pytest.mark.timeout(30)
@pytest.mark.parametrize("mode, landed_state, vel, why", [
    ("AUTO_LAND", 2, (0.0, 0.0, 0.0), "AUTO_LAND"),
    ("AUTO_RTL", 2, (0.0, 0.0, 0.0), "AUTO_RTL"),
    ("AUTO_LOITER", 4, (0.0, 0.0, 0.0), "landing"),
    ("AUTO_LOITER", 2, (0.0, 0.0, 0.6), "descending"),
    ("POSCTL", 2, (0.0, 0.0, 0.0), "pilot"),
    ("ALTCTL", 2, (0.0, 0.0, 0.0), "pilot"),
    ("AUTO_MISSION", 2, (0.0, 0.0, 0.0), "not a hold"),
    ("AUTO_LOITER", 1, (0.0, 0.0, 0.0), "on the ground"),
])
@virtual_time
async def test_resume_refuses_a_vehicle_px4_lands_returns_or_a_pilot_flies(
    mode, landed_state, vel, why
):
    # GIVEN an armed vehicle in a mode (or state) the daemon must not take
    sup, loop, vehicle = build(resume_airborne=True)
    airborne(vehicle, mode, landed_state, vel)
    # freeze the fake's physics for modes it does not simulate (AUTO_LAND would land it)
    vehicle._physics = lambda dt: None
    # WHEN the daemon starts with --resume-airborne
    report = await fly(sup, loop, vehicle)
    # THEN it refuses with a clear reason, sends no command and no setpoint
    assert report.outcome is Outcome.ABORTED and not report.resumed
    assert report.reason.startswith("resume refused") and why in report.reason
    assert vehicle.commands == [] and vehicle.sent == []
    assert vehicle.armed and vehicle.mode == mode


@pytest.mark.timeout(30)
@virtual_time
async def test_without_the_flag_an_airborne_vehicle_is_still_refused():
    sup, loop, vehicle = build()
    airborne(vehicle)
    report = await fly(sup, loop, vehicle)
    assert report.outcome is Outcome.ABORTED and "already armed" in report.reason
    assert vehicle.commands == [] and vehicle.sent == [] and not report.resumed
    assert [p for _, p in report.phases] == ["wait_telemetry", "aborted"]


@pytest.mark.timeout(60)
@virtual_time
async def test_resume_waits_for_px4_to_leave_offboard_after_the_old_daemon_died():
    # GIVEN a vehicle still in OFFBOARD: the dead daemon's last setpoint was just now
    sup, loop, vehicle = build(resume_airborne=True, duration_s=1.0)
    airborne(vehicle, "OFFBOARD")
    vehicle._u = np.array([0.4, 0.0, 0.0, 0.0])
    vehicle.last_setpoint_t = 0.0
    # WHEN the daemon starts: PX4's offboard-loss failsafe takes it to AUTO_LOITER after 1 s
    report = await fly(sup, loop, vehicle)
    # THEN the daemon sent nothing until then, and resumed from the hold
    assert vehicle.failsafe == "offboard_loss"
    assert report.outcome is Outcome.COMPLETED and report.resumed, report.reason
    assert "arm" not in vehicle.commands and vehicle.commands.count("offboard") == 1
    assert vehicle.sent[0].t_vehicle_s > 1.0 and vehicle.sent[0].mode == "AUTO_LOITER"


@pytest.mark.timeout(30)
@virtual_time
async def test_resume_refuses_while_another_controller_streams_in_offboard():
    sup, loop, vehicle = build(resume_airborne=True)
    airborne(vehicle, "OFFBOARD")
    vehicle._u = np.array([0.4, 0.0, 0.0, 0.0])

    async def other_controller():
        while True:
            vehicle.last_setpoint_t = vehicle.t_s
            await asyncio.sleep(0.02 / SPEED)

    report = await fly(sup, loop, vehicle, during=other_controller)
    assert report.outcome is Outcome.ABORTED and "another controller" in report.reason
    assert vehicle.commands == [] and vehicle.sent == []
    assert vehicle.mode == "OFFBOARD"


@pytest.mark.timeout(30)
@virtual_time
async def test_resume_checks_again_before_the_switch_and_leaves_an_rtl_alone():
    # GIVEN a resuming daemon WHEN PX4 starts a return (RTL) during the pre-stream
    sup, loop, vehicle = build(resume_airborne=True)
    airborne(vehicle)

    async def rtl():
        await until(lambda: sup.phase is Phase.PRESTREAM)
        await asyncio.sleep(0.5 / SPEED)
        vehicle.gcs_set_mode("AUTO_RTL")

    report = await fly(sup, loop, vehicle, during=rtl)
    # THEN it refuses at once: no command, no landing, setpoints stop, the RTL goes on
    assert report.outcome is Outcome.ABORTED and "AUTO_RTL" in report.reason, report.reason
    assert "pre-stream" in report.reason and not report.resumed
    assert vehicle.commands == [] and vehicle.mode == "AUTO_RTL"
    t_switch = next(t for t, m in sup.status.mode_changes if m == "AUTO_RTL")
    assert not [s for s in vehicle.sent if s.t_vehicle_s > t_switch + 0.1]


@pytest.mark.timeout(30)
@virtual_time
async def test_stop_before_the_vehicle_was_taken_back_leaves_it_in_hold():
    # GIVEN a resuming daemon WHEN a stop request comes during the pre-stream
    sup, loop, vehicle = build(resume_airborne=True)
    airborne(vehicle)

    async def interrupt():
        await until(lambda: sup.phase is Phase.PRESTREAM)
        sup.request_stop()

    report = await fly(sup, loop, vehicle, during=interrupt)
    # THEN nothing is commanded: PX4 keeps holding the vehicle it never left
    assert report.outcome is Outcome.INTERRUPTED and "left in AUTO_LOITER" in report.reason
    assert vehicle.commands == [] and vehicle.armed and vehicle.mode == "AUTO_LOITER"


@pytest.mark.timeout(60)
@virtual_time
async def test_with_the_flag_a_vehicle_on_the_ground_flies_a_normal_flight():
    sup, loop, vehicle = build(resume_airborne=True, duration_s=1.0)
    report = await fly(sup, loop, vehicle)
    assert report.outcome is Outcome.COMPLETED and not report.resumed
    assert vehicle.commands[:3] == ["arm", "takeoff", "offboard"]


def test_resume_airborne_config_and_flag():
    from pmpc_offboard.commands.fly import build_service_parser as build_arg_parser
    from pmpc_offboard.commands.fly import config_from_args
    from pmpc_offboard.errors import ConfigError

    assert FlightConfig().resume_airborne is False
    assert FlightConfig.from_dict({"resume_airborne": True}).resume_airborne is True
    with pytest.raises(ConfigError, match="resume_airborne"):
        FlightConfig(resume_airborne="yes")  # type: ignore[arg-type]
    args = build_arg_parser().parse_args(["--resume-airborne"])
    assert config_from_args(args).resume_airborne is True
    assert config_from_args(build_arg_parser().parse_args([])).resume_airborne is False
