"""MAVLink 2 signing for the daemon and the simulator: keys, configuration, verify-first checks.

A signed frame ends with a 13-byte block: link id, a 48-bit timestamp (10 µs units since
2015-01-01 UTC) and the first 6 bytes of SHA-256(key ‖ frame up to and including the timestamp).
:class:`SigningState` checks an incoming frame in the order the MAVLink C library (PX4's) uses,
and changes nothing until the frame is proven genuine:

1. unsigned: accepted only if the policy allows it (``unsigned`` otherwise);
2. the signature must verify with the key (``bad_signature``);
3. a known stream (link id, system id, component id) must carry a newer timestamp than its last
   accepted frame (``replay``); a stream never seen must be at most 60 s behind the link's clock
   (``old_timestamp``) and find room in the table of 16 streams (``too_many_streams``);
4. only then are the stream's timestamp and the link's clock (the next outgoing timestamp) moved.

pymavlink's own check records the stream's timestamp *before* it verifies the signature, so one
forged frame with a future timestamp locks the genuine sender out; it is never used for
receiving here: parsers run without a key and :class:`SigningState` checks each decoded frame.
Outgoing frames are signed by pymavlink with this state's key, link id and clock
(:meth:`SigningState.attach`). The key is never logged or shown in a ``repr``.
"""

from __future__ import annotations

import contextlib
import hashlib
import hmac
import os
import stat
import time
from collections import Counter
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import Any, Final

from pymavlink.dialects.v20 import common as mavlink

from pmpc_offboard.errors import ConfigError

__all__ = [
    "DROP_CHECKS",
    "KEY_ENV_VAR",
    "MAX_STREAMS",
    "NEW_STREAM_WINDOW",
    "SETUP_SIGNING_ID",
    "Check",
    "SigningConfig",
    "SigningMode",
    "SigningState",
    "frame_is_signed",
    "key_from_text",
    "load_key",
    "signing_timestamp",
    "signing_timestamp_now",
]

#: Seconds between the Unix epoch and 2015-01-01 00:00 UTC, the MAVLink 2 signing epoch.
SIGNING_EPOCH_UNIX_S: Final = 1_420_070_400
#: [10 µs] how far behind the link's clock the first frame of a new stream may be (60 s).
NEW_STREAM_WINDOW: Final = 6_000_000
#: Streams one link remembers (MAVLINK_MAX_SIGNING_STREAMS of the C library).
MAX_STREAMS: Final = 16
#: MAVLink message id of SETUP_SIGNING (carries a key: never logged or recorded).
SETUP_SIGNING_ID: Final = 256
#: Environment variable the daemon reads its key from when no key file is given.
KEY_ENV_VAR: Final = "PMPC_MAVLINK_KEY"
_MAGIC_V2: Final = 0xFD
_IFLAG_SIGNED: Final = 0x01
_SIGNATURE_LEN: Final = 13
_HEADER_LEN_V2: Final = 10


class SigningMode(StrEnum):
    """Receive policy of a signed link (the simulator's ``--signing`` values)."""

    #: only frames signed with the link's key are accepted
    STRICT = "strict"
    #: unsigned frames are accepted too (MAVSDK cannot sign); badly signed ones never
    ALLOW_UNSIGNED = "allow_unsigned"


class Check(StrEnum):
    """Outcome of :meth:`SigningState.check` for one frame; every value but two is a drop."""

    SIGNED = "signed"  # signature verified, timestamp newer: accepted
    UNSIGNED_ALLOWED = "unsigned_allowed"  # unsigned and the policy accepts it
    UNSIGNED = "unsigned"
    BAD_SIGNATURE = "bad_signature"
    REPLAY = "replay"
    OLD_TIMESTAMP = "old_timestamp"
    TOO_MANY_STREAMS = "too_many_streams"

    @property
    def accepted(self) -> bool:
        """Return True for the two outcomes that let the frame through."""
        return self in (Check.SIGNED, Check.UNSIGNED_ALLOWED)


#: The drop reasons of signing, in the order they are checked.
DROP_CHECKS: Final = (Check.UNSIGNED, Check.BAD_SIGNATURE, Check.REPLAY, Check.OLD_TIMESTAMP,
                      Check.TOO_MANY_STREAMS)


def signing_timestamp(unix_s: float) -> int:
    """Return the MAVLink signing timestamp (10 µs units since 2015-01-01 UTC) of a Unix time."""
    return max(0, int((unix_s - SIGNING_EPOCH_UNIX_S) * 100_000))


def signing_timestamp_now() -> int:
    """Return the signing timestamp of the wall clock now (links start their clock from it)."""
    return signing_timestamp(time.time())


