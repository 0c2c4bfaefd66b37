"""Why the link layer drops a frame or a decoded message: the keys of every drop counter."""

from __future__ import annotations

from enum import StrEnum

__all__ = ["DropReason"]


class DropReason(StrEnum):
    """Why a frame (or a decoded message) was dropped; the key of ``LinkStats.drops``."""

    BAD_DATA = "bad_data"  # bytes that are not a MAVLink frame (bad prefix, garbage)
    BAD_HEADER = "bad_header"  # unknown incompat flags
    BAD_LENGTH = "bad_length"  # payload length inconsistent with the header
    BAD_CRC = "bad_crc"
    TRUNCATED = "truncated"  # a datagram ended inside a frame
    UNKNOWN_MESSAGE = "unknown_message"  # message id not in the common dialect
    # MAVLink 2 signing (pmpc_offboard.link.signing), checked in this order:
    UNSIGNED = "unsigned"  # no signature on a link that requires one
    BAD_SIGNATURE = "bad_signature"  # the signature does not verify with the link's key
    REPLAY = "replay"  # genuine, but not newer than its stream's last frame
    OLD_TIMESTAMP = "old_timestamp"  # genuine first frame of a stream, > 60 s behind our clock
    TOO_MANY_STREAMS = "too_many_streams"  # genuine first frame of a stream, table full
    SETUP_SIGNING = "setup_signing"  # a key sent over the link: the daemon keeps its own
    QUEUE_FULL = "queue_full"  # receiver too slow: new frame dropped
    NOT_CONNECTED = "not_connected"  # send with no peer yet (udpin, tcpin) or after a TCP loss
    SEND_ERROR = "send_error"  # the OS refused the write
    CLOSED = "closed"  # send after close()
    # Counted by the codec / PX4 layers into the same stats:
    NON_FINITE = "non_finite"
    OUT_OF_RANGE = "out_of_range"
    UNSUPPORTED_FRAME = "unsupported_frame"  # e.g. ODOMETRY in a frame the codec does not convert
    FOREIGN_SOURCE = "foreign_source"  # telemetry from a sysid/compid other than the autopilot
    DUPLICATE = "duplicate"  # timestamped telemetry with the same time as the last one
    REORDERED = "reordered"  # timestamped telemetry older than the last one (UDP reordering)
    SUBSCRIBER_FULL = "subscriber_full"
