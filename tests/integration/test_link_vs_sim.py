"""pmpc_offboard.link (transport, codec, px4) against sim_bridge.mavlink.vehicle over loopback UDP.

Topology as PX4 SITL: the vehicle sends from an ephemeral port to the client's ``udpin`` port.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink

from pmpc_offboard.link import codec
from pmpc_offboard.link.command_results import CommandFailed, VehicleTimeout
from pmpc_offboard.link.decoding import (
    AttitudeQuaternion,
    ExtendedSysState,
    LocalPosition,
    Odometry,
)
from pmpc_offboard.link.px4 import Px4Client
from pmpc_offboard.link.transport import DropReason, SigningConfig, open_link
from pmpc_offboard.mavlink_enums import MavResult
from sim_bridge.mavlink.impairments import ImpairmentConfig
from sim_bridge.mavlink.vehicle import LinkConfig, SimVehicle, VehicleConfig

pytestmark = pytest.mark.integration

LPN = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
AQ = mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION
ODOM = mavlink.MAVLINK_MSG_ID_ODOMETRY
KEY = bytes(range(32))


@contextlib.asynccontextmanager
async def flying_pair(
    *, signing: SigningConfig | None = None, sim_signing: SigningConfig | None = None,
    tx_impairment: ImpairmentConfig | None = None,
) -> AsyncIterator[tuple[Px4Client, SimVehicle]]:
    link = await open_link("udpin://127.0.0.1:0", signing=signing)
    assert link.local_address is not None
    lc = LinkConfig(f"udpout://127.0.0.1:{link.local_address[1]}", "offboard", "onboard",
                    signing=sim_signing,
                    tx_impairment=tx_impairment or ImpairmentConfig())
    try:
        async with SimVehicle(VehicleConfig(links=(lc,), seed=3)) as veh, \
                asyncio.TaskGroup() as tg:
            # the client measures stream rates on the vehicle's clock: a slow machine slows the
            # simulation and the measurement alike, so the rates are the vehicle's, exactly
            client = Px4Client(link, clock=lambda: veh.simulation.t_s)
            task = tg.create_task(client.run())
            try:
                yield client, veh
            finally:
                link.close()
                await asyncio.wait_for(task, 2.0)
    finally:
        link.close()


async def stream_setpoints(
    client: Px4Client, veh: SimVehicle, duration_s: float, thrust: float = 0.5
) -> None:
    """Stream setpoints at ~50 Hz until the vehicle has received them for ``duration_s`` [s].

    The duration is the vehicle's (simulated time from the first setpoint it counted), so a
    slow machine streams for longer, never for less than PX4 asks before OFFBOARD.
    """
    rx = veh.stats.rx
    first = rx["SET_ATTITUDE_TARGET"]
    t_end: float | None = None
    while t_end is None or veh.simulation.t_s < t_end:
        assert client.send(codec.attitude_target_msg(
            [1.0, 0.0, 0.0, 0.0], thrust, time_boot_ms=client.time_boot_ms()))
        await asyncio.sleep(0.02)
        if t_end is None and rx["SET_ATTITUDE_TARGET"] > first:
            t_end = veh.simulation.t_s + duration_s


async def test_connect_stream_arm_takeoff_offboard_hold_land() -> None:
    async with flying_pair() as (client, veh):
        # GIVEN the simulated PX4 is found (component 1 of sysid 1)
        hb = await client.wait_heartbeat(timeout_s=5.0)
        assert hb.autopilot == 12 and hb.mode != "UNKNOWN"
        # WHEN we ask for the control-rate streams, THEN they arrive at that rate
        rates = await client.ensure_streams({LPN: 50.0, AQ: 50.0}, timeout_s=5.0, window_s=0.5)
        assert all(40.0 <= r <= 60.0 for r in rates.values()), rates
        aq = client.get(AttitudeQuaternion)
        assert aq is not None and abs(sum(v * v for v in aq.q_wxyz) - 1.0) < 1e-6
        # WHEN armed and taking off, THEN the heartbeat says so and the vehicle climbs (NED: z < 0)
        await client.arm()
        await client.wait_armed(True, timeout_s=2.0)
        await client.takeoff()
        await client.wait_until(
            lambda: (lp := client.get(LocalPosition)) is not None and lp.pos_ned_m[2] < -0.5,
            10.0, "climbing above 0.5 m")
        ess = client.get(ExtendedSysState)
        assert ess is not None and ess.in_air
        # THEN ODOMETRY's body-frame velocity, rotated by the codec, agrees with the NED one
        await client.ensure_streams({ODOM: 50.0}, timeout_s=3.0, window_s=0.3)
        odo, lp = client.get(Odometry), client.get(LocalPosition)
        assert odo is not None and lp is not None and abs(odo.t_s - lp.t_s) < 0.05
        assert odo.vel_ned_m_s == pytest.approx(lp.vel_ned_m_s, abs=0.3)
        assert odo.vel_ned_m_s[2] < -0.2  # climbing: NED down velocity is negative
        # WHEN setpoints stream for > 1 s, THEN OFFBOARD is accepted and shown
        await stream_setpoints(client, veh, 1.2)
        res = await client.set_mode_offboard()
        assert res.ok
        await client.wait_mode("OFFBOARD", timeout_s=2.0)
        await client.set_mode_hold()
        await client.wait_mode("AUTO_LOITER", timeout_s=2.0)
        await client.land()
        await client.wait_mode("AUTO_LAND", timeout_s=2.0)
        # THEN nothing we sent was refused by the vehicle and nothing it sent was dropped by us
        assert sum(veh.stats.drops.values()) == 0, veh.stats.drops
        bad = {k: v for k, v in client.link.stats.drops.items() if k != DropReason.NOT_CONNECTED}
        assert bad == {}, bad


async def test_offboard_without_setpoints_is_refused_as_a_typed_error() -> None:
    async with flying_pair() as (client, _):
        await client.wait_heartbeat(timeout_s=5.0)
        with pytest.raises(CommandFailed) as ei:
            await client.set_mode_offboard()
        assert ei.value.result.result in (MavResult.TEMPORARILY_REJECTED, MavResult.DENIED)


async def test_signed_link_with_the_same_key_works_and_a_wrong_key_is_dropped() -> None:
    async with flying_pair(signing=SigningConfig(KEY),
                           sim_signing=SigningConfig(KEY)) as (client, veh):
        await client.wait_heartbeat(timeout_s=5.0)
        await client.arm()
        assert client.link.stats.drops[DropReason.BAD_SIGNATURE] == 0
        assert sum(veh.stats.drops.values()) == 0, veh.stats.drops
    async with flying_pair(signing=SigningConfig(bytes(32)),
                           sim_signing=SigningConfig(KEY)) as (client, _):
        with pytest.raises(VehicleTimeout):
            await client.wait_heartbeat(timeout_s=1.0)
        assert client.link.stats.drops[DropReason.BAD_SIGNATURE] > 0


async def test_lossy_duplicating_reordering_link_still_commands_and_counts() -> None:
    imp = ImpairmentConfig(loss=0.2, jitter_s=0.01, duplicate=0.2)
    async with flying_pair(tx_impairment=imp) as (client, _):
        await client.wait_heartbeat(timeout_s=5.0)
        # retries absorb lost ACKs; duplicates of an ACK must not confuse the next command
        res = await client.command(400, [1.0], timeout_s=0.2, retries=6)
        assert res.ok
        await client.wait_armed(True, timeout_s=3.0)
        rates = await client.ensure_streams({LPN: 50.0}, timeout_s=5.0, tolerance=0.6,
                                            window_s=0.5)
        assert rates[LPN] >= 30.0
        lp: Any = client.get(LocalPosition)
        assert lp is not None


def test_torque_full_scale_agrees_between_codec_and_simulator() -> None:
    # GIVEN the daemon's encoder scale and the simulator's decoder scale
    from pmpc_offboard.link.codec import TorqueScale
    from sim_bridge.mavlink.setpoint_intake import TORQUE_FULL_SCALE

    s = TorqueScale()
    # THEN U1..U4 full scales are the same constants on both ends of the wire
    assert (s.u1_max_n, s.u2_max_n, s.u3_max_n, s.u4_max_n_m) == TORQUE_FULL_SCALE
