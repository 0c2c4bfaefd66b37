"""A real MAVLink client flies the simulator: MAVSDK 4.x (asyncio API) on the offboard link and a
pymavlink ground station on the GCS link at the same time, over loopback UDP."""

from __future__ import annotations

import asyncio
import math
import socket
from collections.abc import Awaitable, Callable

import pytest
from pymavlink.dialects.v20 import common as mavlink

from sim_bridge.mavlink.client import MavClient
from sim_bridge.mavlink.vehicle import LinkConfig, SimVehicle, VehicleConfig
from tests.waiting import sim_seconds, until

mavsdk = pytest.importorskip("mavsdk.asyncio")
from mavsdk.asyncio import Autopilot, ComponentType, Configuration, Mavsdk, Vehicle  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.offboard import (  # noqa: E402
    Attitude,
    AttitudeRate,
    OffboardAsync,
    PositionNedYaw,
)
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402

pytestmark = [pytest.mark.integration, pytest.mark.timeout(150)]

SPEED = 3.0  # simulated seconds per wall second: MAVSDK's own timers run on the wall clock


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


async def _until(pred: Callable[[], Awaitable[bool]], timeout_s: float, what: str) -> None:
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout_s
    while loop.time() < end:
        if await pred():
            return
        await asyncio.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


async def _param_download(gcs: MavClient) -> dict[str, float]:
    """Run a QGC-style parameter download; return name -> wire value."""
    await gcs.recv("HEARTBEAT", 10.0)
    gcs.drain()
    gcs.send(gcs.mav.param_request_list_encode(1, 1))
    got: dict[str, float] = {}
    total = None
    while total is None or len(got) < total:
        m = await gcs.recv("PARAM_VALUE", 5.0)
        total = int(m.param_count)
        got[str(m.param_id)] = float(m.param_value)
    return got


