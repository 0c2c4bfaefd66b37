"""A QGroundControl-style ground station (pymavlink) against the simulator over loopback UDP:
the connect sequence, the parameter cache check, mission/fence/rally transfers, plan upload,
a mission flown with SET_MODE, MAVLink FTP refused at once, and PX4's answers to bad input."""

from __future__ import annotations

import asyncio
import contextlib
import math
import struct
from collections.abc import AsyncIterator
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink

from pmpc_offboard.geodesy import LocalFrame
from sim_bridge.mavlink.client import MavClient
from sim_bridge.mavlink.vehicle import LinkConfig, SimVehicle, VehicleConfig

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]

SPEED = 8.0  # simulated seconds per wall second: the vehicle's protocol timers run on sim time
HOME = LocalFrame(47.397742, 8.545594, 488.0)
NAN = math.nan
ACCEPTED, ERROR, UNSUPPORTED, NO_SPACE = 0, 1, 3, 4


@contextlib.asynccontextmanager
async def gcs_and_vehicle(speed: float = SPEED) -> AsyncIterator[tuple[SimVehicle, MavClient]]:
    async with MavClient() as gcs:
        link = LinkConfig(f"udpout://127.0.0.1:{gcs.port}", "gcs", "normal")
        async with SimVehicle(VehicleConfig(links=(link,), speed=speed)) as vehicle:
            await gcs.recv("HEARTBEAT", 5.0)
            gcs.send(gcs.mav.heartbeat_encode(6, 8, 0, 0, 4, 3))  # MAV_TYPE_GCS
            yield vehicle, gcs


def qgc_crc(data: bytes, crc: int) -> int:
    """QGroundControl's parameter-cache CRC: table-less CRC-32, no inversions (independent)."""
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = (crc >> 1) ^ (0xEDB88320 if crc & 1 else 0)
    return crc


def item_int(seq: int, cmd: int, n: float = 0.0, e: float = 0.0, alt: float = 0.0,
             params: tuple[float, ...] = (0.0, 0.0, 0.0, NAN), frame: int = 6,
             mission_type: int = 0) -> Any:
    lat, lon, _ = HOME.geodetic_from_ned(n, e, 0.0)
    x, y = (round(lat * 1e7), round(lon * 1e7)) if frame != 2 else (0, 0)
    return mavlink.MAVLink_mission_item_int_message(
        1, 1, seq, frame, cmd, int(seq == 0), 1, *params, x, y, alt, mission_type)


async def upload(gcs: MavClient, items: list[Any], mission_type: int = 0) -> int:
    """Upload as QGC does (answering MISSION_REQUEST and _INT with ITEM_INT); return the ACK."""
    gcs.drain()
    gcs.send(gcs.mav.mission_count_encode(1, 1, len(items), mission_type))
    loop = asyncio.get_running_loop()
    end = loop.time() + 10.0
    while loop.time() < end:
        for name in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            with contextlib.suppress(TimeoutError):
                req = await gcs.recv(name, 0.02)
                gcs.send(items[req.seq])
        with contextlib.suppress(TimeoutError):
            ack = await gcs.recv("MISSION_ACK", 0.02)
            return int(ack.type)
    raise AssertionError("no MISSION_ACK")


async def download(gcs: MavClient, mission_type: int = 0) -> list[Any]:
    gcs.drain()
    gcs.send(gcs.mav.mission_request_list_encode(1, 1, mission_type))
    count = (await gcs.recv("MISSION_COUNT", 3.0, mission_type=mission_type)).count
    got = []
    for seq in range(count):
        gcs.send(gcs.mav.mission_request_int_encode(1, 1, seq, mission_type))
        got.append(await gcs.recv("MISSION_ITEM_INT", 3.0, seq=seq))
    gcs.send(gcs.mav.mission_ack_encode(1, 1, ACCEPTED, mission_type))
    return got


PLAN = [
    item_int(0, 22, alt=2.5),
    item_int(1, 16, 3.0, 0.0, 2.5, (0.0, 0.5, 0.0, NAN)),
    item_int(2, 178, params=(1.0, 1.5, -1.0, 0.0), frame=2),
    item_int(3, 16, 3.0, 3.0, 3.0, (0.5, 0.5, 0.0, 90.0)),
    item_int(4, 21, 0.0, 3.0, 0.0),
]
FENCE = [item_int(0, 5003, 0.0, 0.0, 0.0, (30.0, 0.0, 0.0, 0.0), frame=5, mission_type=1)]
RALLY = [item_int(0, 5100, -2.0, 2.0, 5.0, frame=6, mission_type=2)]


