"""Tests of pmpc_offboard.link.px4 against a small pymavlink fake vehicle on loopback UDP."""

from __future__ import annotations

import asyncio
import contextlib
import math
from collections.abc import AsyncIterator
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink

from pmpc_offboard.errors import InputError, VehicleError
from pmpc_offboard.link import codec
from pmpc_offboard.link.command_results import (
    CommandFailed,
    StreamError,
    VehicleTimeout,
)
from pmpc_offboard.link.decoding import Heartbeat, LocalPosition
from pmpc_offboard.link.px4 import Px4Client
from pmpc_offboard.link.transport import DropReason, MavlinkLink, open_link, parse_uri
from pmpc_offboard.mavlink_enums import MavCmd, MavResult
from pmpc_offboard.px4_modes import px4_custom_mode
from tests.waiting import until

LPN = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED


class FakeVehicle(asyncio.DatagramProtocol):
    """PX4-like enough: heartbeat, COMMAND_ACK with scripted answers, SET_MESSAGE_INTERVAL streams.

    ``script[cmd]`` is a list of answers for successive COMMAND_LONGs of that id: an int
    MAV_RESULT, ``None`` (ignore), or ``("progress", delay_s, final)``. Unscripted commands get
    PX4-like behaviour (arm, mode switch needs a recent setpoint, message interval).
    """

    def __init__(self, client_addr: tuple[str, int], *, max_rate_hz: float = 1000.0) -> None:
        self.client_addr = client_addr
        self.mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self.rx = mavlink.MAVLink(None)
        self.rx.robust_parsing = True
        self.transport: Any = None
        self.script: dict[int, list[Any]] = {}
        self.commands: list[tuple[int, int]] = []  # (command, confirmation)
        self.received: list[Any] = []
        self.armed = False
        self.custom_mode = px4_custom_mode(4, 3)
        self.last_setpoint_s = -math.inf
        self.max_rate_hz = max_rate_hz
        self.streams: dict[int, asyncio.Task[None]] = {}
        self.hb_task: asyncio.Task[None] | None = None
        self.ack_target = (None, None)  # override target_system/component of ACKs

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport

    def send(self, msg: Any, mav: Any = None) -> None:
        mav = mav or self.mav
        buf = msg.pack(mav)
        mav.seq = (mav.seq + 1) % 256
        assert self.transport is not None
        self.transport.sendto(buf, self.client_addr)

    def heartbeat(self) -> None:
        base = 1 | (128 if self.armed else 0)
        self.send(mavlink.MAVLink_heartbeat_message(2, 12, base, self.custom_mode, 4, 3))

    async def _beat(self) -> None:
        while True:
            self.heartbeat()
            await asyncio.sleep(0.05)

    def datagram_received(self, data: bytes, addr: Any) -> None:
        for m in self.rx.parse_buffer(data) or []:
            if m.get_type() == "BAD_DATA":
                continue
            self.received.append(m)
            if m.get_type() == "COMMAND_LONG":
                self.on_command(m)
            elif m.get_type() == "SET_ATTITUDE_TARGET":
                self.last_setpoint_s = asyncio.get_running_loop().time()

    def ack(self, cmd: int, result: int, progress: int = 0) -> None:
        ts = self.ack_target[0] if self.ack_target[0] is not None else 1
        tc = self.ack_target[1] if self.ack_target[1] is not None else 191
        self.send(mavlink.MAVLink_command_ack_message(cmd, result, progress, 0, ts, tc))

    def on_command(self, m: Any) -> None:
        self.commands.append((m.command, m.confirmation))
        answers = self.script.get(m.command)
        if answers:
            a = answers.pop(0)
            if a is None:
                return
            if isinstance(a, tuple):
                _, delay, final = a
                self.ack(m.command, 5, 10)
                asyncio.get_running_loop().call_later(delay, self.ack, m.command, final)
                return
            self.ack(m.command, a)
            return
        loop = asyncio.get_running_loop()
        if m.command == 400:
            self.armed = m.param1 == 1.0
            self.ack(400, 0)
            self.heartbeat()
        elif m.command == 176:
            main, sub = int(m.param2), int(m.param3)
            if main == 6 and loop.time() - self.last_setpoint_s > 0.5:
                self.ack(176, 2)  # PX4: no recent setpoint -> denied
                return
            self.custom_mode = px4_custom_mode(main, sub)
            self.ack(176, 0)
            self.heartbeat()
        elif m.command == 511:
            msg_id, interval_us = int(m.param1), m.param2
            old = self.streams.pop(msg_id, None)
            if old is not None:
                old.cancel()
            if interval_us > 0:
                rate = min(1e6 / interval_us, self.max_rate_hz)
                self.streams[msg_id] = loop.create_task(self._stream(msg_id, rate))
            self.ack(511, 0)
        else:
            self.ack(m.command, 3)

    async def _stream(self, msg_id: int, rate_hz: float) -> None:
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        k = 0
        while True:
            if msg_id == LPN:
                t_ms = int((loop.time() - t0) * 1000)
                self.send(mavlink.MAVLink_local_position_ned_message(t_ms, 1, 2, -3, 0, 0, 0))
            k += 1
            await asyncio.sleep(max(0.0, t0 + k / rate_hz - loop.time()))

    def stop(self) -> None:
        for t in [*self.streams.values(), self.hb_task]:
            if t is not None:
                t.cancel()
        if self.transport is not None:
            self.transport.close()


