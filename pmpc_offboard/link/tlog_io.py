"""MAVLink telemetry logs (``.tlog``) at the byte level: records written, walked and decoded.

A tlog is a sequence of records: an 8-byte big-endian receive time stamp (µs since the Unix
epoch) followed by one MAVLink 1 (magic 0xFE) or MAVLink 2 (magic 0xFD) frame — the format
pymavlink's ``mavlogfile``, MAVExplorer and QGroundControl read. :func:`scan_tlog` walks the
records itself rather than through ``mavutil`` (which picks its parser from the file *name*):
frames are framed by their length byte, every frame of a known message id is decoded (CRC
checked by pymavlink) and the wanted ones kept, and garbage is skipped by resynchronising on the
next record whose time stamp is plausible. Corrupt frames (bad CRC, impossible length, garbage
runs) are counted, never fatal.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Collection, Iterator
from typing import Any, Final

#: First byte of a MAVLink 1 / MAVLink 2 frame.
MAGIC_V1: Final = 0xFE
MAGIC_V2: Final = 0xFD
#: [µs] a resynchronisation candidate's time stamp must be within 1 h of the last record's.
PLAUSIBLE_TS_JUMP_US: Final = 3_600_000_000

_STAMP = struct.Struct(">Q")


def tlog_record(t_unix_us: int, frame: bytes) -> bytes:
    """Return one tlog record: ``t_unix_us`` [µs since the Unix epoch] + the frame's bytes."""
    return _STAMP.pack(int(t_unix_us)) + bytes(frame)


def frame_length(data: bytes, i: int) -> int:
    """Return the length of the MAVLink frame starting at ``i`` (0 if no magic there)."""
    magic = data[i]
    if magic == MAGIC_V1:
        return 6 + data[i + 1] + 2
    if magic == MAGIC_V2:
        signed = data[i + 2] & 0x01
        return 10 + data[i + 1] + 2 + (13 if signed else 0)
    return 0


def frame_msg_id(data: bytes, i: int) -> int:
    """Return the message id of the frame at ``i``."""
    if data[i] == MAGIC_V1:
        return data[i + 5]
    return data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)


def record_pair_at(data: bytes, j: int) -> bool:
    """Return True if a tlog record starts at ``j`` and another right after it (or EOF)."""
    n = len(data)
    if j + 8 + 3 > n or data[j + 8] not in (MAGIC_V1, MAGIC_V2):
        return False
    nxt = j + 8 + frame_length(data, j + 8)
    if nxt + 9 > n:
        return True  # the file ends with this record or inside it (a truncated tlog)
    if data[nxt + 8] not in (MAGIC_V1, MAGIC_V2):
        return False
    (t0,) = _STAMP.unpack_from(data, j)
    (t1,) = _STAMP.unpack_from(data, nxt)
    return abs(t1 - t0) < PLAUSIBLE_TS_JUMP_US


def iter_records(data: bytes) -> Iterator[tuple[int, bytes]]:
    """Yield (time stamp µs, frame bytes) of the complete records of well-formed tlog bytes.

    Stops at the first byte that does not start a record or at a record cut short (no
    resynchronisation: :func:`scan_tlog` is the reader for damaged files).
    """
    i, n = 0, len(data)
    while i + 11 <= n:
        flen = frame_length(data, i + 8)
        if flen == 0 or i + 8 + flen > n:
            return
        (ts,) = _STAMP.unpack_from(data, i)
        yield ts, bytes(data[i + 8 : i + 8 + flen])
        i += 8 + flen


def last_record_unix_s(data: bytes) -> float:
    """Return the time stamp [s since the Unix epoch] of the last complete record (NaN: none)."""
    last = math.nan
    for ts, _ in iter_records(data):
        last = ts * 1e-6
    return last


class TlogScan:
    """The wanted messages of a tlog, decoded, with counts of what was skipped."""

    def __init__(self) -> None:
        self.messages: list[tuple[int, Any]] = []  # (receive time µs, decoded message)
        self.frames_total = 0
        self.bad_crc = 0
        self.garbage_runs = 0
        self.garbage_bytes = 0
        self.truncated_tail = 0  # bytes of an incomplete last record
        self.unknown_ids = 0  # frames of message ids outside the dialect (skipped, not corrupt)

    @property
    def frames_skipped(self) -> int:
        """Return the number of corrupt frames and garbage runs skipped."""
        return self.bad_crc + self.garbage_runs


def scan_tlog(data: bytes, wanted: Collection[int] = ()) -> TlogScan:
    """Return the decoded messages with ids in ``wanted`` of tlog bytes, and the skip counts.

    Every frame of a known message id is CRC-checked whether wanted or not, so a scan with
    nothing wanted still counts the corrupt frames (see the module docstring).
    """
    from pymavlink.dialects.v20 import ardupilotmega as mavlink  # common + ArduPilot, v1 + v2

    keep = frozenset(wanted)
    mav = mavlink.MAVLink(None)
    mav.robust_parsing = True
    known = frozenset(mavlink.mavlink_map)
    scan = TlogScan()
    n = len(data)
    i = 0
    last_ts: int | None = None
    unpack_ts = _STAMP.unpack_from

    def plausible(j: int) -> bool:
        if j + 8 + 3 > n or data[j + 8] not in (MAGIC_V1, MAGIC_V2):
            return False
        (ts,) = unpack_ts(data, j)
        if last_ts is not None:
            return abs(ts - last_ts) < PLAUSIBLE_TS_JUMP_US
        # No time reference yet (start of file, or a file that starts mid-record): confirm by
        # the next record, which must also start with a magic and a close time stamp.
        return record_pair_at(data, j)

    while i + 8 < n:
        flen = frame_length(data, i + 8) if i + 8 + 3 <= n else 0
        if flen == 0 or not plausible(i):
            # Garbage: resynchronise on the next record that looks like one.
            j = i + 1
            while j + 8 < n and not plausible(j):
                j += 1
            scan.garbage_runs += 1
            scan.garbage_bytes += j - i
            i = j
            continue
        end = i + 8 + flen
        if end > n:
            scan.truncated_tail = n - i
            break
        (ts,) = unpack_ts(data, i)
        scan.frames_total += 1
        mid = frame_msg_id(data, i + 8)
        if mid not in known:
            scan.unknown_ids += 1  # another dialect's message: not corrupt, just not ours
        else:
            # Every known frame is CRC-checked (decoded), so corrupt frames are counted even
            # when they are of a type the caller does not use.
            try:
                msg = mav.decode(bytearray(data[i + 8 : end]))
            except Exception:  # pymavlink raises MAVError / struct.error on corrupt frames
                scan.bad_crc += 1
                # A wrong length byte also fails the CRC: go on at the end of the frame only
                # if a record starts there, else resynchronise from the next byte.
                if end + 8 < n and plausible(end):
                    last_ts = ts
                    i = end
                else:
                    i += 1
                continue
            if mid in keep:
                scan.messages.append((ts, msg))
        last_ts = ts
        i = end
    return scan
