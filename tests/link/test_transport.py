"""Tests of pmpc_offboard.link.transport: URIs, loopback links, robust parsing, signing, hooks."""

from __future__ import annotations

import asyncio
import os
import random
import socket

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from pmpc_offboard.errors import ConfigError, LinkError
from pmpc_offboard.link.transport import (
    DEFAULT_URI,
    DropReason,
    Endpoint,
    LinkClosed,
    MavlinkLink,
    SigningConfig,
    open_link,
    parse_uri,
)
from tests.waiting import until

KEY = bytes(range(32))


def encoder(sysid: int = 1, compid: int = 1) -> mavlink.MAVLink:
    return mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)


def frame(mav: mavlink.MAVLink, i: int = 0) -> bytes:
    msg = mavlink.MAVLink_local_position_ned_message(i, float(i), 2.0, -3.0, 0.1, 0.2, 0.3)
    buf = bytes(msg.pack(mav))
    mav.seq = (mav.seq + 1) % 256
    return buf


def hb_frame(mav: mavlink.MAVLink) -> bytes:
    buf = bytes(mavlink.MAVLink_heartbeat_message(2, 12, 1, 0, 3, 3).pack(mav))
    mav.seq = (mav.seq + 1) % 256
    return buf


def parse_all(data: bytes, key: bytes | None = None) -> list:
    rx = mavlink.MAVLink(None)
    rx.robust_parsing = True
    if key is not None:
        rx.signing.secret_key = key
    return [m for m in (rx.parse_buffer(data) or []) if m.get_type() != "BAD_DATA"]


def drain(link: MavlinkLink) -> list:
    out = []
    while (m := link.recv_nowait()) is not None:
        out.append(m)
    return out


# -- URIs -------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("uri", "expected"),
    [
        (DEFAULT_URI, Endpoint("udpin", host="0.0.0.0", port=14540)),
        ("udpout://127.0.0.1:14580", Endpoint("udpout", host="127.0.0.1", port=14580)),
        ("tcpin://0.0.0.0:5760", Endpoint("tcpin", host="0.0.0.0", port=5760)),
        ("tcpout://localhost:5760", Endpoint("tcpout", host="localhost", port=5760)),
        ("udpin://[::1]:14540", Endpoint("udpin", host="::1", port=14540)),
        ("serial:///dev/ttyACM0:921600", Endpoint("serial", device="/dev/ttyACM0", baud=921600)),
        ("serial:///dev/ttyUSB0", Endpoint("serial", device="/dev/ttyUSB0", baud=57600)),
    ],
)
def test_parse_uri_accepts_the_mavsdk_spellings(uri: str, expected: Endpoint) -> None:
    ep = parse_uri(uri)
    assert ep == expected
    assert parse_uri(ep.uri) == ep


@pytest.mark.parametrize(
    ("uri", "needle"),
    [
        ("udpin://:14540", "0.0.0.0"),
        ("tcpout://:5760", "127.0.0.1"),
        ("14540", "no scheme"),
        ("udp://0.0.0.0:14540", "unknown scheme"),
        ("udpin://0.0.0.0", "missing ':PORT'"),
        ("udpin://0.0.0.0:99999", "out of range"),
        ("udpout://127.0.0.1:0", "out of range"),
        ("udpin://0.0.0.0:abc", "not a number"),
        ("serial://ttyACM0:921600", "absolute path"),
        ("serial:///dev/ttyACM0:123", "not supported"),
        ("serial:///dev/ttyACM0:fast", "not a number"),
    ],
)
def test_parse_uri_refuses_bad_uris_with_a_clear_message(uri: str, needle: str) -> None:
    with pytest.raises(LinkError, match=needle.replace(".", r"\.").replace("(", r"\(")):
        parse_uri(uri)


def test_a_bad_uri_is_a_usage_error_and_a_link_error() -> None:
    # the CLI maps ConfigError to exit status 2; callers that expect LinkError still catch it
    with pytest.raises(ConfigError, match="unknown scheme"):
        parse_uri("udp://0.0.0.0:14540")
    with pytest.raises(LinkError, match=r"\?bind= is only for udpout"):
        parse_uri("udpin://0.0.0.0:14540?bind=14580")
    with pytest.raises(LinkError, match="not supported here"):
        parse_uri("serial:///dev/ttyACM0", ("udpin", "udpout", "tcpin"))


