"""Unit tests of the front end's helpers: URIs, params, streams, impairments."""

from __future__ import annotations

import asyncio
import math

import pytest

from pmpc_offboard.errors import ConfigError, InputError
from pmpc_offboard.link.uri import Endpoint
from sim_bridge.core.param_store import ParamStore, ParamType, decode_wire, encode_wire
from sim_bridge.mavlink import streams as sid
from sim_bridge.mavlink.impairments import Impairment, ImpairmentConfig
from sim_bridge.mavlink.links import make_link, parse_link_uri
from sim_bridge.mavlink.streams import StreamScheduler
from tests.waiting import until

# ---------------------------------------------------------------- URIs


@pytest.mark.parametrize(
    ("uri", "expected"),
    [
        ("udpin://127.0.0.1:14540", Endpoint("udpin", "127.0.0.1", 14540)),
        ("udpout://127.0.0.1:14540?bind=14580",
         Endpoint("udpout", "127.0.0.1", 14540, bind_port=14580)),
        ("tcpin://127.0.0.1:0", Endpoint("tcpin", "127.0.0.1", 0)),
    ],
)
def test_parse_link_uri_accepts_px4_style_uris(uri: str, expected: Endpoint) -> None:
    assert parse_link_uri(uri) == expected
    assert parse_link_uri(str(expected)) == expected


@pytest.mark.parametrize(
    "uri",
    ["127.0.0.1:14540", "serial:///dev/tty", "udpin://127.0.0.1", "udpout://127.0.0.1:0",
     "udpin://127.0.0.1:99999", "udpout://127.0.0.1:5?bind=x"],
)
def test_parse_link_uri_rejects_bad_uris(uri: str) -> None:
    with pytest.raises(ConfigError, match="link URI"):
        parse_link_uri(uri)


async def test_udpin_replies_to_whoever_talks() -> None:
    # GIVEN a udpin link on an ephemeral port that echoes to the sender
    got: list[tuple[tuple[str, int], bytes]] = []
    link = make_link("udpin://127.0.0.1:0", lambda peer, data: got.append((peer, data)))
    await link.open()
    loop = asyncio.get_running_loop()
    replies: asyncio.Queue[bytes] = asyncio.Queue()

    class Client(asyncio.DatagramProtocol):
        def datagram_received(self, data: bytes, addr: object) -> None:
            replies.put_nowait(data)

    transport, _ = await loop.create_datagram_endpoint(Client, local_addr=("127.0.0.1", 0))
    try:
        # WHEN a client sends one datagram
        transport.sendto(b"hello", link.local_address)
        await until(lambda: got, what="the datagram")
        # THEN the link saw it with the client's address, and can answer that address
        peer, data = got[0]
        assert data == b"hello"
        assert peer == transport.get_extra_info("sockname")[:2]
        link.send(peer, b"back")
        assert await asyncio.wait_for(replies.get(), 2.0) == b"back"
        assert link.rx_bytes == 5 and link.tx_bytes == 4
    finally:
        transport.close()
        await link.close()


async def test_tcpin_peer_per_connection() -> None:
    got: list[tuple[tuple[str, int], bytes]] = []
    link = make_link("tcpin://127.0.0.1:0", lambda peer, data: got.append((peer, data)))
    await link.open()
    try:
        reader, writer = await asyncio.open_connection(*link.local_address)
        writer.write(b"abc")
        await writer.drain()
        await until(lambda: got, what="the bytes")
        assert got[0][1] == b"abc" and got[0][0][0] == "tcp"
        link.send(got[0][0], b"xyz")
        assert await asyncio.wait_for(reader.readexactly(3), 2.0) == b"xyz"
        writer.close()
        await writer.wait_closed()
    finally:
        await link.close()


# ---------------------------------------------------------------- params


def test_int_params_travel_bytewise_like_px4() -> None:
    # GIVEN PX4's bytewise INT32 encoding
    wire = encode_wire(4, ParamType.INT32)
    # THEN the float carries the int's bytes (not the value 4.0) and decodes back exactly
    assert wire != 4.0
    assert decode_wire(wire, ParamType.INT32) == 4
    assert decode_wire(encode_wire(0.35, ParamType.REAL32), ParamType.REAL32) == pytest.approx(0.35)


def test_param_store_orders_types_and_refuses_bad_sets() -> None:
    changes: list[tuple[str, float | int]] = []
    store = ParamStore({"MPC_XY_P": 0.95, "COM_OBL_RC_ACT": 2, "COM_OF_LOSS_T": 1.0},
                       on_change=lambda n, v: changes.append((n, v)))
    assert store.names == ["COM_OBL_RC_ACT", "COM_OF_LOSS_T", "MPC_XY_P"]
    assert store.type_of("COM_OBL_RC_ACT") is ParamType.INT32
    assert store.type_of("COM_OF_LOSS_T") is ParamType.REAL32
    assert store.set("COM_OF_LOSS_T", 2.5) and store.get("COM_OF_LOSS_T") == 2.5
    assert not store.set("COM_OF_LOSS_T", math.nan)
    assert not store.set("NOPE", 1.0)
    assert changes == [("COM_OF_LOSS_T", 2.5)]
    with pytest.raises(InputError, match="X" * 17):
        ParamStore({"X" * 17: 1.0})