@contextlib.asynccontextmanager
async def rig(heartbeat: bool = True, **kw: Any) -> AsyncIterator[tuple[Px4Client, FakeVehicle]]:
    """GIVEN a client on udpin://127.0.0.1:0 and a fake vehicle sending to it (like PX4 SITL)."""
    link = await open_link("udpin://127.0.0.1:0")
    assert link.local_address is not None
    loop = asyncio.get_running_loop()
    veh = FakeVehicle(link.local_address, **kw)
    await loop.create_datagram_endpoint(lambda: veh, local_addr=("127.0.0.1", 0))
    if heartbeat:
        veh.hb_task = loop.create_task(veh._beat())
    client = Px4Client(link)
    try:
        async with asyncio.TaskGroup() as tg:
            task = tg.create_task(client.run())
            try:
                if heartbeat:  # udpin: the link knows its peer after the first frame
                    await client.wait_heartbeat(timeout_s=2.0)
                yield client, veh
            finally:
                link.close()
                await asyncio.wait_for(task, 2.0)  # run() returns when the link closes
    finally:
        veh.stop()


async def test_waits_for_the_autopilot_and_sends_its_own_heartbeat() -> None:
    async with rig() as (client, veh):
        hb = await client.wait_heartbeat(timeout_s=2.0)
        assert isinstance(hb, Heartbeat) and hb.mode == "AUTO_LOITER" and not hb.armed
        await until(lambda: any(m.get_type() == "HEARTBEAT" for m in veh.received),
                    what="the companion heartbeat at the vehicle")
        hbs = [m for m in veh.received if m.get_type() == "HEARTBEAT"]
        assert (hbs[0].type, hbs[0].autopilot) == (18, 8)
        assert (hbs[0].get_srcSystem(), hbs[0].get_srcComponent()) == (1, 191)
        assert client.heartbeat_age_s() is not None and client.heartbeat_age_s() < 1.0


async def test_wait_heartbeat_times_out_with_a_clear_message() -> None:
    async with rig(heartbeat=False) as (client, _):
        with pytest.raises(VehicleTimeout, match="heartbeat"):
            await client.wait_heartbeat(timeout_s=0.2)


async def test_arm_is_acknowledged_and_shows_in_the_next_heartbeat() -> None:
    async with rig() as (client, veh):
        await client.wait_heartbeat(2.0)
        res = await client.arm()
        assert res.ok and res.attempts == 1 and res.command == 400
        hb = await client.wait_armed(True, timeout_s=1.0)
        assert hb.armed
        assert veh.commands == [(400, 0)]


