"""MAVSDK 4.x against the simulator over loopback UDP: the Mission plugin uploads a mission, starts
it, follows its progress to the end and clears it; the Param plugin gets and sets every parameter.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import socket
from collections.abc import AsyncIterator
from typing import Any

import pytest

from pmpc_offboard.geodesy import LocalFrame
from sim_bridge.mavlink.vehicle import LinkConfig, SimVehicle, VehicleConfig

mavsdk = pytest.importorskip("mavsdk.asyncio")
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.mission import MissionAsync  # noqa: E402
from mavsdk.asyncio.plugins.param import ParamAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402
from mavsdk.plugins.mission import MissionItem, MissionPlan  # noqa: E402

pytestmark = [pytest.mark.integration, pytest.mark.timeout(150)]

SPEED = 3.0  # MAVSDK's own timers run on the wall clock
HOME = LocalFrame(47.397742, 8.545594, 488.0)


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextlib.asynccontextmanager
async def mavsdk_on_sim() -> AsyncIterator[tuple[SimVehicle, Any]]:
    port = _free_udp_port()
    cfg = VehicleConfig(links=(LinkConfig(f"udpout://127.0.0.1:{port}", "api", "onboard"),),
                        speed=SPEED)
    async with SimVehicle(cfg) as vehicle:
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(config) as m:
            await m.add_any_connection(f"udpin://0.0.0.0:{port}")
            system = await m.first_autopilot(timeout_s=10)
            assert system is not None, "MAVSDK did not find the autopilot"
            yield vehicle, system


def waypoint(n: float, e: float, alt: float, **kw: Any) -> MissionItem:
    lat, lon, _ = HOME.geodetic_from_ned(n, e, 0.0)
    return MissionItem(latitude_deg=lat, longitude_deg=lon, relative_altitude_m=alt, **kw)


async def _until(pred: Any, timeout_s: float, what: str) -> None:
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout_s
    while not await pred():
        assert loop.time() < end, f"timed out waiting for {what}"
        await asyncio.sleep(0.05)


async def test_mission_plugin_uploads_starts_follows_and_clears() -> None:
    async with mavsdk_on_sim() as (vehicle, system):
        mission, action, tel = MissionAsync(system), ActionAsync(system), TelemetryAsync(system)
        plan = MissionPlan([
            waypoint(0.0, 0.0, 2.5, vehicle_action=MissionItem.VehicleAction.TAKEOFF),
            waypoint(3.0, 0.0, 2.5, speed_m_s=1.5, is_fly_through=False, acceptance_radius_m=0.5),
            waypoint(3.0, 2.0, 3.0, yaw_deg=90.0, acceptance_radius_m=0.5),
            waypoint(0.0, 2.0, 3.0, vehicle_action=MissionItem.VehicleAction.LAND),
        ])
        await mission.upload_mission(plan)  # MAV_MISSION_TYPE_MISSION over MISSION_ITEM_INT
        stored = vehicle.missions.items(0)
        assert [it.command for it in stored][:3] == [22, 16, 178]  # speed as DO_CHANGE_SPEED
        assert stored[-1].command == 21
        downloaded = await mission.download_mission()
        assert len(downloaded.mission_items) == 4
        assert downloaded.mission_items[2].yaw_deg == pytest.approx(90.0)

        async def healthy() -> bool:
            return bool((await tel.health()).is_armable)

        await _until(healthy, 15, "armable")
        progress: list[tuple[int, int]] = []

        async def follow() -> None:
            async for p in mission.subscribe_mission_progress():
                progress.append((p.current, p.total))

        watcher = asyncio.ensure_future(follow())
        await action.arm()
        await mission.start_mission()  # DO_SET_MODE AUTO.MISSION
        await _until(mission.is_mission_finished, 90, "the end of the mission")
        await asyncio.sleep(0.5)
        watcher.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await watcher
        currents = [c for c, _ in progress]
        assert currents == sorted(currents) and currents[-1] == 4 and progress[-1][1] == 4
        assert len(set(currents)) >= 3  # followed item by item, not only the end
        x = vehicle.simulation.state
        assert math.hypot(x[0], x[1] - 2.0) < 0.6 and abs(x[2]) < 0.1  # landed at the last item
        await mission.clear_mission()  # MISSION_CLEAR_ALL, acknowledged
        assert vehicle.missions.count(0) == 0
        assert (await mission.download_mission()).mission_items == []


async def test_param_plugin_gets_and_sets_every_parameter() -> None:
    async with mavsdk_on_sim() as (vehicle, system):
        param = ParamAsync(system)
        everything = await param.get_all_params()
        ints = {p.name: p.value for p in everything.int_params}
        floats = {p.name: p.value for p in everything.float_params}
        assert set(ints) | set(floats) == set(vehicle.params.names)  # and no "_HASH_CHECK"
        for name, value in ints.items():
            assert await param.get_param_int(name) == value
        for name, value in floats.items():
            assert await param.get_param_float(name) == pytest.approx(value)
        await param.set_param_int("GF_ACTION", 3)
        assert vehicle.navigator.params.GF_ACTION == 3
        await param.set_param_float("MPC_XY_CRUISE", 1.25)
        assert pytest.approx(1.25) == vehicle.simulation.autopilot.params.MPC_XY_CRUISE
        for name in floats:  # every one written back (unchanged values are accepted too)
            if name not in ("SIM_HOVER_THR",):
                await param.set_param_float(name, floats[name] if name != "MPC_XY_CRUISE"
                                            else 1.25)
        for name in ints:
            if name not in ("MAV_SYS_ID", "MAV_COMP_ID", "SYS_AUTOSTART"):
                await param.set_param_int(name, 3 if name == "GF_ACTION" else ints[name])
        assert await param.get_param_float("MPC_XY_CRUISE") == pytest.approx(1.25)
