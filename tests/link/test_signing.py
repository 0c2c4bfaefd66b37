"""MAVLink 2 signing (``pmpc_offboard.link.signing``) and the daemon's link: verify first."""

from __future__ import annotations

import asyncio
import os
import socket
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink

from pmpc_offboard.errors import ConfigError
from pmpc_offboard.link.signing import (
    DROP_CHECKS,
    MAX_STREAMS,
    NEW_STREAM_WINDOW,
    Check,
    SigningConfig,
    SigningMode,
    SigningState,
    frame_is_signed,
    key_from_text,
    load_key,
)
from pmpc_offboard.link.transport import DropReason, MavlinkLink, open_link, parse_uri

KEY = bytes(range(32))
OTHER = bytes(range(1, 33))
#: a fixed signing clock (10 µs units since 2015-01-01): tests never read the wall clock for it
T0 = 350_000_000_000
MINUTE = 6_000_000


class Sender:
    """One MAVLink stream (link id, sysid, compid) whose signing clock the test sets."""

    def __init__(self, key: bytes | None, *, sysid: int = 1, compid: int = 1, link_id: int = 0,
                 timestamp: int = T0) -> None:
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.state: SigningState | None = None
        if key is not None:
            self.state = SigningState(SigningConfig(key, link_id=link_id), timestamp=timestamp)
            self.state.attach(self.mav)

    @property
    def clock(self) -> int:
        """Return the timestamp the next frame will carry."""
        assert self.state is not None
        return self.state.timestamp

    def at(self, timestamp: int) -> Sender:
        """Set the timestamp of the next frame."""
        assert self.state is not None
        self.mav.signing.timestamp = timestamp
        return self

    def pack(self, msg: Any) -> bytes:
        data = bytes(msg.pack(self.mav))
        self.mav.seq = (self.mav.seq + 1) % 256
        return data

    def position(self, i: int = 0) -> bytes:
        return self.pack(mavlink.MAVLink_local_position_ned_message(i, float(i), 0, -1, 0, 0, 0))

    def heartbeat(self) -> bytes:
        return self.pack(mavlink.MAVLink_heartbeat_message(2, 12, 129, 6 << 16, 4, 3))


def strict_link(**kw: Any) -> MavlinkLink:
    return MavlinkLink(parse_uri("udpin://127.0.0.1:0"), signing=SigningConfig(KEY, **kw))


def drain(link: MavlinkLink) -> list[Any]:
    out = []
    while (m := link.recv_nowait()) is not None:
        out.append(m)
    return out


# ---------------------------------------------------------------- the check itself


@pytest.mark.parametrize(
    ("policy", "sender_key", "expected"),
    [
        (SigningMode.STRICT, KEY, Check.SIGNED),
        (SigningMode.STRICT, OTHER, Check.BAD_SIGNATURE),
        (SigningMode.STRICT, None, Check.UNSIGNED),
        (SigningMode.ALLOW_UNSIGNED, None, Check.UNSIGNED_ALLOWED),
        (SigningMode.ALLOW_UNSIGNED, KEY, Check.SIGNED),
        (SigningMode.ALLOW_UNSIGNED, OTHER, Check.BAD_SIGNATURE),  # allowing unsigned != forged
    ],
    ids=["strict-good", "strict-wrong", "strict-unsigned", "allow-unsigned", "allow-good",
         "allow-wrong"],
)
def test_policies(policy: SigningMode, sender_key: bytes | None, expected: Check) -> None:
    state = SigningState(SigningConfig.for_mode(KEY, policy), timestamp=T0)
    assert state.check(Sender(sender_key).heartbeat()) is expected
    assert state.counts == {expected: 1}


def test_chosen_message_ids_pass_unsigned_but_never_admit_a_peer() -> None:
    state = SigningState(SigningConfig(KEY, allow_unsigned=frozenset({0})), timestamp=T0)
    plain = Sender(None)
    assert state.check(plain.heartbeat()) is Check.UNSIGNED_ALLOWED
    assert state.check(plain.position()) is Check.UNSIGNED
    assert not state.admits_peer(Check.UNSIGNED_ALLOWED)
    assert state.admits_peer(Check.SIGNED)
    open_state = SigningState(SigningConfig(KEY, allow_unsigned=True), timestamp=T0)
    assert open_state.admits_peer(Check.UNSIGNED_ALLOWED)


def _frame_dropped_for(reason: str, link: MavlinkLink, genuine: Sender) -> bytes:
    """Return a frame ``link`` must drop for ``reason`` (genuine preparation frames are fed)."""
    assert link.signing is not None
    if reason == "unsigned":
        return Sender(None).position(7)
    if reason == "bad_signature":  # the genuine stream's ids, a later timestamp, the wrong key
        return Sender(OTHER).at(genuine.clock + MINUTE).position(7)
    if reason == "replay":  # a verbatim copy of a frame already accepted
        frame = genuine.position(2)
        assert link.feed(frame, datagram=True) == 1
        drain(link)
        return frame
    if reason == "old_timestamp":  # a stream never seen, more than a minute behind the link
        return Sender(KEY, compid=55).at(link.signing.timestamp - NEW_STREAM_WINDOW - 1).position()
    assert reason == "too_many_streams"  # genuine streams fill the table, then one more
    comp = 100
    while len(link.signing.streams) < MAX_STREAMS:
        assert link.feed(Sender(KEY, compid=comp, timestamp=genuine.clock).position(),
                         datagram=True) == 1
        comp += 1
    drain(link)
    return Sender(KEY, compid=comp, timestamp=genuine.clock).position()


