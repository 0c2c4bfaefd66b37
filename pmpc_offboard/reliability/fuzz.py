"""MAVLink wire fuzzing: seeded bad frames for both ends of the link.

:class:`FrameFuzzer` makes seeded datagrams of each :class:`FrameKind`: random bytes, valid
frames with a flipped bit, truncated frames, bad CRCs, valid frames carrying NaN / inf or
out-of-range fields, frames for another system, unknown message ids, duplicated and reordered
copies of real frames, and (for signed links only) correctly framed frames of the legitimate
sender whose signature was made without the key. ``vehicle_frames`` target the vehicle (setpoints
and commands a PX4 must refuse), ``telemetry_frames`` target the offboard side (telemetry a
controller must refuse).

Every kind is built so that the receiver *must* drop it (or, for DUPLICATE / REORDERED, must
gain nothing from it): an injected frame never takes control of the vehicle. Frames are built
and packed with ``pmpc_offboard.link.raw_frames`` (unchecked, so NaN and out-of-range fields
reach the wire); nothing is sent from here.
"""

from __future__ import annotations

import math
import random
from collections.abc import Iterator, Sequence
from enum import StrEnum
from typing import Any

from pmpc_offboard.errors import ConfigError
from pmpc_offboard.link import raw_frames as rf
from pmpc_offboard.link.raw_frames import FramePacker
from pmpc_offboard.link.signing import SigningConfig, SigningState
from pmpc_offboard.px4_modes import FORCE_ARM_DISARM_MAGIC


class FrameKind(StrEnum):
    """What is wrong with a fuzzed datagram."""

    RANDOM_BYTES = "random_bytes"
    BIT_FLIP = "bit_flip"
    TRUNCATED = "truncated"
    BAD_CRC = "bad_crc"
    NON_FINITE = "non_finite"
    OUT_OF_RANGE = "out_of_range"
    WRONG_TARGET = "wrong_target"
    WRONG_SOURCE = "wrong_source"
    UNKNOWN_MESSAGE = "unknown_message"
    DUPLICATE = "duplicate"
    REORDERED = "reordered"
    #: signed without the key: only a signed link drops it (not in the kind lists below)
    FORGED_SIGNATURE = "forged_signature"


#: kinds a receiver must drop outright (no valid frame reaches the application)
MALFORMED: tuple[FrameKind, ...] = (
    FrameKind.RANDOM_BYTES, FrameKind.BIT_FLIP, FrameKind.TRUNCATED, FrameKind.BAD_CRC,
    FrameKind.UNKNOWN_MESSAGE,
)
#: kinds sent to the vehicle (a PX4-like simulator); DUPLICATE / REORDERED need ``replay``
VEHICLE_KINDS: tuple[FrameKind, ...] = (
    *MALFORMED, FrameKind.NON_FINITE, FrameKind.OUT_OF_RANGE, FrameKind.WRONG_TARGET,
)
#: kinds sent to the offboard controller's receive path
TELEMETRY_KINDS: tuple[FrameKind, ...] = (
    *MALFORMED, FrameKind.NON_FINITE, FrameKind.OUT_OF_RANGE, FrameKind.WRONG_SOURCE,
)

_NAN = math.nan
_INF = math.inf