async def test_mavsdk_flies_the_simulator_and_a_gcs_downloads_params() -> None:
    port = _free_udp_port()
    async with MavClient() as gcs:
        cfg = VehicleConfig(
            links=(
                LinkConfig(f"udpout://127.0.0.1:{port}", "offboard", "onboard"),
                LinkConfig(f"udpout://127.0.0.1:{gcs.port}", "gcs", "normal"),
            ),
            speed=SPEED,
        )
        async with SimVehicle(cfg) as vehicle:
            # the ground station downloads the parameters while MAVSDK connects and flies
            params_task = asyncio.ensure_future(_param_download(gcs))
            config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
            async with Mavsdk(config) as m:
                handle = await m.add_any_connection(f"udpin://0.0.0.0:{port}")
                system = await m.first_autopilot(timeout_s=10)
                assert system is not None, "MAVSDK did not find the autopilot"
                assert await system.autopilot_type() == Autopilot.PX4
                assert await system.vehicle_type() == Vehicle.MULTICOPTER
                tel, action = TelemetryAsync(system), ActionAsync(system)
                offb = OffboardAsync(system)

                # GIVEN a healthy, disarmed vehicle on the ground, seen by both clients
                async def healthy() -> bool:
                    h = await tel.health()
                    return bool(h.is_armable and h.is_local_position_ok and h.is_global_position_ok
                                and h.is_gyrometer_calibration_ok and h.is_home_position_ok)

                await _until(healthy, 10, "health ok / armable")
                assert not await tel.armed()
                assert not await tel.in_air()
                pv = await tel.position_velocity_ned()
                q = await tel.attitude_quaternion()
                assert math.isfinite(pv.position.down_m) and abs(pv.velocity.north_m_s) < 0.01
                assert q.w == pytest.approx(1.0, abs=1e-3)

                params = await params_task
                assert {"COM_OF_LOSS_T", "COM_OBL_RC_ACT", "MPC_XY_P", "MC_ROLL_P",
                        "SIM_HOVER_THR"} <= set(params)
                assert len(params) == vehicle.params.count
                hover = float(params["SIM_HOVER_THR"])
                assert 0.1 < hover < 0.9

                # WHEN MAVSDK arms and takes off
                ground_d = pv.position.down_m
                await action.arm()
                await _until(tel.armed, 5, "armed")
                await action.takeoff()
                await _until(tel.in_air, 10, "in air")

                async def at_takeoff_alt() -> bool:
                    p = (await tel.position_velocity_ned()).position
                    return ground_d - p.down_m > 2.0

                await _until(at_takeoff_alt, 10, "take-off altitude")
                assert (await tel.flight_mode()).name in ("TAKEOFF", "HOLD")
                await _until(lambda: _mode_is(tel, "HOLD"), 10, "hold after take-off")

                # AND flies offboard with a position setpoint 3 m north
                p0 = (await tel.position_velocity_ned()).position
                await offb.set_position_ned(PositionNedYaw(p0.north_m + 3.0, p0.east_m,
                                                           p0.down_m, 0.0))
                # PX4 wants > 1 s of stream first (MAVSDK streams the setpoint by itself)
                await until(lambda: vehicle.stats.rx["SET_POSITION_TARGET_LOCAL_NED"] > 0,
                            what="MAVSDK's setpoint stream")
                await sim_seconds(vehicle, 1.5)
                await offb.start()
                await _until(lambda: _mode_is(tel, "OFFBOARD"), 5, "OFFBOARD")

                async def reached_north() -> bool:
                    p = (await tel.position_velocity_ned()).position
                    assert abs(p.down_m - p0.down_m) < 0.3, "lost height in offboard"
                    return abs(p.north_m - (p0.north_m + 3.0)) < 0.15

                # THEN it moves north by the commanded 3 m (and not east or down)
                await _until(reached_north, 15, "3 m north")
                p1 = (await tel.position_velocity_ned()).position
                assert abs(p1.east_m - p0.east_m) < 0.3
                assert abs(p1.down_m - p0.down_m) < 0.3

                # WHEN it is given a 10° right roll at hover thrust
                await offb.set_attitude(Attitude(10.0, 0.0, 0.0, hover))
                await sim_seconds(vehicle, 1.5)
                e = await tel.attitude_euler()
                v = (await tel.position_velocity_ned()).velocity
                # THEN it banks right and accelerates east (NED: +east), pitch and yaw stay level
                assert e.roll_deg == pytest.approx(10.0, abs=3.0)
                assert abs(e.pitch_deg) < 3.0
                assert v.east_m_s > 0.8

                # brake with a position hold where it is now
                p2 = (await tel.position_velocity_ned()).position
                await offb.set_position_ned(PositionNedYaw(p2.north_m, p2.east_m + 1.0,
                                                           p0.down_m, 0.0))

                async def slow() -> bool:
                    vv = (await tel.position_velocity_ned()).velocity
                    return math.hypot(vv.north_m_s, vv.east_m_s) < 0.3

                await _until(slow, 15, "braked")

                # WHEN it is given a +30 deg/s yaw rate at hover thrust for 2 s of sim time
                yaw0 = (await tel.attitude_euler()).yaw_deg
                await offb.set_attitude_rate(AttitudeRate(0.0, 0.0, 30.0, hover))
                await sim_seconds(vehicle, 2.0)
                yaw1 = (await tel.attitude_euler()).yaw_deg
                w = await tel.attitude_angular_velocity_body()
                # THEN the heading turns clockwise (yaw increases in NED) at about that rate
                turned = (yaw1 - yaw0 + 180.0) % 360.0 - 180.0
                assert 25.0 < turned < 90.0
                assert math.degrees(w.yaw_rad_s) == pytest.approx(30.0, abs=8.0)
                await offb.set_position_ned(PositionNedYaw(p2.north_m, p2.east_m + 1.0,
                                                           p0.down_m, yaw1))
                await sim_seconds(vehicle, 0.5 * SPEED)

                # WHEN the controller stops sending (MAVSDK's link goes away)
                gcs.drain()
                await m.remove_connection(handle)
                loss_t = float(params["COM_OF_LOSS_T"])
                # THEN after COM_OF_LOSS_T the vehicle leaves OFFBOARD for the COM_OBL_RC_ACT
                # failsafe (0: position hold), as the ground station sees in the next HEARTBEAT
                offboard_mode = 6 << 16
                while True:
                    hb = await gcs.recv("HEARTBEAT", (loss_t + 2.0) / SPEED + 2.0)
                    if hb.custom_mode != offboard_mode:
                        break
                ap = vehicle.simulation.autopilot
                last_sp = ap.offboard_setpoint
                assert last_sp is not None
                # sim time of the switch: the telemetry stamp just before that HEARTBEAT
                msgs = [msg for _, msg in gcs.received]
                i = max(k for k, msg in enumerate(msgs) if msg is hb)
                t_switch_s = next(msg.time_boot_ms for msg in reversed(msgs[:i])
                                  if hasattr(msg, "time_boot_ms")) / 1000.0
                waited_s = t_switch_s - last_sp.t_s
                assert loss_t - 0.25 <= waited_s <= loss_t + 0.25
                assert hb.custom_mode == 3 << 16  # POSCTL
                assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
                assert ap.failsafe is not None
                text = await gcs.recv("STATUSTEXT", 2.0)
                assert "Failsafe" in text.text

                # WHEN MAVSDK comes back and lands
                await m.add_any_connection(f"udpin://0.0.0.0:{port}")
                await _until(system.is_connected, 10, "reconnected")
                await _until(lambda: _mode_is(tel, "POSCTL"), 5, "MAVSDK sees the failsafe mode")
                await action.land()
                # THEN it lands and disarms (auto-disarm after landing, as PX4)
                await _until(lambda: _not(tel.in_air), 40, "landed")
                await _until(lambda: _not(tel.armed), 20, "disarmed")
                assert vehicle.stats.drops.total() == 0


async def _mode_is(tel: TelemetryAsync, name: str) -> bool:
    return bool((await tel.flight_mode()).name == name)


async def _not(getter: Callable[[], Awaitable[bool]]) -> bool:
    return not await getter()


async def test_mavsdk_works_on_a_signed_link_that_allows_unsigned_frames() -> None:
    # MAVSDK 4.1 cannot sign: on an allow-unsigned link it still reads the vehicle's signed frames
    # and its unsigned commands are accepted.
    from pmpc_offboard.link.signing import SigningConfig

    port = _free_udp_port()
    signing = SigningConfig(bytes(range(32)), allow_unsigned=True)
    link = LinkConfig(f"udpout://127.0.0.1:{port}", "offboard", "onboard", signing)
    async with SimVehicle(VehicleConfig(links=(link,), speed=SPEED)) as vehicle:
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(config) as m:
            await m.add_any_connection(f"udpin://0.0.0.0:{port}")
            system = await m.first_autopilot(timeout_s=10)
            assert system is not None
            tel = TelemetryAsync(system)
            await ActionAsync(system).arm()
            await _until(tel.armed, 5, "armed")
            assert vehicle.simulation.autopilot.armed
            assert vehicle.stats.drops.total() == 0
