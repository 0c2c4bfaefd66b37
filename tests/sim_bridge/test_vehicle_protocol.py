"""The simulator's MAVLink front end over loopback UDP: ACKs, streams, params, bad input."""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections import Counter
from collections.abc import AsyncIterator
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink

from pmpc_offboard.link.signing import SigningConfig, SigningMode
from sim_bridge.core.param_store import ParamType, decode_wire, encode_wire
from sim_bridge.core.simulation import Simulation
from sim_bridge.mavlink import streams as sid
from sim_bridge.mavlink.client import MavClient
from sim_bridge.mavlink.commands import CommandEvent
from sim_bridge.mavlink.vehicle import LinkConfig, SimVehicle, VehicleConfig
from tests.waiting import sim_seconds, until

pytestmark = [pytest.mark.integration, pytest.mark.timeout(60)]

ACCEPTED, TEMPORARILY_REJECTED, DENIED, UNSUPPORTED, FAILED = 0, 1, 2, 3, 4
NAN = math.nan
KEY = bytes(range(32))


@contextlib.asynccontextmanager
async def vehicle_with_client(
    client_key: bytes | None = None, **cfg: Any
) -> AsyncIterator[tuple[SimVehicle, MavClient]]:
    """A vehicle whose single link (udpout) sends to a fresh pymavlink client.

    ``cfg``: VehicleConfig fields, the link's ``signing`` / ``*_impairment`` and ``simulation``
    (the Simulation the vehicle paces).
    """
    link_kw = {k: cfg.pop(k) for k in ("signing", "rx_impairment", "tx_impairment") if k in cfg}
    simulation = cfg.pop("simulation", None)
    async with MavClient(key=client_key) as client:
        link = LinkConfig(f"udpout://127.0.0.1:{client.port}", "offboard", "onboard", **link_kw)
        async with SimVehicle(VehicleConfig(links=(link,), **cfg), simulation) as vehicle:
            await client.recv("HEARTBEAT", 5.0)
            yield vehicle, client


async def collect_sim(
    vehicle: SimVehicle, seconds: float, *clients: MavClient
) -> list[Counter[str]]:
    """Return the messages each client received during the next ``seconds`` of simulated time."""
    before = [Counter(c.counts) for c in clients]
    await sim_seconds(vehicle, seconds)
    return [c.counts - b for c, b in zip(clients, before, strict=True)]


# ---------------------------------------------------------------- heartbeat and identity


async def test_heartbeat_is_px4_quadrotor_from_the_receiving_socket() -> None:
    async with vehicle_with_client() as (vehicle, client):
        hb = await client.recv("HEARTBEAT")
        assert (hb.type, hb.autopilot, hb.mavlink_version) == (2, 12, 3)
        assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1
        assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        assert hb.custom_mode == 3 << 16  # POSCTL
        assert client.remote == vehicle.addresses[0]  # replies go to the socket that sent


async def test_arm_sends_a_heartbeat_at_once() -> None:
    async with vehicle_with_client() as (vehicle, client):
        await client.recv("HEARTBEAT")
        client.drain()
        assert await client.command(400, 1) == ACCEPTED
        t_ack = vehicle.simulation.t_s
        # the next HEARTBEAT shows the armed bit well before the 1 Hz one would be due
        hb = await client.recv("HEARTBEAT")
        assert vehicle.simulation.t_s - t_ack < 0.3
        assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED


# ---------------------------------------------------------------- COMMAND_ACK table