class FrameFuzzer:
    """Seeded maker of bad MAVLink 2 datagrams (one frame per datagram unless noted).

    ``src_system``/``src_component`` are the sender's ids for the frames that must look like the
    legitimate peer (e.g. 255/190 of a ground station towards the vehicle; 1/1 of the autopilot
    towards the controller); WRONG_SOURCE uses ``foreign_system``.
    """

    def __init__(
        self,
        seed: int = 0,
        *,
        src_system: int = 255,
        src_component: int = 190,
        target_system: int = 1,
        target_component: int = 1,
        foreign_system: int = 42,
    ) -> None:
        """Seed the generator; ids as in the class docstring."""
        for name, v in (("src_system", src_system), ("target_system", target_system),
                        ("foreign_system", foreign_system)):
            if not 1 <= v <= 255:
                raise ConfigError(f"{name} must be in [1, 255], got {v!r}")
        self.rng = random.Random(seed)
        self.target = (target_system, target_component)
        self._mav = FramePacker(src_system, src_component)
        self._foreign = FramePacker(foreign_system, 1)
        # packs forged signed frames: the sender's ids, a fresh wrong key for every frame
        self._forger = FramePacker(src_system, src_component)
        self._history: list[bytes] = []

    # -- packing ---------------------------------------------------------------------------
    def pack(self, msg: Any, packer: FramePacker | None = None) -> bytes:
        """Return ``msg`` packed as MAVLink 2 by this fuzzer's (or ``packer``'s) sender ids."""
        return (packer if packer is not None else self._mav).pack(msg)

    def _ms(self) -> int:
        return self.rng.randrange(0, 2**32)

    # -- valid frames (the raw material) ----------------------------------------------------
    def valid_vehicle_frame(self) -> bytes:
        """Return a valid, harmless frame for the vehicle (hover-level setpoint-free messages)."""
        ts, tc = self.target
        choice = self.rng.randrange(3)
        if choice == 0:
            msg = rf.heartbeat(6, 8, 0, 0, 4, 3)
        elif choice == 1:
            msg = rf.param_request_read(ts, tc, b"MPC_XY_VEL_MAX", -1)
        else:
            msg = rf.timesync(0, self._ms() * 1000)
        return self.pack(msg)

    def valid_telemetry_frame(self) -> bytes:
        """Return a valid telemetry frame as the autopilot would send it (sane values)."""
        choice = self.rng.randrange(3)
        t = self._ms()
        if choice == 0:
            msg = rf.local_position_ned(t, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0)
        elif choice == 1:
            msg = rf.attitude_quaternion(
                t, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, [0.0, 0.0, 0.0, 0.0])
        else:
            msg = rf.heartbeat(2, 12, 129, 6 << 16, 4, 3)
        return self.pack(msg)

    # -- corruptions -----------------------------------------------------------------------
    def random_bytes(self) -> bytes:
        """Return 1..280 random bytes (sometimes starting with the MAVLink 2 magic 0xFD)."""
        n = self.rng.randrange(1, 281)
        data = bytearray(self.rng.randbytes(n))
        if self.rng.random() < 0.5:
            data[0] = rf.PROTOCOL_MARKER_V2
        return bytes(data)

    def bit_flip(self, frame: bytes) -> bytes:
        """Return ``frame`` with one bit flipped in its header or payload (not the magic)."""
        data = bytearray(frame)
        i = self.rng.randrange(1, len(data))
        data[i] ^= 1 << self.rng.randrange(8)
        return bytes(data)

    def truncated(self, frame: bytes) -> bytes:
        """Return a strict prefix of ``frame`` (at least the magic byte)."""
        return frame[: self.rng.randrange(1, len(frame))]

    def bad_crc(self, frame: bytes) -> bytes:
        """Return ``frame`` with its CRC changed."""
        data = bytearray(frame)
        data[-2] ^= 0xFF
        data[-1] ^= self.rng.randrange(1, 256)
        return bytes(data)

    def unknown_message(self) -> bytes:
        """Return a well-formed frame (good CRC by construction) of an unknown message id."""
        frame = bytearray(self.pack(rf.heartbeat(6, 8, 0, 0, 4, 3)))
        # message id 0 -> 0xFFFF00 (24-bit id, not in the common dialect); CRC no longer checks
        # out with an unknown crc_extra, so pymavlink reports it unknown or bad: both are drops
        frame[7], frame[8], frame[9] = 0x00, 0xFF, 0xFF
        return bytes(frame)

    def non_finite_setpoint(self) -> bytes:
        """Return a valid SET_ATTITUDE_TARGET / SET_POSITION_TARGET_LOCAL_NED with NaN or inf."""
        ts, tc = self.target
        bad = self.rng.choice([_NAN, _INF, -_INF])
        if self.rng.random() < 0.5:
            q = [1.0, 0.0, 0.0, 0.0]
            thrust = 0.5
            if self.rng.random() < 0.5:
                q[self.rng.randrange(4)] = bad
            else:
                thrust = bad
            msg = rf.set_attitude_target(
                self._ms(), ts, tc, 0b111, q, 0.0, 0.0, 0.0, thrust)
        else:
            v = [0.0, 0.0, -1.0]
            v[self.rng.randrange(3)] = bad
            msg = rf.set_position_target_local_ned(
                self._ms(), ts, tc, rf.MAV_FRAME_LOCAL_NED, 0b0000_1101_1111_1000,
                v[0], v[1], v[2], 0, 0, 0, 0, 0, 0, 0, 0)
        return self.pack(msg)

    def out_of_range_setpoint(self) -> bytes:
        """Return a setpoint a PX4 must refuse: non-unit quaternion or per-axis masks."""
        ts, tc = self.target
        if self.rng.random() < 0.5:
            scale = self.rng.choice([0.0, 0.1, 3.0, 100.0])
            msg = rf.set_attitude_target(
                self._ms(), ts, tc, 0b111, [scale, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.5)
        else:
            # per-axis position mask (x only): rejected (docs/INTERFACES.md)
            msg = rf.set_position_target_local_ned(
                self._ms(), ts, tc, rf.MAV_FRAME_LOCAL_NED, 0b0000_1101_1111_1110,
                50.0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
        return self.pack(msg)

    def wrong_target(self) -> bytes:
        """Return a setpoint or an ARM command addressed to another system (must be ignored)."""
        other = (self.target[0] % 255) + 1
        if self.rng.random() < 0.5:
            msg = rf.set_attitude_target(
                self._ms(), other, 1, 0b111, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 1.0)
        else:
            msg = rf.command_long(
                other, 1, rf.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0.0,
                float(FORCE_ARM_DISARM_MAGIC), 0, 0, 0, 0, 0)
        return self.pack(msg)

    def non_finite_telemetry(self) -> bytes:
        """Return telemetry from the autopilot's ids with NaN / inf fields."""
        bad = self.rng.choice([_NAN, _INF, -_INF])
        v = [0.0] * 6
        v[self.rng.randrange(6)] = bad
        if self.rng.random() < 0.5:
            msg = rf.local_position_ned(self._ms(), *v)
        else:
            q = [1.0, 0.0, 0.0, 0.0]
            q[self.rng.randrange(4)] = bad
            msg = rf.attitude_quaternion(
                self._ms(), q[0], q[1], q[2], q[3], 0.0, 0.0, 0.0, [0.0, 0.0, 0.0, 0.0])
        return self.pack(msg)

    def out_of_range_telemetry(self) -> bytes:
        """Return telemetry with impossible values (non-unit quaternion, 1e6 m positions)."""
        if self.rng.random() < 0.5:
            msg = rf.attitude_quaternion(
                self._ms(), 5.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, [0.0, 0.0, 0.0, 0.0])
        else:
            msg = rf.local_position_ned(
                self._ms(), 1e7, 0.0, 0.0, 0.0, 0.0, 0.0)
        return self.pack(msg)

    def wrong_source(self) -> bytes:
        """Return sane telemetry / a heartbeat from ``foreign_system`` (must be ignored)."""
        if self.rng.random() < 0.5:
            msg = rf.heartbeat(2, 12, 129, 6 << 16, 4, 3)
        else:
            msg = rf.local_position_ned(
                self._ms(), 30.0, 0.0, -50.0, 0.0, 0.0, 0.0)
        return self.pack(msg, self._foreign)

    # -- forged signatures -----------------------------------------------------------------
    def harmful_vehicle_message(self) -> Any:
        """Return a message that would hurt a flight if a vehicle obeyed it."""
        ts, tc = self.target
        choice = self.rng.randrange(4)
        if choice == 0:  # forced disarm (in the air: the vehicle falls)
            return rf.command_long(
                ts, tc, rf.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0.0,
                float(FORCE_ARM_DISARM_MAGIC), 0, 0, 0, 0, 0)
        if choice == 1:  # land now
            return rf.command_long(
                ts, tc, rf.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, _NAN, _NAN, _NAN)
        if choice == 2:  # full thrust, 30° roll
            return rf.set_attitude_target(
                self._ms(), ts, tc, 0b111, [0.966, 0.259, 0.0, 0.0], 0.0, 0.0, 0.0, 1.0)
        return rf.set_position_target_local_ned(  # fly away
            self._ms(), ts, tc, rf.MAV_FRAME_LOCAL_NED, 0b0000_1101_1111_1000,
            50.0, 50.0, -20.0, 0, 0, 0, 0, 0, 0, 0, 0)

    def harmful_telemetry_message(self) -> Any:
        """Return telemetry that would hurt a flight if a controller believed it."""
        choice = self.rng.randrange(3)
        if choice == 0:  # armed, POSCTL: a pilot took over
            return rf.heartbeat(2, 12, 129 | 128, 3 << 16, 4, 3)
        if choice == 1:  # 30 m off
            return rf.local_position_ned(
                self._ms(), 30.0, -30.0, -5.0, 5.0, 0.0, 0.0)
        return rf.attitude_quaternion(  # upside down
            self._ms(), 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, [0.0, 0.0, 0.0, 0.0])

    def forged_signature(self, *, telemetry: bool = False, link_id: int = 0,
                         now: int = 0) -> bytes:
        """Return a correctly framed frame of the legitimate sender that fails signing.

        Valid CRC, the sender's system/component ids, signing link ``link_id`` and a timestamp
        from 2 min before to 10 min after ``now`` (10 µs units since 2015-01-01): what an
        attacker who sees the traffic but lacks the key can send. It is signed with a fresh
        random key, or carries random signature bytes. Half the frames carry harmful content.
        """
        if self.rng.random() < 0.5:
            msg = self.harmful_telemetry_message() if telemetry else self.harmful_vehicle_message()
        else:
            raw = self.valid_telemetry_frame() if telemetry else self.valid_vehicle_frame()
            msg = self._mav.decode(raw)
        wrong = SigningConfig(self.rng.randbytes(32), link_id=link_id)
        ts = max(0, now + self.rng.randrange(-12_000_000, 60_000_000))
        self._forger.sign_with(SigningState(wrong, timestamp=ts))
        frame = bytearray(self.pack(msg, self._forger))
        if self.rng.random() < 0.5:
            frame[-6:] = self.rng.randbytes(6)
        return bytes(frame)

    # -- duplicates / reordering -----------------------------------------------------------
    def remember(self, frame: bytes, keep: int = 64) -> None:
        """Record a real frame of the link (raw material for DUPLICATE / REORDERED)."""
        self._history.append(bytes(frame))
        if len(self._history) > keep:
            del self._history[0]

    def duplicate(self) -> bytes | None:
        """Return a copy of the newest remembered frame (None if none)."""
        return self._history[-1] if self._history else None

    def reordered(self) -> bytes | None:
        """Return an older remembered frame (None if fewer than two)."""
        if len(self._history) < 2:
            return None
        return self._history[self.rng.randrange(0, len(self._history) - 1)]

    # -- streams ---------------------------------------------------------------------------
    def make(self, kind: FrameKind, *, telemetry: bool = False) -> bytes | None:
        """Return one datagram of ``kind`` (None: DUPLICATE / REORDERED with no history)."""
        base = self.valid_telemetry_frame if telemetry else self.valid_vehicle_frame
        if kind is FrameKind.RANDOM_BYTES:
            return self.random_bytes()
        if kind is FrameKind.BIT_FLIP:
            return self.bit_flip(base())
        if kind is FrameKind.TRUNCATED:
            return self.truncated(base())
        if kind is FrameKind.BAD_CRC:
            return self.bad_crc(base())
        if kind is FrameKind.UNKNOWN_MESSAGE:
            return self.unknown_message()
        if kind is FrameKind.NON_FINITE:
            return self.non_finite_telemetry() if telemetry else self.non_finite_setpoint()
        if kind is FrameKind.OUT_OF_RANGE:
            return self.out_of_range_telemetry() if telemetry else self.out_of_range_setpoint()
        if kind is FrameKind.WRONG_TARGET:
            return self.wrong_target()
        if kind is FrameKind.WRONG_SOURCE:
            return self.wrong_source()
        if kind is FrameKind.FORGED_SIGNATURE:
            return self.forged_signature(telemetry=telemetry)
        if kind is FrameKind.DUPLICATE:
            return self.duplicate()
        return self.reordered()

    def stream(
        self, n: int, kinds: Sequence[FrameKind] = VEHICLE_KINDS, *, telemetry: bool = False
    ) -> Iterator[tuple[FrameKind, bytes]]:
        """Yield ``n`` (kind, datagram) pairs, kinds drawn uniformly from ``kinds``."""
        if n < 0 or not kinds:
            raise ConfigError("n must be >= 0 and kinds non-empty")
        made = 0
        while made < n:
            kind = self.rng.choice(tuple(kinds))
            data = self.make(kind, telemetry=telemetry)
            if data is None:
                continue
            made += 1
            yield kind, data
