"""The vehicle's parameter set and PX4's wire encoding of it (PARAM_VALUE / PARAM_SET).

PX4 sends INT32 parameters *bytewise*: the four bytes of the int32 are sent as the bytes of the
float ``param_value`` (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE), REAL32 as the float itself.
Parameters are listed in alphabetical order, as PX4 does.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Mapping
from enum import IntEnum
from typing import Final

from pmpc_offboard.errors import InputError
from sim_bridge.core.px4crc import crc32_part

PARAM_ID_LEN: Final = 16
#: The pseudo parameter of PX4's parameter-cache check (QGroundControl's).
HASH_PARAM: Final = "_HASH_CHECK"


class ParamType(IntEnum):
    """MAV_PARAM_TYPE values used by PX4."""

    UINT32 = 5
    INT32 = 6
    REAL32 = 9


def encode_wire(value: float | int, ptype: ParamType) -> float:
    """Return the float ``param_value`` that carries ``value`` on the wire (bytewise for INT32)."""
    if ptype is ParamType.INT32:
        return float(struct.unpack("<f", struct.pack("<i", int(value)))[0])
    return float(value)


def hash_wire(hash32: int) -> float:
    """Return the float ``param_value`` carrying the uint32 ``_HASH_CHECK`` value (bytewise)."""
    return float(struct.unpack("<f", struct.pack("<I", hash32 & 0xFFFFFFFF))[0])


def decode_wire(param_value: float, ptype: ParamType) -> float | int:
    """Return the parameter value carried by the wire float ``param_value``."""
    if ptype is ParamType.INT32:
        return int(struct.unpack("<i", struct.pack("<f", param_value))[0])
    return float(param_value)


class ParamStore:
    """Named, typed parameters with PX4 order; ``on_change(name, value)`` after an accepted set."""

    def __init__(
        self,
        values: Mapping[str, float | int | bool],
        on_change: Callable[[str, float | int], None] | None = None,
        read_only: frozenset[str] = frozenset(),
    ) -> None:
        self._values: dict[str, float | int] = {}
        self._types: dict[str, ParamType] = {}
        for name, v in values.items():
            if not name or len(name) > PARAM_ID_LEN:
                raise InputError(f"param {name!r}: name must have 1..16 characters")
            if isinstance(v, bool | int):
                self._types[name] = ParamType.INT32
                self._values[name] = int(v)
            else:
                if not math.isfinite(float(v)):
                    raise InputError(f"param {name}: value {v!r} is not finite")
                self._types[name] = ParamType.REAL32
                self._values[name] = float(v)
        self._names = sorted(self._values)
        self._index = {n: i for i, n in enumerate(self._names)}
        self._on_change = on_change
        self._read_only = read_only

    @property
    def count(self) -> int:
        """Return the number of parameters."""
        return len(self._names)

    @property
    def names(self) -> list[str]:
        """Return the parameter names in index order."""
        return list(self._names)

    def __contains__(self, name: object) -> bool:
        return name in self._values

    def index(self, name: str) -> int:
        """Return the index of ``name`` (KeyError if unknown)."""
        return self._index[name]

    def name_at(self, index: int) -> str | None:
        """Return the name at ``index`` or None if out of range."""
        return self._names[index] if 0 <= index < len(self._names) else None

    def get(self, name: str) -> float | int:
        """Return the value of ``name`` (KeyError if unknown)."""
        return self._values[name]

    def type_of(self, name: str) -> ParamType:
        """Return the MAV_PARAM_TYPE of ``name``."""
        return self._types[name]

    def as_dict(self) -> dict[str, float | int]:
        """Return a copy of every value by name."""
        return dict(self._values)

    def hash_check(self) -> int:
        """Return PX4's ``param_hash_check()``: CRC over every name and its 4 value bytes.

        In index order, each parameter's name (ASCII, no terminator) then its value as stored
        (int32 or float32, little-endian), chained with ``crc32_part`` from 0. A ground station
        that computes the same over its cached copy knows the cache is current.
        """
        crc = 0
        for name in self._names:
            crc = crc32_part(name.encode("ascii"), crc)
            v = self._values[name]
            raw = (struct.pack("<i", int(v)) if self._types[name] is ParamType.INT32
                   else struct.pack("<f", float(v)))
            crc = crc32_part(raw, crc)
        return crc

    def set(self, name: str, value: float | int) -> bool:
        """Set ``name``; return False (unchanged) if unknown, read-only, or not finite."""
        if name not in self._values or name in self._read_only:
            return False
        if not math.isfinite(float(value)):
            return False
        new: float | int = int(value) if self._types[name] is ParamType.INT32 else float(value)
        old = self._values[name]
        self._values[name] = new
        if self._on_change is not None and new != old:
            try:
                self._on_change(name, new)
            except Exception:
                self._values[name] = old  # the consumer refused it (e.g. out of range)
                return False
        return True
