"""The offboard side: the link receive path under fuzzed bytes and frames."""

from __future__ import annotations

import asyncio

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pmpc_offboard.link.px4 import Px4Client
from pmpc_offboard.link.transport import DropReason, MavlinkLink, SigningConfig, parse_uri
from pmpc_offboard.reliability.fuzz import MALFORMED, TELEMETRY_KINDS, FrameFuzzer, FrameKind
from tests.waiting import until


def _link() -> MavlinkLink:
    # never opened: feed() is the receive path without a socket (transport.py)
    return MavlinkLink(parse_uri("udpin://127.0.0.1:0"))


def _autopilot_fuzzer(seed: int = 0) -> FrameFuzzer:
    return FrameFuzzer(seed, src_system=1, src_component=1, target_system=255)


@given(st.binary(min_size=0, max_size=600))
@settings(max_examples=300, deadline=None, suppress_health_check=list(HealthCheck))
def test_random_datagrams_never_raise_and_never_leave_a_partial_frame(data):
    link = _link()
    n = link.feed(data, datagram=True)
    # every valid frame is counted, and a datagram that holds none is counted as dropped
    assert n == link.stats.frames_in
    assert n > 0 or not data or link.stats.dropped > 0
    assert link._reader.buffered == 0
    # a good frame right after any garbage datagram is still parsed
    good = _autopilot_fuzzer().valid_telemetry_frame()
    assert link.feed(good, datagram=True) == 1


@given(st.integers(0, 2**32 - 1), st.sampled_from(MALFORMED))
@settings(max_examples=300, deadline=None, suppress_health_check=list(HealthCheck))
def test_malformed_frames_are_dropped_and_counted(seed, kind):
    link = _link()
    fz = _autopilot_fuzzer(seed)
    data = fz.make(kind, telemetry=True)
    assert data is not None
    before = sum(link.stats.drops.values())
    assert link.feed(data, datagram=True) == 0
    assert sum(link.stats.drops.values()) > before


async def test_bad_telemetry_reaches_nothing_and_every_drop_has_a_reason():
    # GIVEN the Px4Client over an unopened link, fed 3,000 fuzzed telemetry datagrams
    link = _link()
    client = Px4Client(link)
    fz = _autopilot_fuzzer(7)
    accepted = 0
    by_kind: dict[FrameKind, int] = {}
    for kind, data in fz.stream(3000, TELEMETRY_KINDS, telemetry=True):
        by_kind[kind] = by_kind.get(kind, 0) + 1
        link.feed(data, datagram=True)
        while (msg := link.recv_nowait()) is not None:
            if client.handle(msg) is not None:
                accepted += 1
    # THEN none is accepted as telemetry
    assert accepted == 0
    # AND every datagram was dropped, each with a reason (a datagram may hold >1 bad frame)
    assert sum(link.stats.drops.values()) >= 3000
    d = link.stats.drops
    assert d[DropReason.FOREIGN_SOURCE] > 0 and d[DropReason.NON_FINITE] > 0
    assert d[DropReason.BAD_CRC] > 0 and d[DropReason.TRUNCATED] > 0
    assert d[DropReason.OUT_OF_RANGE] + d[DropReason.NON_FINITE] >= by_kind[FrameKind.OUT_OF_RANGE]
    # AND the client still accepts good telemetry afterwards
    link.feed(_autopilot_fuzzer(8).valid_telemetry_frame(), datagram=True)
    msg = link.recv_nowait()
    assert msg is not None and client.handle(msg) is not None


async def test_duplicated_and_reordered_telemetry_is_dropped():
    link = _link()
    client = Px4Client(link)
    fz = _autopilot_fuzzer(1)
    from pymavlink.dialects.v20 import common as mavlink

    frames = [fz.pack(mavlink.MAVLink_local_position_ned_message(t, 0, 0, -1, 0, 0, 0))
              for t in (1000, 1020, 1040)]
    out = []
    for data in (frames[0], frames[1], frames[1], frames[0], frames[2]):
        link.feed(data, datagram=True)
        msg = link.recv_nowait()
        assert msg is not None
        out.append(client.handle(msg) is not None)
    assert out == [True, True, False, False, True]
    assert link.stats.drops[DropReason.DUPLICATE] == 1
    assert link.stats.drops[DropReason.REORDERED] == 1


@pytest.mark.integration
async def test_an_intruder_frame_does_not_steal_the_udpin_peer():
    # GIVEN a udpin link that answers only system 1 (what Px4Client sets for its target)
    link = MavlinkLink(parse_uri("udpin://127.0.0.1:0"))
    link.peer_system = 1
    await link.open()
    loop = asyncio.get_running_loop()
    try:
        assert link.local_address is not None
        port = link.local_address[1]
        vehicle, _ = await loop.create_datagram_endpoint(asyncio.DatagramProtocol,
                                                         local_addr=("127.0.0.1", 0))
        intruder, _ = await loop.create_datagram_endpoint(asyncio.DatagramProtocol,
                                                          local_addr=("127.0.0.1", 0))
        try:
            good = _autopilot_fuzzer().valid_telemetry_frame()
            vehicle.sendto(good, ("127.0.0.1", port))
            await until(lambda: link.stats.bytes_in == len(good), what="the vehicle's frame")
            v_addr = vehicle.get_extra_info("sockname")
            assert tuple(link.peer) == tuple(v_addr)
            bad = FrameFuzzer(2, src_system=42).wrong_source()
            intruder.sendto(bad, ("127.0.0.1", port))
            await until(lambda: link.stats.bytes_in == len(good) + len(bad),
                        what="the intruder's frame")
            assert tuple(link.peer) == tuple(v_addr)
        finally:
            vehicle.close()
            intruder.close()
    finally:
        link.close()


@given(st.integers(0, 2**32 - 1), st.booleans())
@settings(max_examples=200, deadline=None, suppress_health_check=list(HealthCheck))
def test_forged_signatures_are_well_framed_frames_of_the_sender_that_a_signed_link_drops(
    seed, telemetry
):
    # GIVEN a forged frame of the autopilot (or of the controller) with the victim's link id
    sender = (1, 1) if telemetry else (255, 190)
    fz = FrameFuzzer(seed, src_system=sender[0], src_component=sender[1], target_system=1)
    frame = fz.forged_signature(telemetry=telemetry, link_id=3, now=350_000_000_000)
    # THEN it is a well-formed signed frame of that sender: an unsigned link accepts it...
    plain = _link()
    assert plain.feed(frame, datagram=True) == 1
    msg = plain.recv_nowait()
    assert (msg.get_srcSystem(), msg.get_srcComponent()) == sender
    assert frame[2] & 1 and frame[-13] == 3
    # ...and a signed link drops it as a bad signature, whatever its timestamp
    signed = MavlinkLink(parse_uri("udpin://127.0.0.1:0"), signing=SigningConfig(bytes(32)))
    assert signed.feed(frame, datagram=True) == 0
    assert signed.stats.drops == {DropReason.BAD_SIGNATURE: 1}
