"""The receive path shared by the daemon's link and the simulator: bytes in, checked messages out.

One keyless, robust pymavlink parser per byte stream (garbage, bad CRCs and truncated datagrams
become counted drops, never exceptions), then, on a signed link, :class:`SigningState.check` on
each decoded frame *as it is handed out*: a consumer that changes the key while handling one
message (SETUP_SIGNING) has the next frame checked with the new key.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterator
from typing import Any, NamedTuple

from pymavlink.dialects.v20 import common as mavlink

from pmpc_offboard.link.drops import DropReason
from pmpc_offboard.link.signing import Check, SigningState

__all__ = ["FrameReader", "Received", "classify_bad_data"]

_log = logging.getLogger(__name__)


class Received(NamedTuple):
    """One accepted message and how its signature checked (None: the link does not sign)."""

    msg: Any
    check: Check | None


def classify_bad_data(reason: str) -> DropReason:
    """Return the drop reason of a pymavlink ``BAD_DATA`` pseudo-message's ``reason`` text."""
    r = reason.lower()
    if "crc" in r:
        return DropReason.BAD_CRC
    if "length" in r or "bad message of type" in r:
        return DropReason.BAD_LENGTH
    if "incompat" in r:
        return DropReason.BAD_HEADER
    return DropReason.BAD_DATA


class FrameReader:
    """Parse one byte stream into accepted messages; count every drop through ``count_drop``.

    ``signing`` may be shared by several readers of one link (one per simulator peer): replay
    protection is per link, as PX4 keeps it per MAVLink channel.
    """

    def __init__(self, signing: SigningState | None, count_drop: Callable[[str], None],
                 name: str = "") -> None:
        self.signing = signing
        self._count = count_drop
        self._name = name
        self._mav = mavlink.MAVLink(None)
        self._mav.robust_parsing = True

    @property
    def buffered(self) -> int:
        """Return the number of bytes of an incomplete frame waiting for more data."""
        return int(self._mav.buf_len())

    def reset(self) -> None:
        """Forget any partial frame (resynchronise on the next byte)."""
        self._mav.buf = bytearray()
        self._mav.buf_index = 0
        self._mav.expected_length = mavlink.HEADER_LEN_V1 + 2

    def read(self, data: bytes, *, datagram: bool) -> Iterator[Received]:
        """Yield the accepted messages of ``data``, checking each signature when it is reached.

        ``datagram=True``: ``data`` holds whole frames, so a trailing partial frame is counted
        ``truncated`` and discarded (it must not swallow the start of the next datagram).
        """
        try:
            msgs = self._mav.parse_buffer(data) or []
        except Exception as exc:  # robust parsing should never raise; never let it kill the loop
            _log.warning("%s: parser raised %r; resynchronising", self._name, exc)
            self._count(DropReason.BAD_DATA)
            self.reset()
            msgs = []
        if datagram and self._mav.buf_len() > 0:
            self._count(DropReason.TRUNCATED)
            self.reset()
        for msg in msgs:
            msg_id = msg.get_msgId()
            if msg_id == mavlink.MAVLINK_MSG_ID_BAD_DATA:
                self._count(classify_bad_data(str(getattr(msg, "reason", ""))))
                continue
            if isinstance(msg, mavlink.MAVLink_unknown):
                self._count(DropReason.UNKNOWN_MESSAGE)
                continue
            check: Check | None = None
            if self.signing is not None:
                check = self.signing.check(msg.get_msgbuf())
                if not check.accepted:
                    self._count(str(check))
                    continue
                msg._signed = check is Check.SIGNED  # pymavlink's flag, as this check decided
            yield Received(msg, check)
