"""Unchecked test frames (``link.raw_frames``): any value reaches the wire, under any sender."""

from __future__ import annotations

import math

from pmpc_offboard.link import raw_frames as rf
from pmpc_offboard.link.signing import Check, SigningConfig, SigningState, frame_is_signed

KEY = bytes(range(32))


def test_packer_numbers_frames_under_its_sender_ids_and_wraps() -> None:
    p = rf.FramePacker(42, 7)
    hb = rf.heartbeat(6, 8, 0, 0, 4)
    frames = [p.pack(hb) for _ in range(257)]
    assert [f[4] for f in frames[:3]] == [0, 1, 2] and frames[256][4] == 0 and p.seq == 1
    assert all((f[5], f[6]) == (42, 7) for f in frames)
    msg = p.decode(frames[0])
    assert msg.get_type() == "HEARTBEAT" and msg.get_srcSystem() == 42


def test_non_finite_and_out_of_range_fields_are_packed_as_given() -> None:
    p = rf.FramePacker(255, 190)
    sp = p.decode(p.pack(rf.set_attitude_target(1, 1, 1, 0b111, [math.nan, 0, 0, 0],
                                                0.0, 0.0, 0.0, math.inf)))
    assert math.isnan(sp.q[0]) and sp.thrust == math.inf
    pos = p.decode(p.pack(rf.set_position_target_local_ned(
        2, 1, 1, rf.MAV_FRAME_LOCAL_NED, 0b1101_1111_1110, 50.0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)))
    assert pos.x == 50.0 and pos.coordinate_frame == rf.MAV_FRAME_LOCAL_NED
    cmd = p.decode(p.pack(rf.command_long(1, 1, rf.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0.0,
                                          21196.0, 0, 0, 0, 0, 0)))
    assert (cmd.command, cmd.param2) == (rf.MAV_CMD_COMPONENT_ARM_DISARM, 21196.0)
    q = p.decode(p.pack(rf.attitude_quaternion(3, 5.0, 0, 0, 0, 0, 0, 0)))
    assert q.q1 == 5.0


def test_sign_with_signs_what_is_packed_from_then_on() -> None:
    p = rf.FramePacker(1, 1)
    unsigned = p.pack(rf.timesync(0, 5))
    p.sign_with(SigningState(SigningConfig(KEY), timestamp=1000))
    signed = p.pack(rf.timesync(0, 6))
    assert not frame_is_signed(unsigned) and frame_is_signed(signed)
    # a receiver with the key (and the same clock) verifies it; one with another key does not
    assert SigningState(SigningConfig(KEY), timestamp=1000).check(signed) is Check.SIGNED
    assert SigningState(SigningConfig(bytes(32)), timestamp=1000).check(signed) \
        is Check.BAD_SIGNATURE
