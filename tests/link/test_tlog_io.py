"""tlog records at the byte level (``link.tlog_io``): written, walked, scanned, damaged."""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink

from pmpc_offboard.link import message_ids
from pmpc_offboard.link.signing import SigningConfig, SigningState
from pmpc_offboard.link.tlog_io import (
    MAGIC_V2,
    frame_length,
    frame_msg_id,
    iter_records,
    last_record_unix_s,
    record_pair_at,
    scan_tlog,
    tlog_record,
)

T0_US = 1_700_000_000_000_000


def _frames() -> list[bytes]:
    """Return three MAVLink 2 frames: a heartbeat, a position, a signed attitude quaternion."""
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    out = [bytes(mavlink.MAVLink_heartbeat_message(2, 12, 129, 6 << 16, 4, 3).pack(mav))]
    mav.seq += 1
    out.append(bytes(mavlink.MAVLink_local_position_ned_message(10, 1, 2, -3, 0, 0, 0).pack(mav)))
    mav.seq += 1
    SigningState(SigningConfig(bytes(range(32))), timestamp=1).attach(mav)
    out.append(bytes(mavlink.MAVLink_attitude_quaternion_message(
        20, 1, 0, 0, 0, 0, 0, 0, [0, 0, 0, 0]).pack(mav)))
    return out


def _tlog(frames: list[bytes]) -> bytes:
    return b"".join(tlog_record(T0_US + 100_000 * i, f) for i, f in enumerate(frames))


def test_records_round_trip_with_their_lengths_ids_and_stamps() -> None:
    frames = _frames()
    data = _tlog(frames)
    assert [frame_length(f, 0) for f in frames] == [len(f) for f in frames]
    assert frames[2][0] == MAGIC_V2 and frame_length(frames[2], 0) == len(frames[2])  # signed
    assert [frame_msg_id(f, 0) for f in frames] == [
        message_ids.HEARTBEAT, message_ids.LOCAL_POSITION_NED, message_ids.ATTITUDE_QUATERNION]
    assert list(iter_records(data)) == [(T0_US + 100_000 * i, f) for i, f in enumerate(frames)]
    assert last_record_unix_s(data) == (T0_US + 200_000) * 1e-6
    # a record cut short ends the walk; an empty log has no last record
    assert [ts for ts, _ in iter_records(data[:-3])] == [T0_US, T0_US + 100_000]
    assert math.isnan(last_record_unix_s(b""))
    assert record_pair_at(data, 0) and not record_pair_at(data, 1)


def test_scan_keeps_the_wanted_messages_and_counts_damage_in_every_frame() -> None:
    frames = _frames()
    data = bytearray(_tlog(frames))
    scan = scan_tlog(bytes(data), {message_ids.LOCAL_POSITION_NED})
    assert scan.frames_total == 3 and scan.frames_skipped == 0
    assert [(ts, m.get_type()) for ts, m in scan.messages] == [
        (T0_US + 100_000, "LOCAL_POSITION_NED")]
    # GIVEN the heartbeat's payload damaged and the file cut in its last record
    data[8 + 12] ^= 0xFF
    scan = scan_tlog(bytes(data[:-4]))
    # THEN the bad CRC is counted although nothing is wanted, and the cut tail is reported
    assert scan.bad_crc == 1 and scan.messages == []
    assert scan.truncated_tail == 8 + len(frames[2]) - 4
