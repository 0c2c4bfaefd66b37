"""PX4's ``crc32part``: the CRC-32 table without initial or final inversion (chainable).

Used for the parameter hash QGroundControl compares (``_HASH_CHECK``) and the mission checksum.
"""

from __future__ import annotations

import zlib
from typing import Final

_XOR: Final = 0xFFFFFFFF


def crc32_part(data: bytes, crc: int = 0) -> int:
    """Return PX4's ``crc32part(data, len, crc)``: continue the CRC ``crc`` over ``data``."""
    return zlib.crc32(data, crc ^ _XOR) ^ _XOR


__all__ = ["crc32_part"]