async def test_udpout_sends_from_the_bind_port(raw_udp: socket.socket) -> None:
    host, port = raw_udp.getsockname()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        bind = s.getsockname()[1]
    ep = parse_uri(f"udpout://{host}:{port}?bind={bind}")
    assert ep.bind_port == bind and parse_uri(ep.uri) == ep
    async with MavlinkLink(ep) as link:
        assert link.local_address == ("127.0.0.1", bind)
        link.send(mavlink.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3))
        _, src = await asyncio.to_thread(raw_udp.recvfrom, 2048)
    assert src[1] == bind


# -- UDP --------------------------------------------------------------------------------------
@pytest.fixture
def raw_udp() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(2.0)
    yield s
    s.close()


async def test_udpin_receives_and_replies_to_the_last_valid_peer(raw_udp: socket.socket) -> None:
    # GIVEN a udpin link on an ephemeral port and a vehicle socket
    async with MavlinkLink(parse_uri("udpin://127.0.0.1:0")) as link:
        assert link.local_address is not None
        addr = link.local_address
        veh = encoder()
        # WHEN nothing was received yet, THEN a send has nowhere to go and is counted
        assert not link.send(mavlink.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3))
        assert link.stats.drops[DropReason.NOT_CONNECTED] == 1
        # WHEN garbage arrives from another socket, THEN it does not become the peer
        other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        other.bind(("127.0.0.1", 0))
        other.sendto(b"\x01\x02\x03garbage", addr)
        raw_udp.sendto(frame(veh, 7), addr)
        msg = await link.recv(timeout_s=2.0)
        assert msg.get_type() == "LOCAL_POSITION_NED" and msg.time_boot_ms == 7
        await until(lambda: link.stats.drops[DropReason.BAD_DATA] >= 1, what="the garbage dropped")
        assert link.peer == raw_udp.getsockname()
        other.close()
        # THEN a reply goes to the vehicle socket, from the link's sysid/compid
        assert link.send(mavlink.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3))
        data, _ = await asyncio.to_thread(raw_udp.recvfrom, 2048)
        (hb,) = parse_all(data)
        assert hb.get_type() == "HEARTBEAT"
        assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 191)
        assert link.stats.frames_out == 1 and link.stats.frames_in == 1


async def test_udpout_sends_to_the_address_and_receives_its_replies(
    raw_udp: socket.socket,
) -> None:
    host, port = raw_udp.getsockname()
    async with await open_link(f"udpout://{host}:{port}", src_system=42, src_component=7) as link:
        assert link.connected
        assert link.send(mavlink.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3))
        data, peer = await asyncio.to_thread(raw_udp.recvfrom, 2048)
        (hb,) = parse_all(data)
        assert (hb.get_srcSystem(), hb.get_srcComponent()) == (42, 7)
        raw_udp.sendto(frame(encoder(), 3), peer)
        msg = await link.recv(timeout_s=2.0)
        assert msg.time_boot_ms == 3


async def test_open_refuses_a_port_in_use(raw_udp: socket.socket) -> None:
    _, port = raw_udp.getsockname()
    with pytest.raises(LinkError, match="cannot open"):
        await open_link(f"udpin://127.0.0.1:{port}")


# -- robust parsing (no sockets: feed bytes) --------------------------------------------------
def test_garbage_bad_crc_truncated_and_unknown_frames_are_counted_not_raised() -> None:
    link = MavlinkLink(parse_uri("udpin://127.0.0.1:0"))
    veh = encoder()
    good = frame(veh, 1)
    bad_crc = bytearray(frame(veh, 2))
    bad_crc[12] ^= 0xFF  # payload byte: CRC no longer matches
    truncated = frame(veh, 3)[:-5]
    unknown = bytearray(frame(veh, 4))
    unknown[7] = 0xEE  # message id 238 + high bytes: not in the common dialect

    assert link.feed(b"\x00\x11\x22random", datagram=True) == 0
    assert link.feed(bytes(bad_crc), datagram=True) == 0
    assert link.feed(truncated, datagram=True) == 0
    assert link.feed(good, datagram=True) == 1  # the truncated tail did not swallow it
    assert link.feed(bytes(unknown), datagram=True) == 0

    s = link.stats
    assert s.drops[DropReason.BAD_DATA] == 1
    assert s.drops[DropReason.TRUNCATED] == 1
    assert s.drops[DropReason.BAD_CRC] == 1
    assert s.drops[DropReason.UNKNOWN_MESSAGE] == 1
    assert s.frames_in == 1
    assert [m.time_boot_ms for m in drain(link)] == [1]