async def test_lost_acks_are_retried_with_confirmation_incremented() -> None:
    async with rig() as (client, veh):
        veh.script[400] = [None, None, 0]
        res = await client.command(400, [1.0], timeout_s=0.1, retries=3)
        assert res.result is MavResult.ACCEPTED and res.attempts == 3
        assert veh.commands == [(400, 0), (400, 1), (400, 2)]


async def test_no_ack_is_a_result_and_a_typed_error_for_the_helpers() -> None:
    async with rig() as (client, veh):
        veh.script[400] = [None] * 10
        res = await client.command(400, [1.0], timeout_s=0.05, retries=2)
        assert res.result is MavResult.NO_ACK and res.attempts == 3 and not res.ok
        with pytest.raises(CommandFailed, match="no COMMAND_ACK after 2 attempts") as ei:
            await client.arm(timeout_s=0.05, retries=1)
        assert ei.value.command == 400 and ei.value.result.result is MavResult.NO_ACK


async def test_denial_raises_vehicle_error_with_command_and_result() -> None:
    async with rig() as (client, veh):
        veh.script[400] = [2]
        with pytest.raises(VehicleError, match=r"arm failed.*DENIED") as ei:
            await client.arm()
        assert isinstance(ei.value, CommandFailed)
        assert ei.value.result.result is MavResult.DENIED and ei.value.command == 400


async def test_in_progress_is_waited_without_resending() -> None:
    async with rig() as (client, veh):
        veh.script[22] = [("progress", 0.3, 0)]
        res = await client.command(22, [], timeout_s=0.1, retries=3, in_progress_timeout_s=2.0)
        assert res.ok and res.attempts == 1 and res.elapsed_s >= 0.25
        assert veh.commands == [(22, 0)]


async def test_acks_for_another_component_are_ignored() -> None:
    async with rig() as (client, veh):
        veh.ack_target = (1, 42)  # acknowledges a different component's command
        res = await client.command(400, [1.0], timeout_s=0.05, retries=1)
        assert res.result is MavResult.NO_ACK


async def test_offboard_needs_setpoints_first_then_mode_shows_offboard() -> None:
    async with rig() as (client, veh):
        await client.wait_heartbeat(2.0)
        with pytest.raises(CommandFailed, match=r"OFFBOARD.*DENIED"):
            await client.set_mode_offboard()
        # WHEN setpoints stream (proof of life), THEN the switch is accepted
        for _ in range(3):
            client.send(codec.attitude_target_msg([1, 0, 0, 0], 0.5,
                                                  time_boot_ms=client.time_boot_ms()))
            await asyncio.sleep(0.02)
        await client.set_mode_offboard()
        hb = await client.wait_mode("OFFBOARD", timeout_s=1.0)
        assert hb.custom_mode == 6 << 16
        mode_cmd = [m for m in veh.received if m.get_type() == "COMMAND_LONG"][-1]
        assert (mode_cmd.command, mode_cmd.param1, mode_cmd.param2) == (176, 1.0, 6.0)
        await client.set_mode_hold()
        await client.wait_mode("AUTO_LOITER", timeout_s=1.0)
        with pytest.raises(InputError, match="unknown PX4 mode"):
            await client.set_mode("SPORT")


async def test_ensure_streams_requests_rates_and_measures_them() -> None:
    async with rig() as (client, veh):
        rates = await client.ensure_streams({LPN: 50.0}, timeout_s=3.0, window_s=0.4)
        assert 40.0 <= rates[LPN] <= 60.0
        req = [m for m in veh.received if m.get_type() == "COMMAND_LONG" and m.command == 511]
        assert req[0].param1 == LPN and req[0].param2 == 20000.0
        lp = client.get(LocalPosition)
        assert lp is not None and lp.pos_ned_m == (1.0, 2.0, -3.0)