@pytest.mark.parametrize("reason", [str(c) for c in DROP_CHECKS])
def test_every_signing_drop_changes_nothing_and_is_counted_under_its_own_reason(
    reason: str,
) -> None:
    # GIVEN a strict link and a genuine vehicle stream it has accepted
    link = strict_link()
    assert link.signing is not None
    genuine = Sender(KEY, timestamp=link.signing.timestamp)
    assert link.feed(genuine.position(1), datagram=True) == 1
    drain(link)
    frame = _frame_dropped_for(reason, link, genuine)
    before = (link.signing.streams, link.signing.timestamp, link.stats.frames_in,
              dict(link.stats.drops))
    # WHEN the frame arrives
    assert link.feed(frame, datagram=True) == 0
    # THEN nothing was queued or recorded, and it is counted under its own reason only
    assert drain(link) == []
    assert (link.signing.streams, link.signing.timestamp, link.stats.frames_in) == before[:3]
    assert link.stats.drops == {**before[3], reason: 1}
    assert link.signing.summary()["drops"] == {str(c): int(c == reason) for c in DROP_CHECKS}
    assert link._admitting_systems == set()
    # AND the genuine stream goes on as if nothing had happened
    assert link.feed(genuine.position(3), datagram=True) == 1


def test_a_forged_future_frame_does_not_lock_out_the_genuine_sender() -> None:
    # GIVEN a strict daemon link that has accepted three genuine vehicle frames
    link = strict_link()
    assert link.signing is not None
    clock = link.signing.timestamp
    vehicle = Sender(KEY, sysid=1, compid=1, link_id=0, timestamp=clock)
    for i in range(3):
        assert link.feed(vehicle.position(i), datagram=True) == 1
    # WHEN an attacker sends one HEARTBEAT with the vehicle's link id, sysid and compid (all in
    # clear on the wire), a timestamp 60 s ahead and the wrong key
    forged = Sender(OTHER, sysid=1, compid=1, link_id=0).at(vehicle.clock + MINUTE)
    assert link.feed(forged.heartbeat(), datagram=True) == 0
    # THEN every genuine frame after it is still accepted, and the link's clock did not jump
    accepted = sum(link.feed(vehicle.position(i), datagram=True) for i in range(3, 103))
    assert accepted == 100
    assert len(drain(link)) == 103
    assert link.stats.drops == {DropReason.BAD_SIGNATURE: 1}
    assert link.signing.timestamp < clock + MINUTE


def test_the_first_frame_of_a_new_stream_may_be_at_most_a_minute_old() -> None:
    state = SigningState(SigningConfig(KEY), timestamp=T0)
    assert state.check(Sender(KEY, compid=1).at(T0 - NEW_STREAM_WINDOW).position()) is Check.SIGNED
    assert state.check(Sender(KEY, compid=2).at(T0 - NEW_STREAM_WINDOW - 1).position()) \
        is Check.OLD_TIMESTAMP
    # a verified frame from a sender whose clock is ahead moves the link's clock with it
    assert state.check(Sender(KEY, compid=3).at(T0 + 5 * MINUTE).position()) is Check.SIGNED
    assert state.timestamp == T0 + 5 * MINUTE


def test_outgoing_frames_carry_the_link_id_and_the_clock_and_verify() -> None:
    out = SigningState(SigningConfig(KEY, link_id=7), timestamp=T0)
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
    out.attach(mav)
    frame = bytes(mavlink.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3).pack(mav))
    assert frame_is_signed(frame) and frame[-13] == 7
    assert int.from_bytes(frame[-12:-6], "little") == T0
    assert out.timestamp == T0 + 1  # every signed frame moves the clock on
    assert SigningState(SigningConfig(KEY), timestamp=T0).check(frame) is Check.SIGNED
    assert SigningState(SigningConfig(OTHER), timestamp=T0).check(frame) is Check.BAD_SIGNATURE


def test_a_new_key_is_used_from_the_next_frame_both_ways() -> None:
    state = SigningState(SigningConfig(KEY), timestamp=T0)
    old = Sender(KEY, timestamp=T0)
    assert state.check(old.position(1)) is Check.SIGNED
    state.install_key(OTHER, T0 + MINUTE)
    assert state.timestamp == T0 + MINUTE
    assert state.check(old.position(2)) is Check.BAD_SIGNATURE
    assert state.check(Sender(OTHER, timestamp=T0 + 10).position(3)) is Check.SIGNED
    mav = mavlink.MAVLink(None)
    state.attach(mav)
    frame = bytes(mavlink.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3).pack(mav))
    assert SigningState(SigningConfig(OTHER), timestamp=T0).check(frame) is Check.SIGNED
    assert "hidden" in repr(state) and OTHER.hex() not in repr(state)