def test_stream_parsing_resynchronises_and_handles_split_frames() -> None:
    # GIVEN a byte stream of frames with garbage in between, cut at random points
    rng = random.Random(5)
    veh = encoder()
    stream = bytearray()
    for i in range(50):
        stream += bytes(rng.randrange(256) for _ in range(rng.randrange(0, 4)))
        stream += frame(veh, i)
    link = MavlinkLink(parse_uri("tcpin://127.0.0.1:0"), queue_size=1000)
    pos = 0
    while pos < len(stream):
        n = rng.randrange(1, 40)
        link.feed(bytes(stream[pos:pos + n]))
        pos += n
    got = [m.time_boot_ms for m in drain(link)]
    # THEN nearly every frame survives (a garbage 0xFD/0xFE can eat at most a frame or so)
    assert len(got) >= 45
    assert got == sorted(got)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.one_of(st.binary(max_size=80), st.integers(0, 255)), max_size=30),
       st.booleans())
def test_fuzz_any_bytes_never_raise_and_every_valid_frame_is_counted(
    chunks: list, dgram: bool
) -> None:
    link = MavlinkLink(parse_uri("udpin://127.0.0.1:0"), queue_size=10_000)
    veh = encoder()
    n_valid = n_bytes = 0
    for c in chunks:
        data = frame(veh, c) if isinstance(c, int) else c
        n_bytes += len(data)
        n_valid += link.feed(data, datagram=dgram)
    assert link.stats.frames_in == n_valid == len(drain(link))
    assert link.stats.bytes_in == n_bytes
    if dgram:  # whole datagrams: every valid frame gets through whatever came before
        assert n_valid == sum(isinstance(c, int) for c in chunks)


def test_bit_flipped_frames_are_never_delivered_corrupted() -> None:
    rng = random.Random(11)
    veh = encoder()
    link = MavlinkLink(parse_uri("udpin://127.0.0.1:0"), queue_size=10_000)
    for i in range(300):
        f = bytearray(frame(veh, i))
        bit = rng.randrange(len(f) * 8)
        f[bit // 8] ^= 1 << (bit % 8)
        link.feed(bytes(f), datagram=True)
    for m in drain(link):  # a flip may leave a valid frame only in the header's seq/sys fields
        assert m.y == 2.0 and m.z == -3.0
    assert link.stats.dropped >= 250


def test_full_queue_drops_new_frames_and_counts_them() -> None:
    link = MavlinkLink(parse_uri("udpin://127.0.0.1:0"), queue_size=2)
    veh = encoder()
    for i in range(5):
        link.feed(frame(veh, i), datagram=True)
    assert link.stats.drops[DropReason.QUEUE_FULL] == 3
    assert [m.time_boot_ms for m in drain(link)] == [0, 1]


# -- signing (the checks: tests/link/test_signing.py) -------------------------------------------
async def test_outgoing_frames_are_signed_and_verify_with_the_key(raw_udp: socket.socket) -> None:
    host, port = raw_udp.getsockname()
    async with await open_link(f"udpout://{host}:{port}", signing=SigningConfig(KEY)) as link:
        link.send(mavlink.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3))
        data, _ = await asyncio.to_thread(raw_udp.recvfrom, 2048)
    assert data[2] & mavlink.MAVLINK_IFLAG_SIGNED
    assert len(parse_all(data, key=KEY)) == 1
    assert parse_all(data, key=bytes(32)) == []


# -- hooks, TCP, serial, close ----------------------------------------------------------------
async def test_frame_hook_sees_every_valid_frame_in_and_out(raw_udp: socket.socket) -> None:
    seen: list[tuple[str, bytes, int]] = []
    async with MavlinkLink(parse_uri("udpin://127.0.0.1:0"),
                           frame_hook=lambda d, b, t: seen.append((d, b, t))) as link:
        assert link.local_address is not None
        f = frame(encoder(), 5)
        raw_udp.sendto(b"junk" + f, link.local_address)
        await link.recv(timeout_s=2.0)
        link.send(mavlink.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3))
        out, _ = await asyncio.to_thread(raw_udp.recvfrom, 2048)
    assert [(d, b) for d, b, _ in seen] == [("in", f), ("out", out)]
    assert all(isinstance(t, int) and t > 1_600_000_000_000_000 for _, _, t in seen)