async def test_ensure_streams_reports_a_vehicle_that_cannot_keep_up() -> None:
    async with rig(max_rate_hz=10.0) as (client, _):
        with pytest.raises(StreamError, match="asked 50 Hz, got") as ei:
            await client.ensure_streams({LPN: 50.0}, timeout_s=0.8, window_s=0.3)
        assert 5.0 <= ei.value.measured_hz[LPN] <= 15.0


async def test_foreign_and_non_finite_telemetry_is_ignored_and_counted() -> None:
    async with rig() as (client, veh):
        await client.wait_heartbeat(2.0)
        gcs = mavlink.MAVLink(None, srcSystem=1, srcComponent=100)
        other = mavlink.MAVLink(None, srcSystem=2, srcComponent=1)
        veh.send(mavlink.MAVLink_local_position_ned_message(1, 99, 99, 99, 0, 0, 0), gcs)
        veh.send(mavlink.MAVLink_local_position_ned_message(1, 98, 98, 98, 0, 0, 0), other)
        veh.send(mavlink.MAVLink_local_position_ned_message(2, math.nan, 0, 0, 0, 0, 0))
        veh.send(mavlink.MAVLink_local_position_ned_message(3, 1, 2, 3, 0, 0, 0))
        await client.wait_until(lambda: client.get(LocalPosition) is not None, 1.0, "position")
        lp = client.get(LocalPosition)
        assert lp is not None and lp.t_s == 0.003
        d = client.link.stats.drops
        assert d[DropReason.FOREIGN_SOURCE] == 2 and d[DropReason.NON_FINITE] == 1


async def test_subscription_is_bounded_and_keeps_the_newest() -> None:
    link = MavlinkLink(parse_uri("udpin://127.0.0.1:0"))  # never opened: drive handle() directly
    client = Px4Client(link)
    tx = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    rx = mavlink.MAVLink(None)
    async with client.subscribe(maxsize=3, types=[LocalPosition]) as sub:
        for i in range(6):
            (m,) = rx.parse_buffer(mavlink.MAVLink_local_position_ned_message(
                i, 0, 0, 0, 0, 0, 0).pack(tx))
            client.handle(m)
        (hb,) = rx.parse_buffer(mavlink.MAVLink_heartbeat_message(2, 12, 1, 0, 3, 3).pack(tx))
        client.handle(hb)  # filtered out by type
        got = [await sub.get() for _ in range(3)]
        assert [g.t_s for g in got if isinstance(g, LocalPosition)] == [0.003, 0.004, 0.005]
        assert sub.dropped == 3 and link.stats.drops[DropReason.SUBSCRIBER_FULL] == 3


async def test_request_message_interval_validates_and_encodes_microseconds() -> None:
    async with rig() as (client, veh):
        with pytest.raises(InputError, match="rate_hz"):
            await client.request_message_interval(LPN, math.inf)
        await client.request_message_interval(LPN, 0.0)  # stop
        cmd = [m for m in veh.received if m.get_type() == "COMMAND_LONG"][-1]
        assert (cmd.command, cmd.param1, cmd.param2) == (MavCmd.SET_MESSAGE_INTERVAL, LPN, -1.0)


def test_duplicated_and_reordered_telemetry_is_dropped_but_a_reboot_is_accepted() -> None:
    client = Px4Client(MavlinkLink(parse_uri("udpin://127.0.0.1:0")))
    tx = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    rx = mavlink.MAVLink(None)

    def lp(t_ms: int) -> Any:
        (m,) = rx.parse_buffer(mavlink.MAVLink_local_position_ned_message(
            t_ms, 0, 0, 0, 0, 0, 0).pack(tx))
        return client.handle(m)

    assert lp(10_000) is not None
    assert lp(10_000) is None  # duplicate
    assert lp(9_980) is None  # reordered
    assert lp(10_020) is not None
    assert lp(100) is not None  # 10 s back: the vehicle rebooted
    d = client.link.stats.drops
    assert d[DropReason.DUPLICATE] == 1 and d[DropReason.REORDERED] == 1