def key_from_text(text: str) -> bytes:
    """Return the 32-byte key of a text: 64 hex digits as is, else SHA-256 of the passphrase.

    The passphrase rule is MAVProxy's ``signing setup``, so keys agree with it.
    """
    s = text.strip()
    if not s:
        raise ConfigError("signing key is empty")
    if len(s) == 64:
        with contextlib.suppress(ValueError):
            return bytes.fromhex(s)
    return hashlib.sha256(s.encode("utf-8")).digest()


def _key_from_file(path: str | os.PathLike[str]) -> bytes:
    name = os.fspath(path)
    try:
        st = os.stat(name)
    except OSError as exc:
        raise ConfigError(f"signing key file {name!r}: {exc.strerror}") from exc
    mode = stat.S_IMODE(st.st_mode)
    if mode & 0o077:
        raise ConfigError(f"signing key file {name!r} is readable by group/others "
                          f"(mode {mode:04o}); chmod 600 it")
    try:
        raw = Path(name).read_bytes()
    except OSError as exc:
        raise ConfigError(f"signing key file {name!r}: {exc.strerror}") from exc
    if len(raw) == 32:
        return raw
    try:
        return key_from_text(raw.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise ConfigError(f"signing key file {name!r}: not 32 raw bytes, 64 hex digits or a "
                          "passphrase") from exc


def load_key(path: str | os.PathLike[str] | None = None, env_var: str | None = None) -> bytes:
    """Return a 32-byte key from a file (mode 0600: raw, hex or passphrase) or an env variable.

    Raise :class:`ConfigError` naming the file or variable when neither gives a usable key.
    """
    if path is not None:
        return _key_from_file(path)
    if env_var is not None:
        text = os.environ.get(env_var)
        if text is None:
            raise ConfigError(f"signing key environment variable {env_var} is not set")
        return key_from_text(text)
    raise ConfigError("no signing key: give a key file or an environment variable")


@dataclass(frozen=True)
class SigningConfig:
    """MAVLink 2 signing of one link: a 32-byte secret key (never shown), link id, policy.

    ``allow_unsigned``: ``False`` drops every unsigned frame (strict), ``True`` accepts them
    (MAVSDK peers cannot sign), or a set of message ids accepted unsigned (e.g. ``{0}``,
    HEARTBEAT). A frame that carries a signature which does not verify is always dropped.
    """

    key: bytes = field(repr=False)
    link_id: int = 0
    sign_outgoing: bool = True
    allow_unsigned: bool | frozenset[int] = False

    def __post_init__(self) -> None:
        if not isinstance(self.key, bytes | bytearray) or len(self.key) != 32:
            raise ConfigError("signing key must be 32 bytes")
        object.__setattr__(self, "key", bytes(self.key))
        if not 0 <= self.link_id <= 255:
            raise ConfigError(f"signing link_id {self.link_id} out of range 0..255")
        if not isinstance(self.allow_unsigned, bool):
            object.__setattr__(self, "allow_unsigned", frozenset(self.allow_unsigned))

    def __repr__(self) -> str:
        return (f"SigningConfig(key=<32 bytes hidden>, link_id={self.link_id}, "
                f"sign_outgoing={self.sign_outgoing}, allow_unsigned={self.allow_unsigned!r})")

    key_from_text = staticmethod(key_from_text)

    @classmethod
    def for_mode(cls, key: bytes, mode: SigningMode | str, **kw: Any) -> SigningConfig:
        """Return a config whose policy is ``mode`` (strict or allow_unsigned)."""
        return cls(key=key, allow_unsigned=SigningMode(mode) is SigningMode.ALLOW_UNSIGNED, **kw)

    @property
    def mode(self) -> SigningMode:
        """Return STRICT unless every unsigned frame is accepted."""
        return SigningMode.ALLOW_UNSIGNED if self.allow_unsigned is True else SigningMode.STRICT

    def accepts_unsigned(self, msg_id: int) -> bool:
        """Return True if an unsigned frame of message ``msg_id`` is accepted."""
        allow = self.allow_unsigned
        return allow if isinstance(allow, bool) else msg_id in allow

    @classmethod
    def from_file(cls, path: str | os.PathLike[str], **kw: Any) -> SigningConfig:
        """Return a config with the key read from a file only its owner may read (0600)."""
        return cls(key=_key_from_file(path), **kw)

    @classmethod
    def from_env(cls, var: str = KEY_ENV_VAR, **kw: Any) -> SigningConfig:
        """Return a config with the key from environment variable ``var`` (hex or passphrase)."""
        return cls(key=load_key(env_var=var), **kw)


def frame_is_signed(frame: bytes | bytearray) -> bool:
    """Return True if a raw frame is MAVLink 2 with the signed incompat flag."""
    return len(frame) >= 3 and frame[0] == _MAGIC_V2 and bool(frame[2] & _IFLAG_SIGNED)


def _msg_id(frame: bytes | bytearray) -> int:
    if frame[0] == _MAGIC_V2:
        return int(frame[7] | (frame[8] << 8) | (frame[9] << 16))
    return int(frame[5])  # MAVLink 1


class SigningState:
    """The signing state of one MAVLink channel: key, stream timestamps, the link's clock.

    ``timestamp`` [10 µs since 2015-01-01] is the next outgoing timestamp and the floor for new
    streams; it starts at the wall clock unless given (tests inject it) and moves forward with
    every frame sent and every *verified* frame received. ``counts`` counts every check outcome.
    """

    def __init__(self, config: SigningConfig, *, timestamp: int | None = None,
                 max_streams: int = MAX_STREAMS) -> None:
        self.config = config
        self.max_streams = max_streams
        self.counts: Counter[str] = Counter()
        #: last accepted timestamp per (link id, system id, component id)
        self._streams: dict[tuple[int, int, int], int] = {}
        # the object pymavlink signs outgoing frames with: key, link id, clock in one place
        self._out = mavlink.MAVLinkSigning()
        self._out.secret_key = config.key
        self._out.link_id = config.link_id
        self._out.sign_outgoing = config.sign_outgoing
        self._out.timestamp = signing_timestamp_now() if timestamp is None else int(timestamp)

    def __repr__(self) -> str:
        return (f"SigningState(link_id={self.config.link_id}, policy={self.config.mode}, "
                f"streams={len(self._streams)}, key=<hidden>)")

    @property
    def timestamp(self) -> int:
        """Return the link's signing clock (10 µs units since 2015-01-01 UTC)."""
        return int(self._out.timestamp)

    @property
    def streams(self) -> dict[tuple[int, int, int], int]:
        """Return a copy of the last accepted timestamp of every stream."""
        return dict(self._streams)

    def attach(self, mav: Any) -> None:
        """Make the pymavlink ``MAVLink`` object ``mav`` sign what it packs with this state.

        Use it only for packing: a parser must stay keyless (pymavlink's receive check is the
        unsafe one this module replaces).
        """
        mav.signing = self._out

    def check(self, frame: bytes | bytearray) -> Check:
        """Check one whole received frame (CRC already valid); record it only if genuine."""
        result = self._check(frame)
        self.counts[result] += 1
        return result

    def _check(self, frame: bytes | bytearray) -> Check:
        if not frame_is_signed(frame):
            ok = self.config.accepts_unsigned(_msg_id(frame))
            return Check.UNSIGNED_ALLOWED if ok else Check.UNSIGNED
        if len(frame) < _HEADER_LEN_V2 + 2 + _SIGNATURE_LEN:
            return Check.BAD_SIGNATURE
        digest = hashlib.sha256(self._out.secret_key + bytes(frame[:-6])).digest()[:6]
        if not hmac.compare_digest(digest, bytes(frame[-6:])):
            return Check.BAD_SIGNATURE
        link_id = int(frame[-_SIGNATURE_LEN])
        ts = int.from_bytes(frame[-12:-6], "little")
        stream = (link_id, int(frame[5]), int(frame[6]))
        last = self._streams.get(stream)
        if last is not None:
            if ts <= last:
                return Check.REPLAY
        elif len(self._streams) >= self.max_streams:
            return Check.TOO_MANY_STREAMS
        elif ts + NEW_STREAM_WINDOW < self.timestamp:
            return Check.OLD_TIMESTAMP
        self._streams[stream] = ts
        if ts > self._out.timestamp:
            self._out.timestamp = ts
        return Check.SIGNED

    def admits_peer(self, check: Check) -> bool:
        """Return True if a frame with this outcome may make its sender a peer.

        A signed frame must have verified; an unsigned one admits only on a link that accepts
        every unsigned frame (not on a strict link that lets e.g. HEARTBEAT through unsigned).
        """
        return check is Check.SIGNED or (check is Check.UNSIGNED_ALLOWED
                                         and self.config.allow_unsigned is True)

    def install_key(self, key: bytes, initial_timestamp: int) -> None:
        """Use ``key`` from the next frame on, both ways (SETUP_SIGNING); never logs it.

        The clock moves to ``initial_timestamp`` if that is later; stream timestamps are kept,
        so frames recorded before the change still cannot be replayed.
        """
        if len(key) != 32:
            raise ConfigError("signing key must be 32 bytes")
        self._out.secret_key = bytes(key)
        self._out.timestamp = max(self.timestamp, int(initial_timestamp))

    def summary(self) -> dict[str, Any]:
        """Return the counts for a summary: policy, frames accepted, drops by reason."""
        allow = self.config.allow_unsigned
        return {
            "policy": str(self.config.mode),
            # message ids a strict link still accepts unsigned (none: every frame must be signed)
            "unsigned_ids": [] if isinstance(allow, bool) else sorted(allow),
            "link_id": self.config.link_id,
            "verified": self.counts[Check.SIGNED],
            "unsigned_allowed": self.counts[Check.UNSIGNED_ALLOWED],
            "drops": {str(c): self.counts[c] for c in DROP_CHECKS},
            "streams": len(self._streams),
        }