async def test_qgc_connect_sequence_plan_upload_and_a_mission_flown_with_set_mode() -> None:
    async with gcs_and_vehicle() as (vehicle, gcs):
        # AUTOPILOT_VERSION announces MISSION_INT (MAVSDK and QGC check it)
        gcs.send(gcs.mav.command_long_encode(1, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0))
        av = await gcs.recv("AUTOPILOT_VERSION", 3.0)
        assert av.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
        assert av.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
        # the full parameter list, _HASH_CHECK first; QGC's own hash of it matches
        gcs.send(gcs.mav.param_request_list_encode(1, 1))
        first = await gcs.recv("PARAM_VALUE", 3.0)
        assert first.param_id == "_HASH_CHECK"
        params = {}
        while len(params) < first.param_count:
            m = await gcs.recv("PARAM_VALUE", 3.0)
            params[m.param_id] = m
        crc = 0
        for name in sorted(params):
            crc = qgc_crc(name.encode(), crc)
            crc = qgc_crc(struct.pack("<f", params[name].param_value), crc)
        assert struct.pack("<f", first.param_value) == struct.pack("<I", crc)
        gcs.send(gcs.mav.param_request_read_encode(1, 1, b"_HASH_CHECK", -1))
        again = await gcs.recv("PARAM_VALUE", 3.0, param_id="_HASH_CHECK")
        assert struct.pack("<f", again.param_value) == struct.pack("<I", crc)
        # mission / fence / rally download at connect: empty lists, completed
        for t in (0, 1, 2):
            assert await download(gcs, t) == []
        # plan upload: mission, fence, rally; downloaded back unchanged
        assert await upload(gcs, PLAN) == ACCEPTED
        assert await upload(gcs, FENCE, 1) == ACCEPTED
        assert await upload(gcs, RALLY, 2) == ACCEPTED
        back = await download(gcs, 0)
        assert [(m.command, m.x, m.y, m.z) for m in back] == [
            (m.command, m.x, m.y, m.z) for m in PLAN]
        assert back[0].current == 1 and back[3].param4 == 90.0
        assert [m.command for m in await download(gcs, 1)] == [5003]
        assert [m.command for m in await download(gcs, 2)] == [5100]
        status = await gcs.recv("SYS_STATUS", 3.0)
        fence_bit = mavlink.MAV_SYS_STATUS_GEOFENCE
        assert status.onboard_control_sensors_present & fence_bit
        assert status.onboard_control_sensors_health & fence_bit  # inside: no breach
        # SET_MODE (message 11) to AUTO.MISSION is acknowledged like DO_SET_MODE; arm; fly
        gcs.drain()
        gcs.send(gcs.mav.set_mode_encode(1, 1, (4 << 16) | (4 << 24)))
        assert (await gcs.recv("COMMAND_ACK", 3.0, command=176)).result == ACCEPTED
        assert (await gcs.recv("HEARTBEAT", 3.0)).custom_mode == (4 << 16) | (4 << 24)
        assert await gcs.command(400, 1) == ACCEPTED
        reached: list[int] = []
        currents: set[int] = set()
        loop = asyncio.get_running_loop()
        end = loop.time() + 60.0
        state = 0
        while state != 5:
            assert loop.time() < end, f"mission not complete: reached {reached}"
            with contextlib.suppress(TimeoutError):
                r = await gcs.recv("MISSION_ITEM_REACHED", 0.05)
                if not reached or reached[-1] != r.seq:
                    reached.append(r.seq)
            with contextlib.suppress(TimeoutError):
                cur = await gcs.recv("MISSION_CURRENT", 0.05)
                currents.add(cur.seq)
                state = cur.mission_state
                assert cur.total == len(PLAN)
        with contextlib.suppress(TimeoutError):  # reports of the same instant
            while True:
                r = await gcs.recv("MISSION_ITEM_REACHED", 0.1)
                if reached[-1] != r.seq:
                    reached.append(r.seq)
        assert reached == [0, 1, 2, 3, 4] and currents >= {0, 1, 3, 4}
        x = vehicle.simulation.state
        assert math.hypot(x[0], x[1] - 3.0) < 0.5 and abs(x[2]) < 0.1  # landed on item 4
        # a mode switch by SET_MODE, and one the vehicle refuses (no RC: no MANUAL)
        gcs.send(gcs.mav.set_mode_encode(1, 1, (4 << 16) | (3 << 24)))
        assert (await gcs.recv("COMMAND_ACK", 3.0, command=176)).result == ACCEPTED
        gcs.send(gcs.mav.set_mode_encode(1, 1, 1 << 16))
        assert (await gcs.recv("COMMAND_ACK", 3.0, command=176)).result == 1
        # the mission is kept for the vehicle's lifetime; MISSION_CLEAR_ALL is acknowledged
        assert len(await download(gcs, 0)) == len(PLAN)
        gcs.send(gcs.mav.mission_clear_all_encode(1, 1, 0))
        assert (await gcs.recv("MISSION_ACK", 3.0)).type == ACCEPTED
        assert await download(gcs, 0) == []