def test_param_store_rolls_back_when_consumer_refuses() -> None:
    def refuse(name: str, value: float | int) -> None:
        raise InputError("no")

    store = ParamStore({"A": 1.0}, on_change=refuse)
    assert not store.set("A", 2.0)
    assert store.get("A") == 1.0


# ---------------------------------------------------------------- streams


def test_stream_scheduler_rates_are_exact_in_sim_time() -> None:
    # GIVEN a peer with default rates, stepped at 1 ms for 10 s of simulated time
    sched = StreamScheduler({sid.HEARTBEAT: 1.0, sid.ATTITUDE: 50.0})
    # WHEN LOCAL_POSITION_NED is asked at 40 Hz (25000 µs) and ATTITUDE disabled (-1)
    assert sched.set_interval_us(sid.LOCAL_POSITION_NED, 25_000, 0.0)
    assert sched.set_interval_us(sid.ATTITUDE, -1, 0.0)
    counts: dict[int, int] = {}
    for k in range(10_000):
        for m in sched.due(k * 1e-3):
            counts[m] = counts.get(m, 0) + 1
    # THEN the counts match the rates exactly and the disabled stream is silent
    assert counts.get(sid.LOCAL_POSITION_NED) == 400
    assert counts.get(sid.HEARTBEAT) == 10
    assert sid.ATTITUDE not in counts
    # AND interval 0 restores the default
    assert sched.set_interval_us(sid.ATTITUDE, 0, 10.0)
    assert sched.rate_hz(sid.ATTITUDE) == pytest.approx(50.0)
    assert not sched.set_interval_us(9999, 1000, 10.0)


def test_stream_scheduler_next_due_and_no_burst_after_stall() -> None:
    sched = StreamScheduler({sid.ATTITUDE: 10.0}, t_s=0.0)
    assert sched.next_due_s() == 0.0
    assert sched.due(0.0) == [sid.ATTITUDE]
    assert sched.next_due_s() == pytest.approx(0.1)
    assert sched.due(5.0) == [sid.ATTITUDE]  # a 5 s stall: one send, not 50
    assert sched.due(5.0) == []
    assert sched.next_due_s() == pytest.approx(5.1)


# ---------------------------------------------------------------- impairments


def test_impairments_are_seeded_and_do_what_they_say() -> None:
    cfg = ImpairmentConfig(loss=0.2, latency_s=0.05, jitter_s=0.01, duplicate=0.1,
                           outages_s=((1.0, 2.0),))
    a, b = Impairment(cfg, seed=3), Impairment(cfg, seed=3)
    runs_a = [a.delays(0.5) for _ in range(2000)]
    runs_b = [b.delays(0.5) for _ in range(2000)]
    assert runs_a == runs_b  # deterministic
    lost = sum(1 for r in runs_a if not r)
    assert 0.17 < lost / 2000 < 0.23
    assert 0.07 < sum(1 for r in runs_a if len(r) == 2) / 1600 < 0.13
    assert all(0.05 <= d <= 0.06 for r in runs_a for d in r)
    assert a.delays(1.5) == [] and a.lost_outage == 1
    with pytest.raises(ConfigError, match="loss"):
        ImpairmentConfig(loss=1.5)
    with pytest.raises(ConfigError, match="outages_s"):
        ImpairmentConfig(outages_s=((2.0, 1.0),))


# ---------------------------------------------------------------- bench (library of tools/)


@pytest.mark.timeout(60)
async def test_bench_reports_pacing_and_cpu_consistently() -> None:
    # The figures themselves (how fast this machine is) are tools/bench_vehicle.py's job; what
    # holds on any machine, however loaded, is checked here.
    import os

    from pmpc_offboard.bench.vehicle import run_bench

    r = await run_bench(duration_s=1.0, speed=1.0)
    assert r.mode == "speed 1" and r.wall_s >= 1.0
    # paced on the wall clock: never ahead of real time but for the backlog (at most 0.5 s)
    # a loaded machine may make up for; it only ever falls behind
    assert 0.0 < r.sim_speed <= 1.0 + (0.5 + 0.05) / r.wall_s
    assert 0.0 < r.cpu_fraction <= os.cpu_count()
    # physics at 1 kHz of simulated time, whatever the wall clock did
    assert r.physics_steps_per_s == pytest.approx(1000.0 * r.sim_speed, rel=0.01)
    assert r.physics_steps_per_cpu_s * r.cpu_fraction == pytest.approx(r.physics_steps_per_s)
    assert r.telemetry_msgs_per_s > 0.0 and r.lockstep_steps_per_s == 0.0
    ls = await run_bench(duration_s=0.5, lockstep=True)
    assert ls.mode == "lockstep" and ls.lockstep_steps_per_s > 0.0
    # each lockstep round trip advances 20 physics steps (0.02 s at 1 kHz); the simulation
    # free runs only when a round trip stalls for 0.5 s, which adds steps
    assert ls.physics_steps_per_s >= 20 * ls.lockstep_steps_per_s * (1 - 1e-9)
    assert ls.physics_steps_per_s == pytest.approx(1000.0 * ls.sim_speed, rel=0.01)