# (name, commands sent before, command, params, expected result, message that must follow)
ACK_TABLE: list[tuple[str, list[tuple[int, tuple[float, ...]]], int, tuple[float, ...], int,
                      str | None]] = [
    ("arm on the ground", [], 400, (1,), ACCEPTED, None),
    ("arm with a bad action", [], 400, (2,), DENIED, None),
    ("arm when already armed", [(400, (1,))], 400, (1,), ACCEPTED, None),
    ("disarm on the ground", [(400, (1,))], 400, (0,), ACCEPTED, None),
    ("disarm in the air", [(400, (1,)), (22, ())], 400, (0,), TEMPORARILY_REJECTED, None),
    ("force disarm in the air", [(400, (1,)), (22, ())], 400, (0, 21196), ACCEPTED, None),
    ("offboard without setpoints", [], 176, (1, 6, 0), TEMPORARILY_REJECTED, None),
    ("mode POSCTL", [], 176, (1, 3, 0), ACCEPTED, None),
    ("mode AUTO.LOITER (hold)", [], 176, (129, 4, 3), ACCEPTED, None),
    ("mode MANUAL (no RC)", [], 176, (1, 1, 0), TEMPORARILY_REJECTED, None),
    ("mode AUTO.MISSION (no mission)", [], 176, (1, 4, 4), TEMPORARILY_REJECTED, None),
    ("mode without custom-mode bit", [], 176, (0, 3, 0), TEMPORARILY_REJECTED, None),
    ("mode with NaN", [], 176, (1, NAN, 0), DENIED, None),
    ("takeoff disarmed selects AUTO.TAKEOFF", [], 22, (), ACCEPTED, None),
    ("takeoff to 10 m AMSL below home", [], 22, (NAN,) * 6 + (10.0,), DENIED, None),
    ("land", [], 21, (), ACCEPTED, None),
    ("RTL on the ground", [], 20, (), TEMPORARILY_REJECTED, None),
    ("set message interval", [], 511, (32, 20000), ACCEPTED, None),
    ("set interval of an unknown message", [], 511, (9999, 20000), FAILED, None),
    ("request AUTOPILOT_VERSION", [], 512, (148,), ACCEPTED, "AUTOPILOT_VERSION"),
    ("request HOME_POSITION", [], 512, (242,), ACCEPTED, "HOME_POSITION"),
    ("request MESSAGE_INTERVAL", [], 512, (244, 32), ACCEPTED, "MESSAGE_INTERVAL"),
    ("request an unknown message", [], 512, (9999,), DENIED, None),
    ("request autopilot capabilities", [], 520, (1,), ACCEPTED, "AUTOPILOT_VERSION"),
    ("unsupported: DO_SET_SERVO", [], 183, (1, 1500), UNSUPPORTED, None),
    ("unsupported: preflight calibration", [], 241, (1,), UNSUPPORTED, None),
]


@pytest.mark.parametrize(
    ("before", "command", "params", "expected", "follow"),
    [row[1:] for row in ACK_TABLE],
    ids=[row[0] for row in ACK_TABLE],
)
async def test_every_command_gets_the_ack_px4_gives(
    before: list[tuple[int, tuple[float, ...]]],
    command: int,
    params: tuple[float, ...],
    expected: int,
    follow: str | None,
) -> None:
    async with vehicle_with_client(speed=2.0) as (vehicle, client):
        for cmd, p in before:
            assert await client.command(cmd, *p) == ACCEPTED
            if cmd == 22:  # wait until it is flying, and a little more
                await until(lambda: vehicle.simulation.autopilot.in_air, what="in the air")
                await sim_seconds(vehicle, 0.6)
        client.drain()
        acks_before = vehicle.stats.acks.total()
        assert await client.command(command, *params) == expected
        if follow is not None:
            await client.recv(follow, 2.0)
        assert vehicle.stats.acks.total() == acks_before + 1  # exactly one ACK


async def test_the_command_observer_sees_each_command_and_may_substitute_the_ack() -> None:
    # GIVEN a vehicle whose observer records commands and answers DENIED to the first ARM
    events: list[CommandEvent] = []

    def observer(ev: CommandEvent) -> int | None:
        events.append(ev)
        return DENIED if ev.command == 400 and len(events) == 1 else None

    async with vehicle_with_client() as (vehicle, client):
        vehicle.command_observer = observer
        # WHEN it is armed twice, then a stream rate is set
        assert await client.command(400, 1) == DENIED  # the observer's answer ...
        assert vehicle.simulation.autopilot.armed  # ... while the command itself ran
        assert await client.command(400, 1) == ACCEPTED
        assert await client.command(511, 32, 100_000) == ACCEPTED
        # THEN the observer saw every command with its own result and the armed states
        assert [(e.command, e.result, e.armed_before, e.armed_after) for e in events] == [
            (400, ACCEPTED, False, True), (400, ACCEPTED, True, True), (511, ACCEPTED, True, True)]
        assert events[0].params[0] == 1.0 and events[0].link_index == 0
        assert events[0].t_s <= events[1].t_s <= vehicle.simulation.t_s
        assert vehicle.stats.acks[(400, DENIED)] == 1  # the ACK counted is the one sent


