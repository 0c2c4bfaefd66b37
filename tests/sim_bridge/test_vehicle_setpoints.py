"""Offboard setpoints through the front end: type_mask handling, the torque interface, NED signs."""

from __future__ import annotations

import math

import pytest

from pmpc_offboard.frames import quat_from_euler
from sim_bridge.core.autopilot.setpoints import ActuatorTarget, AttitudeTarget, PositionTarget
from sim_bridge.mavlink.setpoint_intake import TORQUE_FULL_SCALE
from tests.waiting import until

from .test_vehicle_protocol import ACCEPTED, vehicle_with_client

pytestmark = [pytest.mark.integration, pytest.mark.timeout(60)]

Q10 = [float(v) for v in quat_from_euler(math.radians(10.0), 0.0, 0.0)]


@pytest.mark.parametrize(
    ("mask", "q", "accepted"),
    [
        (7, Q10, True),  # attitude + thrust (MAVSDK set_attitude)
        (0, Q10, True),  # attitude + body-rate feed-forward + thrust
        (3, Q10, True),  # attitude + yaw-rate feed-forward
        (7 | 64, Q10, True),  # attitude, keep the last thrust
        (128, [0.0, 0.0, 0.0, 0.0], True),  # rates + thrust, q ignored (MAVSDK set_attitude_rate)
        (128 | 64, [0.0, 0.0, 0.0, 0.0], True),  # rates, keep the last thrust
        (128 | 1 | 2, [0.0] * 4, True),  # yaw rate only
        (128 | 7, Q10, False),  # attitude and every rate ignored: nothing to track
        (7, [0.0, 0.0, 0.0, 0.0], False),  # attitude used but q is not a rotation
    ],
)
async def test_set_attitude_target_type_masks(mask: int, q: list[float], accepted: bool) -> None:
    async with vehicle_with_client() as (vehicle, client):
        rx = vehicle.stats.rx
        if mask & 64:
            # GIVEN a thrust of 0.55 set by an earlier setpoint (bit 64 keeps the last thrust)
            client.send(client.mav.set_attitude_target_encode(
                0, 1, 1, mask & ~64, q, 0.1, 0.2, 0.3, 0.55))
            await until(lambda: rx["SET_ATTITUDE_TARGET"] == 1, what="the first setpoint")
        n = rx["SET_ATTITUDE_TARGET"]
        client.send(client.mav.set_attitude_target_encode(0, 1, 1, mask, q, 0.1, 0.2, 0.3, 0.4))
        await until(lambda: rx["SET_ATTITUDE_TARGET"] == n + 1, what="the setpoint")
        sp = vehicle.simulation.autopilot.offboard_setpoint
        if not accepted:
            assert sp is None
            assert vehicle.stats.drops["rejected_setpoint"] == 1
            return
        assert isinstance(sp, AttitudeTarget)
        assert sp.type_mask == mask
        assert sp.thrust_norm == pytest.approx(0.55 if mask & 64 else 0.4)
        for i, rate in enumerate((0.1, 0.2, 0.3)):
            if not mask & (1 << i):
                assert sp.body_rates_frd_rad_s[i] == pytest.approx(rate)
        # NaN in an ignored field is fine (PX4 ignores it)
        nan_q = [math.nan] * 4 if mask & 128 else q
        client.send(client.mav.set_attitude_target_encode(
            0, 1, 1, mask, nan_q, *[math.nan if mask & (1 << i) else 0.0 for i in range(3)],
            math.nan if mask & 64 else 0.4))
        await until(lambda: rx["SET_ATTITUDE_TARGET"] == n + 2, what="the NaN setpoint")
        assert vehicle.stats.drops.total() == 0
        assert vehicle.simulation.autopilot.offboard_setpoint is not sp  # taken, not dropped


@pytest.mark.parametrize(
    ("mask", "parts"),
    [
        (0x9F8, "p--y"),  # position + yaw (MAVSDK set_position_ned)
        (0x9C7, "-v-y"),  # velocity + yaw (MAVSDK set_velocity_ned)
        (0x9C0, "pv-y"),  # position + velocity feed-forward
        (0xC00 | 0x03F, "--a-"),  # acceleration only
        (0x5F8, "p--r"),  # position + yaw rate
    ],
)
async def test_set_position_target_type_masks(mask: int, parts: str) -> None:
    async with vehicle_with_client() as (vehicle, client):
        client.send(client.mav.set_position_target_local_ned_encode(
            0, 1, 1, 1, mask, 1.0, 2.0, -3.0, 0.1, 0.2, -0.3, 0.01, 0.02, -0.03, 0.5, 0.25))
        await until(lambda: vehicle.stats.rx["SET_POSITION_TARGET_LOCAL_NED"] == 1)
        assert vehicle.stats.drops.total() == 0
        sp = vehicle.simulation.autopilot.offboard_setpoint
        assert isinstance(sp, PositionTarget)
        assert (sp.pos_ned_m == pytest.approx((1.0, 2.0, -3.0))) if parts[0] == "p" else (
            sp.pos_ned_m is None)
        assert (sp.vel_ned_m_s == pytest.approx((0.1, 0.2, -0.3))) if parts[1] == "v" else (
            sp.vel_ned_m_s is None)
        assert (sp.acc_ned_m_s2 == pytest.approx((0.01, 0.02, -0.03))) if parts[2] == "a" else (
            sp.acc_ned_m_s2 is None)
        assert (sp.yaw_rad == pytest.approx(0.5)) if parts[3] == "y" else sp.yaw_rad is None
        assert (sp.yaw_rate_rad_s == pytest.approx(0.25)) if parts[3] == "r" else (
            sp.yaw_rate_rad_s is None)


