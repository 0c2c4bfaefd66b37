"""MAVLink 2 message signing per link: key loading, setup of a pymavlink ``MAVLink`` object.

Two receive policies, chosen per link:

- ``strict``: only frames signed with the link's key are accepted; unsigned frames and frames with a
  wrong signature (or a replayed / too old timestamp) are dropped and counted;
- ``allow_unsigned``: unsigned frames are accepted (MAVSDK 4.1 cannot sign); frames that *are*
  signed but with a wrong key are still dropped and counted.

Outgoing frames are signed with the key when ``sign_outgoing`` is set. The key is 32 bytes and is
never logged or shown in a repr.
"""

from __future__ import annotations

import hashlib
import os
import time
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import Any, Final

from pmpc_offboard.errors import ConfigError

#: MAVLink signing timestamps count 10 µs units since 2015-01-01 00:00 UTC.
_SIGNING_EPOCH_UNIX_S: Final = 1_420_070_400
_IFLAG_SIGNED: Final = 0x01
_MAGIC_V2: Final = 0xFD


class SigningMode(StrEnum):
    """Receive policy of a signed link."""

    STRICT = "strict"
    ALLOW_UNSIGNED = "allow_unsigned"


@dataclass(frozen=True)
class SigningConfig:
    """Signing of one link: 32-byte key (hidden from repr), receive policy, outgoing signing."""

    key: bytes = field(repr=False)
    mode: SigningMode = SigningMode.STRICT
    sign_outgoing: bool = True
    #: MAVLink signing link id written into outgoing signatures (0..255).
    link_id: int = 0

    def __post_init__(self) -> None:
        if not isinstance(self.key, bytes | bytearray) or len(self.key) != 32:
            raise ConfigError("signing.key: must be exactly 32 bytes")
        object.__setattr__(self, "mode", SigningMode(self.mode))
        if not 0 <= self.link_id <= 255:
            raise ConfigError(f"signing.link_id: {self.link_id} out of range 0..255")


def key_from_text(text: str) -> bytes:
    """Return a 32-byte key from 64 hex digits, or the SHA-256 of a passphrase (like MAVProxy)."""
    stripped = text.strip()
    if len(stripped) == 64:
        try:
            return bytes.fromhex(stripped)
        except ValueError:
            pass
    if not stripped:
        raise ConfigError("signing key: empty")
    return hashlib.sha256(stripped.encode("utf-8")).digest()


def load_key(path: str | Path | None = None, env_var: str | None = None) -> bytes:
    """Return the signing key from a file (32 raw bytes, hex, or passphrase) or an env variable."""
    if path is not None:
        try:
            raw = Path(path).read_bytes()
        except OSError as exc:
            msg = f"signing key file {str(path)!r}: cannot read ({exc.strerror})"
            raise ConfigError(msg) from exc
        if len(raw) == 32:
            return raw
        try:
            return key_from_text(raw.decode("utf-8"))
        except UnicodeDecodeError as exc:
            raise ConfigError(f"signing key file {str(path)!r}: not 32 bytes, hex or text") from exc
    if env_var is not None:
        value = os.environ.get(env_var)
        if value is None:
            raise ConfigError(f"signing key: environment variable {env_var} is not set")
        return key_from_text(value)
    raise ConfigError("signing key: give a key file or an environment variable")


def signing_timestamp_now() -> int:
    """Return the current MAVLink signing timestamp (10 µs units since 2015-01-01 UTC)."""
    return int((time.time() - _SIGNING_EPOCH_UNIX_S) * 1e5)


def apply_signing(mav: Any, config: SigningConfig | None) -> None:
    """Configure the pymavlink ``MAVLink`` object ``mav`` for ``config`` (None = no signing)."""
    if config is None:
        mav.signing.secret_key = None
        mav.signing.sign_outgoing = False
        mav.signing.allow_unsigned_callback = None
        return
    mav.signing.secret_key = bytes(config.key)
    mav.signing.sign_outgoing = config.sign_outgoing
    mav.signing.link_id = config.link_id
    mav.signing.timestamp = max(int(mav.signing.timestamp), signing_timestamp_now())
    if config.mode is SigningMode.ALLOW_UNSIGNED:
        # pymavlink also calls this for frames with a *bad* signature; those are caught after
        # decoding by :func:`is_forged` and dropped.
        mav.signing.allow_unsigned_callback = lambda _mav, _msg_id: True
    else:
        mav.signing.allow_unsigned_callback = None


def frame_is_signed(frame: bytes | bytearray) -> bool:
    """Return True if a raw MAVLink 2 frame carries the signed incompat flag."""
    return len(frame) >= 3 and frame[0] == _MAGIC_V2 and bool(frame[2] & _IFLAG_SIGNED)


def is_forged(msg: Any) -> bool:
    """Return True for a decoded message that was signed but whose signature did not verify."""
    if msg.get_type() == "BAD_DATA":
        return False
    buf = getattr(msg, "_msgbuf", None)
    return buf is not None and frame_is_signed(buf) and not getattr(msg, "_signed", False)