async def test_commands_for_another_system_or_component_are_dropped_without_ack() -> None:
    async with vehicle_with_client() as (vehicle, client):
        with pytest.raises(TimeoutError):
            await client.command(400, 1, target_system=7, timeout_s=0.5)
        with pytest.raises(TimeoutError):
            await client.command(400, 1, target_component=100, timeout_s=0.5)
        await until(lambda: vehicle.stats.rx["COMMAND_LONG"] == 2, what="both commands")
        assert vehicle.stats.drops["wrong_target"] == 2
        assert not vehicle.simulation.autopilot.armed
        assert await client.command(400, 1, target_system=0, target_component=0) == ACCEPTED


async def test_command_int_is_dispatched_like_command_long() -> None:
    async with vehicle_with_client() as (_, client):
        client.send(client.mav.command_int_encode(1, 1, 0, 176, 0, 0, 1, 3, 0, 0, 0, 0, 0.0))
        ack = await client.recv("COMMAND_ACK", 2.0, command=176)
        assert ack.result == ACCEPTED


# ---------------------------------------------------------------- streams


async def test_stream_rates_follow_set_message_interval_within_5_percent() -> None:
    async with vehicle_with_client() as (vehicle, client):
        asked_hz = {sid.ATTITUDE: 100.0, sid.LOCAL_POSITION_NED: 50.0,
                    sid.ATTITUDE_QUATERNION: 25.0, sid.HIGHRES_IMU: 0.0}
        for msg_id, hz in asked_hz.items():
            interval = 1e6 / hz if hz > 0 else -1
            assert await client.command(511, msg_id, interval) == ACCEPTED
        await sim_seconds(vehicle, 0.1)  # what was sent at the old rates has arrived
        client.received.clear()
        await sim_seconds(vehicle, 2.0)
        msgs = [m for _, m in client.received]
        names = {sid.ATTITUDE: "ATTITUDE", sid.LOCAL_POSITION_NED: "LOCAL_POSITION_NED",
                 sid.ATTITUDE_QUATERNION: "ATTITUDE_QUATERNION", sid.HIGHRES_IMU: "HIGHRES_IMU"}
        for msg_id, hz in asked_hz.items():
            mine = [m for m in msgs if m.get_type() == names[msg_id]]
            if hz == 0.0:
                assert mine == []  # -1 disables
                continue
            # in simulation time (time_boot_ms), exact to 5 %
            stamps = [m.time_boot_ms for m in mine] if hasattr(mine[0], "time_boot_ms") else None
            if stamps is None:
                stamps = [m.time_usec // 1000 for m in mine]
            rate = (len(stamps) - 1) / ((stamps[-1] - stamps[0]) / 1000.0)
            assert rate == pytest.approx(hz, rel=0.05), names[msg_id]
            # and none is lost: 2 s of simulated time hold 2 s worth (give or take the one in
            # flight at each end), however slowly the simulation ran on this machine
            assert len(mine) == pytest.approx(2.0 * hz, abs=2), names[msg_id]


async def test_each_peer_of_a_udpin_link_has_its_own_rates() -> None:
    link = LinkConfig("udpin://127.0.0.1:0", "api", "minimal")
    async with SimVehicle(VehicleConfig(links=(link,))) as vehicle:
        addr = vehicle.addresses[0]
        async with MavClient(remote=addr) as a, MavClient(remote=addr) as b:
            a.send(a.mav.heartbeat_encode(6, 8, 0, 0, 0))
            b.send(b.mav.heartbeat_encode(6, 8, 0, 0, 0))
            await a.recv("HEARTBEAT")
            await b.recv("HEARTBEAT")
            assert await a.command(511, sid.LOCAL_POSITION_NED, 20_000) == ACCEPTED
            await sim_seconds(vehicle, 0.1)
            got_a, got_b = await collect_sim(vehicle, 1.0, a, b)
            assert got_a["LOCAL_POSITION_NED"] == pytest.approx(50, abs=2)  # 1 s at 50 Hz
            assert got_b["LOCAL_POSITION_NED"] == 0
            assert len(vehicle.peer_rates_hz(0)) == 2


# ---------------------------------------------------------------- parameters and timesync


async def test_param_download_read_and_set_with_px4_encoding() -> None:
    async with vehicle_with_client() as (vehicle, client):
        client.send(client.mav.param_request_list_encode(1, 1))
        # PX4 sends its parameter-cache hash first (index -1 on the uint16 wire, type UINT32)
        first = await client.recv("PARAM_VALUE", 2.0)
        assert (first.param_id, first.param_index, first.param_type) == ("_HASH_CHECK", 65535, 5)
        assert first.param_count == vehicle.params.count
        got = {}
        while len(got) < vehicle.params.count:
            m = await client.recv("PARAM_VALUE", 2.0)
            got[m.param_id] = m
        assert {m.param_index for m in got.values()} == set(range(vehicle.params.count))
        obl = got["COM_OBL_RC_ACT"]
        assert obl.param_type == ParamType.INT32
        assert decode_wire(obl.param_value, ParamType.INT32) == 0
        # PARAM_SET of an INT32 (bytewise) and a REAL32; the autopilot takes them
        client.send(client.mav.param_set_encode(1, 1, b"COM_OBL_RC_ACT",
                                                encode_wire(4, ParamType.INT32), 6))
        m = await client.recv("PARAM_VALUE", 2.0, param_id="COM_OBL_RC_ACT")
        assert decode_wire(m.param_value, ParamType.INT32) == 4
        assert vehicle.simulation.autopilot.params.COM_OBL_RC_ACT == 4
        client.send(client.mav.param_set_encode(1, 1, b"COM_OF_LOSS_T", 2.5, 9))
        m = await client.recv("PARAM_VALUE", 2.0, param_id="COM_OF_LOSS_T")
        assert m.param_value == pytest.approx(2.5)
        assert pytest.approx(2.5) == vehicle.simulation.autopilot.params.COM_OF_LOSS_T
        # an out-of-range value is refused: the answer carries the value still in force
        client.send(client.mav.param_set_encode(1, 1, b"MPC_THR_HOVER", 5.0, 9))
        m = await client.recv("PARAM_VALUE", 2.0, param_id="MPC_THR_HOVER")
        assert m.param_value == pytest.approx(vehicle.simulation.autopilot.params.MPC_THR_HOVER)
        assert m.param_value < 1.0
        # read by name and by index
        client.send(client.mav.param_request_read_encode(1, 1, b"MPC_XY_P", -1))
        m = await client.recv("PARAM_VALUE", 2.0, param_id="MPC_XY_P")
        client.send(client.mav.param_request_read_encode(1, 1, b"", m.param_index))
        assert (await client.recv("PARAM_VALUE", 2.0)).param_id == "MPC_XY_P"


async def test_mission_download_completes_with_zero_items() -> None:
    async with vehicle_with_client() as (_, client):
        client.send(client.mav.mission_request_list_encode(1, 1, 0))
        m = await client.recv("MISSION_COUNT", 2.0)
        assert (m.count, m.target_system, m.mission_type) == (0, 255, 0)


async def test_timesync_and_ping_are_answered_with_the_simulation_clock() -> None:
    async with vehicle_with_client() as (vehicle, client):
        client.send(client.mav.timesync_encode(0, 123456789))
        m = await client.recv("TIMESYNC", 2.0, ts1=123456789)
        assert m.tc1 > 0
        assert abs(m.tc1 / 1e9 - vehicle.simulation.t_s) < 0.5
        client.send(client.mav.ping_encode(42, 7, 0, 0))
        p = await client.recv("PING", 2.0, seq=7)
        assert (p.time_usec, p.target_system, p.target_component) == (42, 255, 190)


# ---------------------------------------------------------------- telemetry content


async def test_telemetry_units_and_frames() -> None:
    async with vehicle_with_client(speed=2.0) as (vehicle, client):
        assert await client.command(400, 1) == ACCEPTED
        assert await client.command(22) == ACCEPTED
        await until(lambda: vehicle.simulation.autopilot.mode == "AUTO.LOITER",
                    what="the hold after take-off")
        await sim_seconds(vehicle, 0.2)
        # catch up with what is still on its way from the climb, then read fresh messages only
        t_settled_ms = vehicle.simulation.t_s * 1e3
        while (await client.recv("LOCAL_POSITION_NED")).time_boot_ms < t_settled_ms:
            pass
        client.drain()
        lp = await client.recv("LOCAL_POSITION_NED")
        gp = await client.recv("GLOBAL_POSITION_INT")
        ext = await client.recv("EXTENDED_SYS_STATE")
        imu = await client.recv("HIGHRES_IMU")
        sys_status = await client.recv("SYS_STATUS")
        home = await client.recv("HOME_POSITION", 5.0)
        # 2.5 m up is negative down (NED); GLOBAL_POSITION_INT altitudes are mm, up positive
        assert lp.z == pytest.approx(-2.5, abs=0.2)
        assert gp.relative_alt == pytest.approx(-lp.z * 1000.0, abs=150)
        assert gp.alt == pytest.approx(488_000 - lp.z * 1000.0, abs=150)
        assert gp.lat == pytest.approx(473_977_420, abs=20)
        assert home.altitude == 488_000
        assert ext.landed_state == mavlink.MAV_LANDED_STATE_IN_AIR
        # hovering: the accelerometer reads -g on body z (FRD)
        assert imu.zacc == pytest.approx(-9.8, abs=0.3)
        assert sys_status.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK
        assert sys_status.voltage_battery == 4200


# ---------------------------------------------------------------- bad input


async def test_malformed_frames_are_dropped_and_counted_and_the_vehicle_flies_on() -> None:
    async with vehicle_with_client() as (vehicle, client):
        good = client.pack(client.mav.command_long_encode(1, 1, 400, 0, 1, *[NAN] * 6))
        hb = client.pack(client.mav.heartbeat_encode(6, 8, 0, 0, 0))
        bad_crc = bytearray(hb)
        bad_crc[-1] ^= 0xFF
        client.send_bytes(b"\x00\x01garbage\x02\x03")  # not MAVLink at all
        client.send_bytes(hb[: len(hb) // 2])  # truncated
        client.send_bytes(bytes(bad_crc))  # bad CRC
        nan_att = client.mav.set_attitude_target_encode(0, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, NAN)
        client.send(nan_att)  # NaN thrust (not ignored by type_mask 7)
        client.send(client.mav.set_position_target_local_ned_encode(
            0, 1, 1, 1, 0x9F8, NAN, 0, -2, 0, 0, 0, 0, 0, 0, 0, 0))  # NaN north
        client.send(client.mav.set_attitude_target_encode(0, 2, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.5))
        client.send(client.mav.set_attitude_target_encode(0, 1, 1, 7, [0, 0, 0, 0], 0, 0, 0, 0.5))
        client.send_bytes(b"\x00\x11\x22" + good)  # garbage, then a good frame in one datagram
        ack = await client.recv("COMMAND_ACK", 2.0, command=400)
        assert ack.result == ACCEPTED
        d = vehicle.stats.drops
        await until(lambda: d.total() >= 8, what="the 8 bad frames counted")
        assert d["bad_data"] == 2
        assert d["truncated"] == 1
        assert d["bad_crc"] == 1
        assert d["non_finite"] == 2
        assert d["wrong_target"] == 1
        assert d["rejected_setpoint"] == 1
        assert vehicle.failure is None
        client.drain()
        assert (await client.recv("HEARTBEAT", 2.0)).base_mode & 128  # armed and alive
        assert vehicle.simulation.autopilot.offboard_setpoint is None  # nothing bad got through


async def test_rx_impairment_drops_are_counted() -> None:
    from sim_bridge.mavlink.impairments import ImpairmentConfig

    async with vehicle_with_client(rx_impairment=ImpairmentConfig(loss=1.0)) as (v, client):
        with pytest.raises(TimeoutError):
            await client.command(400, 1, timeout_s=0.3)
        await until(lambda: v.stats.drops["rx_impairment"] == 1, what="the drop counted")
        assert not v.simulation.autopilot.armed


# ---------------------------------------------------------------- signing


@pytest.mark.parametrize(
    ("mode", "client_key", "acked", "reason"),
    [
        (SigningMode.STRICT, KEY, True, None),
        (SigningMode.STRICT, None, False, "unsigned"),
        (SigningMode.STRICT, bytes(32), False, "bad_signature"),
        (SigningMode.ALLOW_UNSIGNED, None, True, None),
        (SigningMode.ALLOW_UNSIGNED, bytes(32), False, "bad_signature"),
    ],
    ids=["strict-right-key", "strict-unsigned", "strict-wrong-key", "allow-unsigned",
         "allow-wrong-key"],
)
async def test_signing_per_link(
    mode: SigningMode, client_key: bytes | None, acked: bool, reason: str | None
) -> None:
    signing = SigningConfig.for_mode(KEY, mode)
    async with vehicle_with_client(client_key=KEY if acked and client_key else client_key,
                                   signing=signing) as (vehicle, client):
        hb = await client.recv("HEARTBEAT")
        if client_key == KEY:
            assert hb._signed  # the vehicle signs what it sends
        if acked:
            assert await client.command(400, 1) == ACCEPTED
        else:
            for _ in range(3):
                with pytest.raises(TimeoutError):
                    await client.command(400, 1, timeout_s=0.2)
            assert vehicle.stats.drops[reason] == 3
            assert not vehicle.simulation.autopilot.armed


# ---------------------------------------------------------------- lockstep


async def test_lockstep_advances_one_period_per_setpoint() -> None:
    # (a stall of 30 s: no pause a loaded machine puts between two setpoints lets it free run)
    async with vehicle_with_client(lockstep=True, lockstep_dt_s=0.02, lockstep_stall_s=30.0,
                                   speed=2.0) as (vehicle, client):
        # free run before any setpoint: arming and take-off work
        assert await client.command(400, 1) == ACCEPTED
        assert await client.command(22) == ACCEPTED
        assert await client.command(511, sid.LOCAL_POSITION_NED, 20_000) == ACCEPTED
        await until(lambda: vehicle.simulation.autopilot.mode == "AUTO.LOITER",
                    what="the hold after take-off")
        sp = client.mav.set_position_target_local_ned_encode(
            0, 1, 1, 1, 0x9F8, 0.0, 0.0, -2.5, 0, 0, 0, 0, 0, 0, 0.0, 0)
        client.send(sp)
        await until(lambda: vehicle.stats.lockstep_steps == 1, what="the first lockstep step")
        t0 = vehicle.simulation.t_s
        # held now: everything the vehicle sent, the first step's telemetry included, arrives
        await until(lambda: client.counts["LOCAL_POSITION_NED"]
                    == vehicle.stats.tx["LOCAL_POSITION_NED"], what="the first step's telemetry")
        # WHEN a controller answers each LOCAL_POSITION_NED with one setpoint, 100 times
        for k in range(100):
            client.drain()
            client.send(sp)
            lp = await client.recv("LOCAL_POSITION_NED", 2.0)
            # the burst holds the telemetry that fell due in this period, stamped when it did
            assert t0 + 0.02 * k < lp.time_boot_ms / 1000.0 <= t0 + 0.02 * (k + 1) + 1e-6
            if k >= 1:
                # once re-phased, the sample is the state at the end of the step: the instant the
                # setpoint answering it takes effect (no dead time in the loop)
                assert lp.time_boot_ms / 1000.0 == pytest.approx(t0 + 0.02 * (k + 1), abs=1.1e-3)
            if k == 50:
                await asyncio.sleep(0.1)  # a slow controller: time waits for it
        # THEN simulated time advanced exactly 100 periods, whatever the wall clock did
        assert vehicle.simulation.t_s == pytest.approx(t0 + 2.0, abs=1e-6)
        assert vehicle.stats.lockstep_steps == 101


async def test_lockstep_free_runs_again_when_setpoints_stop() -> None:
    async with vehicle_with_client(lockstep=True, lockstep_stall_s=0.3,
                                   speed=2.0) as (vehicle, client):
        # GIVEN one lockstep step
        client.send(client.mav.set_attitude_target_encode(0, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0))
        await until(lambda: vehicle.stats.lockstep_steps == 1, what="the lockstep step")
        t1 = vehicle.simulation.t_s
        # WHEN no setpoint follows for lockstep_stall_s, THEN the simulation runs on by itself
        await until(lambda: vehicle.simulation.t_s > t1 + 0.5, what="the free run")
        assert vehicle.stats.lockstep_steps == 1


async def test_tx_impairments_delay_duplicate_and_black_out() -> None:
    from sim_bridge.mavlink.impairments import ImpairmentConfig

    # GIVEN 150 ms latency and every datagram duplicated on the way out
    slow = ImpairmentConfig(latency_s=0.15, duplicate=1.0)
    async with vehicle_with_client(tx_impairment=slow) as (_, client):
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        assert await client.command(400, 1) == ACCEPTED
        # THEN the ACK took at least the latency, and arrives twice
        assert loop.time() - t0 >= 0.15
        await client.recv("COMMAND_ACK", 1.0, command=400)
    # GIVEN an outage from 0 to 0.6 s after the link opened: nothing gets out, then it recovers
    async with MavClient() as client:
        link = LinkConfig(f"udpout://127.0.0.1:{client.port}", "offboard", "onboard",
                          tx_impairment=ImpairmentConfig(outages_s=((0.0, 0.6),)))
        t_before_open = time.monotonic()
        async with SimVehicle(VehicleConfig(links=(link,))):
            await client.recv("HEARTBEAT", 5.0)
            # the first datagram came after the outage (the link opened after t_before_open)
            first_rx = client.received[0][0]
            assert first_rx - t_before_open >= 0.6


async def _lockstep_flight() -> tuple[float, list[float]]:
    """Fly 150 lockstep periods with commands at fixed steps; return (t_s, final state)."""
    async with vehicle_with_client(lockstep=True, lockstep_free_run=False) as (vehicle, client):
        assert await client.command(511, sid.LOCAL_POSITION_NED, 20_000) == ACCEPTED
        sp = client.mav.set_position_target_local_ned_encode(
            0, 1, 1, 1, 0x9F8, 1.0, 0.0, -2.0, 0, 0, 0, 0, 0, 0, 0.0, 0)
        for k in range(150):
            if k == 5:
                assert await client.command(400, 1) == ACCEPTED
            if k == 60:  # 1.2 s of setpoint stream: PX4 takes OFFBOARD now
                assert await client.command(176, 129, 6, 0) == ACCEPTED
            client.drain()
            client.send(sp)
            await client.recv("LOCAL_POSITION_NED", 2.0)
        return vehicle.simulation.t_s, [float(v) for v in vehicle.simulation.state]


async def test_lockstep_without_free_run_is_reproducible_bit_for_bit() -> None:
    t1, x1 = await _lockstep_flight()
    t2, x2 = await _lockstep_flight()
    assert t1 == t2 == pytest.approx(3.0, abs=1e-9)
    assert x1 == x2  # exactly the same flight
    assert x1[2] < -0.5 and x1[0] > 0.1  # and it did fly: up (NED -z) and north


class _DivergingSimulation(Simulation):
    """A simulation whose plant fails (raises) once past ``at_s`` of simulated time."""

    def __init__(self, at_s: float) -> None:
        super().__init__()
        self.at_s = at_s

    def step(self) -> Any:
        if self.t_s > self.at_s:
            raise FloatingPointError("plant diverged")
        return super().step()


async def test_a_simulation_failure_is_recorded_and_stops_heartbeats() -> None:
    # GIVEN a vehicle pacing a simulation that fails after 0.3 s
    async with vehicle_with_client(simulation=_DivergingSimulation(0.3)) as (vehicle, client):
        # WHEN it fails THEN the failure is recorded and the heartbeats stop
        await until(lambda: vehicle.failure is not None, what="the simulation failure")
        assert isinstance(vehicle.failure, FloatingPointError)
        client.drain()
        with pytest.raises(TimeoutError):
            await client.recv("HEARTBEAT", 1.2)
    # leaving the context closed the links cleanly despite the failure