def test_the_daemon_link_never_takes_a_key_from_the_wire_nor_records_it() -> None:
    seen: list[bytes] = []
    link = MavlinkLink(parse_uri("udpin://127.0.0.1:0"), signing=SigningConfig(KEY),
                       frame_hook=lambda _d, frame, _t: seen.append(frame))
    assert link.signing is not None
    vehicle = Sender(KEY, timestamp=link.signing.timestamp)
    setup = vehicle.pack(mavlink.MAVLink_setup_signing_message(1, 191, list(OTHER), T0))
    assert link.feed(setup, datagram=True) == 0
    assert link.stats.drops == {DropReason.SETUP_SIGNING: 1}
    assert seen == [] and drain(link) == []
    assert link.feed(vehicle.position(1), datagram=True) == 1  # still the old key


# ---------------------------------------------------------------- keys


def test_key_sources_and_the_key_is_never_shown(tmp_path: Path,
                                               monkeypatch: pytest.MonkeyPatch) -> None:
    raw = tmp_path / "raw.key"
    raw.write_bytes(KEY)
    raw.chmod(0o600)
    assert load_key(raw) == KEY
    hexf = tmp_path / "hex.key"
    hexf.write_text(KEY.hex() + "\n")
    hexf.chmod(0o400)
    assert load_key(hexf) == KEY
    phrase = tmp_path / "phrase.key"
    phrase.write_text("correct horse battery staple\n")
    phrase.chmod(0o600)
    cfg = SigningConfig.from_file(phrase, link_id=3)
    assert cfg.key == key_from_text("correct horse battery staple") and cfg.link_id == 3
    assert cfg.key.hex() not in repr(cfg) and "hidden" in repr(cfg)
    monkeypatch.setenv("PMPC_TEST_KEY", KEY.hex())
    assert SigningConfig.from_env("PMPC_TEST_KEY").key == KEY
    monkeypatch.delenv("PMPC_TEST_KEY")
    with pytest.raises(ConfigError, match="PMPC_TEST_KEY"):
        SigningConfig.from_env("PMPC_TEST_KEY")
    with pytest.raises(ConfigError, match="32 bytes"):
        SigningConfig(b"short")
    with pytest.raises(ConfigError, match="empty"):
        key_from_text("  \n")
    with pytest.raises(ConfigError, match="no signing key"):
        load_key()


@pytest.mark.parametrize("mode", [0o644, 0o640, 0o604])
def test_a_key_file_others_may_read_is_refused(tmp_path: Path, mode: int) -> None:
    key = tmp_path / "k"
    key.write_bytes(KEY)
    os.chmod(key, mode)
    with pytest.raises(ConfigError, match=f"mode {mode:04o}.*chmod 600"):
        load_key(key)
    with pytest.raises(ConfigError, match="chmod 600"):
        SigningConfig.from_file(key)
    with pytest.raises(ConfigError, match="No such file"):
        load_key(tmp_path / "missing")


# ---------------------------------------------------------------- peers of a strict udpin link


async def _wait(cond: Callable[[], bool], timeout_s: float = 5.0) -> None:
    """Return once ``cond()`` holds (polled as the loop runs); TimeoutError after ``timeout_s``."""
    async with asyncio.timeout(timeout_s):
        while not cond():  # noqa: ASYNC110 - the condition is a counter of the link, no event
            await asyncio.sleep(0.005)


async def test_a_strict_udpin_link_admits_only_a_verified_sender_as_its_peer() -> None:
    # GIVEN a strict udpin link that lets HEARTBEAT through unsigned (as PX4 does)
    link = await open_link("udpin://127.0.0.1:0", signing=SigningConfig(
        KEY, allow_unsigned=frozenset({mavlink.MAVLINK_MSG_ID_HEARTBEAT})))
    assert link.local_address is not None and link.signing is not None
    intruder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    owner = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        intruder.bind(("127.0.0.1", 0))
        owner.bind(("127.0.0.1", 0))
        # WHEN an unsigned HEARTBEAT arrives (accepted: it is on the list) and a forged frame
        intruder.sendto(Sender(None).heartbeat(), link.local_address)
        intruder.sendto(Sender(OTHER).at(link.signing.timestamp).position(), link.local_address)
        await _wait(lambda: link.stats.frames_in == 1 and link.stats.dropped == 1)
        # THEN neither made the intruder the peer: nothing can be sent to it
        assert link.peer is None and not link.connected
        assert not link.send(mavlink.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3))
        # WHEN the owner's signed frame arrives, THEN it is the peer
        owner.sendto(Sender(KEY, timestamp=link.signing.timestamp).position(), link.local_address)
        await _wait(lambda: link.peer is not None)
        assert link.peer == owner.getsockname()
    finally:
        intruder.close()
        owner.close()
        link.close()