@pytest.mark.parametrize(
    ("frame", "mask"), [(8, 0x9F8), (1, 0x9F8 | 0x200), (1, 0x9FC), (1, 0xFFF)],
    ids=["body-frame", "force-bit", "per-axis-mask", "everything-ignored"],
)
async def test_set_position_target_we_do_not_model_is_rejected(frame: int, mask: int) -> None:
    async with vehicle_with_client() as (vehicle, client):
        client.send(client.mav.set_position_target_local_ned_encode(
            0, 1, 1, frame, mask, 1.0, 2.0, -3.0, 0, 0, 0, 0, 0, 0, 0.0, 0.0))
        await until(lambda: vehicle.stats.rx["SET_POSITION_TARGET_LOCAL_NED"] == 1)
        assert vehicle.simulation.autopilot.offboard_setpoint is None
        assert vehicle.stats.drops["rejected_setpoint"] == 1


async def test_actuator_control_target_drives_the_torque_interface() -> None:
    # lockstep: each setpoint advances the simulation by 20 ms, so the stream is exactly as
    # long in simulated time however slowly this machine answers (free run before any)
    async with vehicle_with_client(speed=2.0, lockstep=True,
                                   lockstep_stall_s=30.0) as (vehicle, client):
        sim = vehicle.simulation
        rx = vehicle.stats.rx
        assert await client.command(400, 1) == ACCEPTED
        assert await client.command(22) == ACCEPTED
        await until(lambda: sim.autopilot.mode == "AUTO.LOITER", what="the hold after take-off")
        u1 = sim.airframe.mass_kg * sim.airframe.gravity_m_s2
        # GIVEN a stream of U = [m g, 0, 0, 0] (hover force, no torque), normalised as on the
        # wire: PX4 group 0 [roll, pitch, yaw, thrust] over the full scale (U1 over 40 N)
        controls = [0.0, 0.0, 0.0, u1 / TORQUE_FULL_SCALE[0], 0.0, 0.0, 0.0, 0.0]

        async def stream(periods: int) -> None:
            for _ in range(periods):
                n = rx["SET_ACTUATOR_CONTROL_TARGET"]
                client.send(client.mav.set_actuator_control_target_encode(0, 0, 1, 1, controls))
                await until(lambda n=n: rx["SET_ACTUATOR_CONTROL_TARGET"] == n + 1)

        t0 = sim.t_s
        await stream(60)  # 1.2 s of simulated stream: PX4 wants > 1 s before OFFBOARD
        assert sim.t_s == pytest.approx(t0 + 1.2, abs=1e-6)
        z0 = float(sim.pos_ned_m[2])
        # WHEN OFFBOARD is entered and the stream goes on for 0.5 s
        assert await client.command(176, 129, 6, 0) == ACCEPTED
        await stream(25)
        # THEN the actuator target is what flies: it holds height roughly, level
        sp = sim.autopilot.offboard_setpoint
        assert isinstance(sp, ActuatorTarget)
        assert sp.u_torque[0] == pytest.approx(u1, rel=1e-6)
        assert sim.autopilot.mode == "OFFBOARD"
        assert abs(float(sim.pos_ned_m[2]) - z0) < 0.5
        assert max(abs(float(a)) for a in sim.euler_rad[:2]) < math.radians(10)
        # NaN in a control is dropped, not flown
        n = rx["SET_ACTUATOR_CONTROL_TARGET"]
        client.send(client.mav.set_actuator_control_target_encode(
            0, 0, 1, 1, [math.nan] + [0.0] * 7))
        # and an out-of-range control (roll beyond ±1) is refused
        rejected = vehicle.stats.drops["rejected_setpoint"]
        client.send(client.mav.set_actuator_control_target_encode(
            0, 0, 1, 1, [1.5, 0.0, 0.0, 0.5] + [0.0] * 4))
        await until(lambda: rx["SET_ACTUATOR_CONTROL_TARGET"] == n + 2, what="both setpoints")
        assert vehicle.stats.drops["non_finite"] == 1
        assert vehicle.stats.drops["rejected_setpoint"] == rejected + 1
        assert sim.autopilot.offboard_setpoint is sp  # still the last good one
