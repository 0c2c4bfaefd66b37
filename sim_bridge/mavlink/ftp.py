"""MAVLink FTP, refused at once: every request gets its NAK (or, for a reset, its ACK) now.

The simulator serves no files. PX4 runs a full MAVLink FTP server; a client that asks this vehicle
for a file (MAVProxy's parameter download ``@PARAM/param.pck``, QGroundControl's component
metadata) must learn that at once and fall back, instead of waiting for its FTP timeout. So:
ResetSessions is acknowledged (there are none), reads of a path answer FileNotFound, writes
FileProtected, operations on a session InvalidSession, anything else UnknownCommand — the error
codes of the MAVLink FTP specification, in a reply that echoes the request's session and opcode
with sequence number + 1, as a server must. Pure: payload bytes in, payload bytes out.
"""

from __future__ import annotations

import struct
from typing import Final

#: FILE_TRANSFER_PROTOCOL.payload length.
PAYLOAD_LEN: Final = 251
#: seq, session, opcode, size, req_opcode, burst_complete, padding, offset
_HEADER: Final = struct.Struct("<HBBBBBBI")

# opcodes
TERMINATE_SESSION, RESET_SESSIONS, LIST_DIRECTORY, OPEN_FILE_RO, READ_FILE = 1, 2, 3, 4, 5
CREATE_FILE, WRITE_FILE, REMOVE_FILE, CREATE_DIRECTORY, REMOVE_DIRECTORY = 6, 7, 8, 9, 10
OPEN_FILE_WO, TRUNCATE_FILE, RENAME, CALC_FILE_CRC32, BURST_READ_FILE = 11, 12, 13, 14, 15
ACK, NAK = 128, 129

# error codes
ERR_INVALID_SESSION: Final = 4
ERR_UNKNOWN_COMMAND: Final = 7
ERR_FILE_PROTECTED: Final = 9
ERR_FILE_NOT_FOUND: Final = 10

_PATH_READS: Final = frozenset({LIST_DIRECTORY, OPEN_FILE_RO, CALC_FILE_CRC32})
_PATH_WRITES: Final = frozenset({CREATE_FILE, REMOVE_FILE, CREATE_DIRECTORY, REMOVE_DIRECTORY,
                                 OPEN_FILE_WO, TRUNCATE_FILE, RENAME})
_SESSION_OPS: Final = frozenset({TERMINATE_SESSION, READ_FILE, WRITE_FILE, BURST_READ_FILE})


def reply(payload: bytes | bytearray | list[int]) -> bytes | None:
    """Return the reply payload (251 bytes) to a request payload; None for ACK/NAK or runts."""
    data = bytes(payload)
    if len(data) < _HEADER.size:
        return None
    seq, session, opcode, _size, _req, _burst, _pad, _offset = _HEADER.unpack_from(data)
    if opcode in (ACK, NAK):
        return None
    if opcode == RESET_SESSIONS:
        return _frame(seq, session, ACK, opcode, b"")
    if opcode in _PATH_READS:
        err = ERR_FILE_NOT_FOUND
    elif opcode in _PATH_WRITES:
        err = ERR_FILE_PROTECTED
    elif opcode in _SESSION_OPS:
        err = ERR_INVALID_SESSION
    else:
        err = ERR_UNKNOWN_COMMAND
    return _frame(seq, session, NAK, opcode, bytes([err]))


def _frame(seq: int, session: int, opcode: int, req_opcode: int, body: bytes) -> bytes:
    head = _HEADER.pack((seq + 1) & 0xFFFF, session, opcode, len(body), req_opcode, 0, 0, 0)
    return (head + body).ljust(PAYLOAD_LEN, b"\x00")


__all__ = ["PAYLOAD_LEN", "reply"]