async def test_mavlink_ftp_is_refused_at_once() -> None:
    async with gcs_and_vehicle() as (_, gcs):
        path = b"@PARAM/param.pck?withdefaults=1"
        head = struct.pack("<HBBBBBBI", 7, 0, 4, len(path), 0, 0, 0, 0)  # OpenFileRO, seq 7
        payload = list((head + path).ljust(251, b"\x00"))
        gcs.send(gcs.mav.file_transfer_protocol_encode(0, 1, 1, payload))
        # answered at once (a silent vehicle costs MAVProxy its ~10 s FTP timeout)
        reply = bytes((await gcs.recv("FILE_TRANSFER_PROTOCOL", 2.0)).payload)
        seq, _, opcode, size, req = struct.unpack_from("<HBBBB", reply)
        assert (seq, opcode, size, req, reply[12]) == (8, 129, 1, 4, 10)  # NAK FileNotFound
        head = struct.pack("<HBBBBBBI", 8, 0, 2, 0, 0, 0, 0, 0)  # ResetSessions: ACK
        gcs.send(gcs.mav.file_transfer_protocol_encode(0, 1, 1, list(head.ljust(251, b"\0"))))
        assert bytes((await gcs.recv("FILE_TRANSFER_PROTOCOL", 2.0)).payload)[3] == 128


async def test_bad_uploads_get_px4_answers_and_keep_the_previous_mission() -> None:
    async with gcs_and_vehicle() as (vehicle, gcs):
        assert await upload(gcs, PLAN[:2]) == ACCEPTED
        # a count of 65535 is more than SITL stores: NO_SPACE, nothing changes
        gcs.send(gcs.mav.mission_count_encode(1, 1, 65535, 0))
        assert (await gcs.recv("MISSION_ACK", 3.0)).type == NO_SPACE
        # an unknown command aborts the upload with UNSUPPORTED
        bad = [PLAN[0], item_int(1, 31337, 1.0, 0.0, 2.0)]
        assert await upload(gcs, bad) == UNSUPPORTED
        # out of order: an item the vehicle did not ask for is ignored, the request repeated
        gcs.drain()
        gcs.send(gcs.mav.mission_count_encode(1, 1, 3, 0))
        # (the link stays in int mode after the int items of the uploads before, as PX4's)
        assert (await gcs.recv("MISSION_REQUEST_INT", 3.0)).seq == 0
        gcs.send(PLAN[0])
        assert (await gcs.recv("MISSION_REQUEST_INT", 3.0)).seq == 1
        gcs.send(PLAN[2])
        assert (await gcs.recv("MISSION_REQUEST_INT", 3.0)).seq == 1  # asked again
        # ... then abandoned half-way: the vehicle gives up after 5 s without an ACK
        text = await gcs.recv("STATUSTEXT", 5.0 / SPEED + 3.0, text="Operation timeout")
        assert text.severity == 2
        with pytest.raises(TimeoutError):
            await gcs.recv("MISSION_ACK", 0.2)
        assert [m.command for m in await download(gcs, 0)] == [22, 16]  # previous mission
        # messages for another system (or broadcast, as PX4) get no answer
        gcs.drain()
        gcs.send(gcs.mav.mission_request_list_encode(0, 0, 0))
        with pytest.raises(TimeoutError):
            await gcs.recv("MISSION_COUNT", 0.3)
        assert vehicle.stats.drops["wrong_target"] >= 1
        # a count of 0 clears
        gcs.send(gcs.mav.mission_count_encode(1, 1, 0, 0))
        assert (await gcs.recv("MISSION_ACK", 3.0)).type == ACCEPTED
        assert await download(gcs, 0) == []