async def test_tcpin_and_tcpout_exchange_frames_both_ways() -> None:
    async with MavlinkLink(parse_uri("tcpin://127.0.0.1:0"), src_system=1,
                           src_component=1) as server:
        assert server.local_address is not None
        _, port = server.local_address
        async with await open_link(f"tcpout://127.0.0.1:{port}") as client:
            assert client.send(mavlink.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3))
            m = await server.recv(timeout_s=2.0)
            assert m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 191
            assert server.connected
            assert server.send(mavlink.MAVLink_local_position_ned_message(9, 1, 2, 3, 0, 0, 0))
            m2 = await client.recv(timeout_s=2.0)
            assert m2.time_boot_ms == 9 and m2.get_srcComponent() == 1


async def test_tcpout_refused_raises_link_error() -> None:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()  # nothing listens there now
    with pytest.raises(LinkError, match="cannot open"):
        await open_link(f"tcpout://127.0.0.1:{port}")


async def test_serial_link_over_a_pty_pair() -> None:
    master, slave = os.openpty()
    try:
        path = os.ttyname(slave)
        async with await open_link(f"serial://{path}:921600") as link:
            os.write(master, b"\xff\x00" + frame(encoder(), 4))
            m = await link.recv(timeout_s=2.0)
            assert m.time_boot_ms == 4
            assert link.send(mavlink.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3))
            data = await asyncio.to_thread(os.read, master, 2048)
            assert parse_all(data)[0].get_type() == "HEARTBEAT"
    finally:
        os.close(master)
        os.close(slave)


async def test_close_ends_receivers_and_refuses_sends() -> None:
    link = await open_link("udpin://127.0.0.1:0")
    waiter = asyncio.create_task(link.recv())
    await asyncio.sleep(0)
    link.close()
    with pytest.raises(LinkClosed):
        await waiter
    assert [m async for m in link] == []
    assert not link.send(mavlink.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3))
    assert link.stats.drops[DropReason.CLOSED] == 1
    with pytest.raises(TimeoutError):
        await MavlinkLink(parse_uri("udpin://127.0.0.1:0")).recv(timeout_s=0.01)


async def test_udp_flood_of_mixed_garbage_and_frames_is_survived_and_counted(
    raw_udp: socket.socket,
) -> None:
    # GIVEN a small receive queue and a flood of 3000 datagrams, a third of them garbage
    rng = random.Random(3)
    veh = encoder()
    async with MavlinkLink(parse_uri("udpin://127.0.0.1:0"), queue_size=64) as link:
        assert link.local_address is not None
        sent_valid = 0
        for i in range(3000):
            if i % 3 == 0:
                raw_udp.sendto(bytes(rng.randrange(256) for _ in range(40)), link.local_address)
            else:
                raw_udp.sendto(frame(veh, i), link.local_address)
                sent_valid += 1
            if i % 200 == 0:
                await asyncio.sleep(0)
        s = link.stats
        await until(lambda: s.drops[DropReason.QUEUE_FULL] > 0, what="the receive queue full")
        # THEN the link is alive, the queue stayed bounded, every frame is either queued or counted
        assert s.frames_in > 0 and s.drops[DropReason.QUEUE_FULL] > 0
        assert s.frames_in == len(drain(link)) + s.drops[DropReason.QUEUE_FULL]
        assert s.frames_in <= sent_valid
        # AND a frame sent after the flood still arrives (behind what is left of the flood)
        raw_udp.sendto(frame(veh, 99_999), link.local_address)
        while (m := await link.recv(timeout_s=5.0)).time_boot_ms != 99_999:
            assert m.time_boot_ms < 3000


async def test_tcpout_link_closes_when_the_server_goes_away() -> None:
    server = MavlinkLink(parse_uri("tcpin://127.0.0.1:0"))
    await server.open()
    assert server.local_address is not None
    client = await open_link(f"tcpout://127.0.0.1:{server.local_address[1]}")
    client.send(mavlink.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3))
    await server.recv(timeout_s=2.0)
    server.close()
    with pytest.raises(LinkClosed):
        await client.recv(timeout_s=2.0)
    assert client.closed
