"""PX4 ULog reader (pyulog) -> ``RawLog`` -> ``FlightSeries``.

Handles the topic and field variants of PX4 versions seen in the wild:

- rates: ``vehicle_angular_velocity.xyz`` (PX4 >= 1.11), else the older
  ``vehicle_attitude.rollspeed/pitchspeed/yawspeed``, else ``sensor_combined.gyro_rad`` (raw gyro);
- thrust: ``vehicle_thrust_setpoint.xyz[2]`` (negative, FRD), else
  ``vehicle_attitude_setpoint.thrust_body[2]`` or the old scalar ``thrust``, else
  ``actuator_controls_0.control[3]``;
- attitude setpoint: ``vehicle_attitude_setpoint.q_d`` else ``roll_body/pitch_body/yaw_body``;
- position setpoint: ``trajectory_setpoint.position`` (or old ``x/y/z``), else
  ``vehicle_local_position_setpoint``;
- airborne: ``vehicle_land_detected.landed`` (and ``vehicle_status.arming_state`` == 2);
- estimator resets: changes of ``vehicle_local_position.{xy,z,vxy,vz}_reset_counter`` and
  ``vehicle_attitude.quat_reset_counter`` split segments.
"""

from __future__ import annotations

import contextlib
import io
import logging
import struct
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from pmpc_offboard.errors import LogFormatError
from pmpc_offboard.frames import euler_from_quat_array
from pmpc_offboard.replay.build import build_series
from pmpc_offboard.replay.timeseries import (
    Channel,
    FlightSeries,
    RawLog,
    SeriesConfig,
)

_LOG = logging.getLogger(__name__)

ULOG_MAGIC = b"ULog\x01\x12\x35"

_TOPICS = [
    "vehicle_local_position",
    "vehicle_attitude",
    "vehicle_angular_velocity",
    "sensor_combined",
    "vehicle_thrust_setpoint",
    "vehicle_attitude_setpoint",
    "vehicle_rates_setpoint",
    "actuator_controls_0",
    "trajectory_setpoint",
    "vehicle_local_position_setpoint",
    "vehicle_land_detected",
    "vehicle_status",
]

_ARMING_STATE_ARMED = 2  # vehicle_status.arming_state (PX4 msg/VehicleStatus.msg)
_NAV_STATE_OFFBOARD = 14  # vehicle_status.nav_state NAVIGATION_STATE_OFFBOARD


_ULOG_TYPES = frozenset(b"BFIMPQARDLCSO")  # ULog message types (PX4 ULog file format spec)
_ULOG_SYNC = bytes([0x2F, 0x73, 0x13, 0x20, 0x25, 0x0C, 0xBB, 0x12])  # payload of a sync message


def ulog_scan(data: bytes) -> tuple[int | None, int]:
    """Return (offset of a message cut off by the end of the file or None, corrupt regions).

    Walks the ULog message headers (uint16 size, uint8 type) from the end of the 16-byte file
    header. An unknown type byte is a corrupt region: the walk resumes after the next sync
    message (as pyulog does); a message whose payload runs past the end of the file means a
    truncated log.
    """
    n = len(data)
    pos = 16
    corrupt = 0
    unpack = struct.Struct("<H").unpack_from
    while pos + 3 <= n:
        (size,) = unpack(data, pos)
        if data[pos + 2] not in _ULOG_TYPES:
            corrupt += 1
            nxt = data.find(_ULOG_SYNC, pos + 1)
            if nxt < 0:
                return None, corrupt  # no sync left: cannot tell where the file ends
            pos = nxt + len(_ULOG_SYNC)
            continue
        end = pos + 3 + size
        if end > n:
            return pos, corrupt
        pos = end
    return (pos if pos != n else None), corrupt


def ulog_definitions_corrupt_at(data: bytes) -> int | None:
    """Return the offset of a corrupt message in the definitions section, or None.

    The definitions section (from byte 16 to the first A/L/C message) holds the formats every
    later message needs. pyulog 1.x recovers from corruption there by seeking back byte by byte,
    which loops forever when the corrupt header sits near the end of the file; such a file is
    refused instead (measured: a hypothesis test found such a hang in a damaged copy).
    """
    n = len(data)
    pos = 16
    unpack = struct.Struct("<H").unpack_from
    while pos + 3 <= n:
        (size,) = unpack(data, pos)
        kind = data[pos + 2]
        if kind in b"ALC":
            return None
        if kind not in b"IMFPQB" and (kind == 0 or size == 0 or size > 10000):
            return pos
        pos += 3 + size
    return None


def ulog_truncated_at(data: bytes) -> int | None:
    """Return the byte offset of a message cut off by the end of the file, or None."""
    return ulog_scan(data)[0]


class TopicSource(Protocol):
    """PX4 topics by name (instance 0): what ``topics_to_raw`` reads."""

    def has(self, topic: str, *fields: str) -> bool:
        """Return True if the topic exists, has samples and all the fields."""
        ...

    def get(self, topic: str, *fields: str) -> tuple[np.ndarray, np.ndarray]:
        """Return (t_s (n,), values (n, len(fields))) of a topic."""
        ...


class _Topics:
    """Access to the datasets of one parsed ULog, by name, instance 0, with clean time stamps."""

    def __init__(self, ulog: Any) -> None:
        self._ds: dict[str, Any] = {}
        for d in ulog.data_list:
            if d.multi_id == 0 or d.name not in self._ds:
                self._ds[d.name] = d
        self.names = set(self._ds)

    def has(self, topic: str, *fields: str) -> bool:
        """Return True if the topic exists, has samples and all the fields."""
        d = self._ds.get(topic)
        return d is not None and len(d.data["timestamp"]) > 0 and all(f in d.data for f in fields)

    def get(self, topic: str, *fields: str) -> tuple[np.ndarray, np.ndarray]:
        """Return (t_s (n,), values (n, len(fields))) of a topic; time stamps 0 are dropped."""
        d = self._ds[topic].data
        ts = np.asarray(d["timestamp"], dtype=np.float64)  # µs; float64 is exact to 2^53 µs
        keep = ts > 0  # PX4 publishes some topics before its clock runs (timestamp 0)
        t = ts[keep] * 1e-6
        with np.errstate(invalid="ignore", over="ignore"):  # damaged data: NaN, not a warning
            vals = np.stack([np.asarray(d[f], dtype=np.float64)[keep] for f in fields], axis=1)
        return t, vals


def _add_resets(raw: RawLog, t: np.ndarray, counters: np.ndarray) -> None:
    """Record the instants where any reset counter column changes (cut there, blank before)."""
    if t.size < 2:
        return
    changed = np.any(np.diff(counters, axis=0) != 0, axis=1)
    for a, b in zip(t[:-1][changed], t[1:][changed], strict=True):
        raw.reset_t_s.append(float(b))
        raw.blank_intervals.append((float(a), float(b)))


def ulog_to_raw(ulog: Any, source: str) -> RawLog:
    """Return the ``RawLog`` of a parsed ``pyulog.ULog``."""
    return topics_to_raw(_Topics(ulog), source, "ulog")


def topics_to_raw(tp: TopicSource, source: str, fmt: str) -> RawLog:
    """Return the ``RawLog`` of PX4 topics (from a ULog or its per-topic CSV export)."""
    raw = RawLog(source=source, format=fmt)
    raw.missing_hint = {
        "position": "vehicle_local_position x,y,z",
        "attitude": "vehicle_attitude q",
        "input": "vehicle_thrust_setpoint, vehicle_attitude_setpoint thrust_body/thrust,"
        " actuator_controls_0 with vehicle_attitude_setpoint q_d/roll_body or"
        " vehicle_rates_setpoint",
    }

    lp = "vehicle_local_position"
    if tp.has(lp, "x", "y", "z"):
        t, v = tp.get(lp, "x", "y", "z")
        raw.pos_ned_m = Channel(t, v, f"{lp}.x/y/z")
        if tp.has(lp, "vx", "vy", "vz"):
            t, v = tp.get(lp, "vx", "vy", "vz")
            raw.vel_ned_m_s = Channel(t, v, f"{lp}.vx/vy/vz")
        counters = [
            c
            for c in (
                "xy_reset_counter",
                "z_reset_counter",
                "vxy_reset_counter",
                "vz_reset_counter",
            )
            if tp.has(lp, c)
        ]
        if counters:
            t, c = tp.get(lp, *counters)
            _add_resets(raw, t, c)
        for flag in ("xy_valid", "z_valid"):
            if tp.has(lp, flag):
                t, f = tp.get(lp, flag)
                # Invalid estimates are not state: blank them (they become gaps).
                bad = f[:, 0] < 0.5
                if bad.any() and raw.pos_ned_m is not None:
                    pv = raw.pos_ned_m.values.copy()
                    idx = np.searchsorted(raw.pos_ned_m.t_s, t[bad])
                    idx = idx[idx < pv.shape[0]]
                    pv[idx] = np.nan
                    raw.pos_ned_m = Channel(raw.pos_ned_m.t_s, pv, raw.pos_ned_m.source)

    va = "vehicle_attitude"
    if tp.has(va, "q[0]", "q[1]", "q[2]", "q[3]"):
        t, q = tp.get(va, "q[0]", "q[1]", "q[2]", "q[3]")
        good = np.isfinite(q).all(axis=1) & (np.linalg.norm(q, axis=1) > 0.5)
        raw.q_wxyz = Channel(t[good], q[good], f"{va}.q")
        if tp.has(va, "quat_reset_counter"):
            t, c = tp.get(va, "quat_reset_counter")
            _add_resets(raw, t, c)

    if tp.has("vehicle_angular_velocity", "xyz[0]", "xyz[1]", "xyz[2]"):
        t, v = tp.get("vehicle_angular_velocity", "xyz[0]", "xyz[1]", "xyz[2]")
        raw.rates_frd_rad_s = Channel(t, v, "vehicle_angular_velocity.xyz")
    elif tp.has(va, "rollspeed", "pitchspeed", "yawspeed"):
        t, v = tp.get(va, "rollspeed", "pitchspeed", "yawspeed")
        raw.rates_frd_rad_s = Channel(t, v, f"{va}.rollspeed/pitchspeed/yawspeed")
    elif tp.has("sensor_combined", "gyro_rad[0]", "gyro_rad[1]", "gyro_rad[2]"):
        t, v = tp.get("sensor_combined", "gyro_rad[0]", "gyro_rad[1]", "gyro_rad[2]")
        raw.rates_frd_rad_s = Channel(t, v, "sensor_combined.gyro_rad (raw gyro)")
        raw.warnings.append(
            "body rates from the raw gyro (sensor_combined): no filtered rates topic"
        )

    # Commanded collective thrust, normalised 0..1 (PX4 thrust vectors are FRD: up is -z).
    vas = "vehicle_attitude_setpoint"
    if tp.has("vehicle_thrust_setpoint", "xyz[2]"):
        t, v = tp.get("vehicle_thrust_setpoint", "xyz[2]")
        raw.thrust_norm = Channel(t, -v, "vehicle_thrust_setpoint.xyz[2]")
    elif tp.has(vas, "thrust_body[2]"):
        t, v = tp.get(vas, "thrust_body[2]")
        raw.thrust_norm = Channel(t, -v, f"{vas}.thrust_body[2]")
    elif tp.has(vas, "thrust"):
        t, v = tp.get(vas, "thrust")
        raw.thrust_norm = Channel(t, v, f"{vas}.thrust")
    elif tp.has("actuator_controls_0", "control[3]"):
        t, v = tp.get("actuator_controls_0", "control[3]")
        raw.thrust_norm = Channel(t, v, "actuator_controls_0.control[3]")

    # Attitude setpoint: q_d where it is a valid quaternion, else the Euler fields.
    if tp.has(vas, "q_d[0]", "q_d[1]", "q_d[2]", "q_d[3]"):
        t, q = tp.get(vas, "q_d[0]", "q_d[1]", "q_d[2]", "q_d[3]")
        good = np.isfinite(q).all(axis=1) & (np.linalg.norm(q, axis=1) > 0.5)
        if good.sum() >= max(2, good.size // 2):
            raw.att_sp_euler_rad = Channel(t[good], euler_from_quat_array(q[good]), f"{vas}.q_d")
    if raw.att_sp_euler_rad is None and tp.has(vas, "roll_body", "pitch_body", "yaw_body"):
        t, e = tp.get(vas, "roll_body", "pitch_body", "yaw_body")
        raw.att_sp_euler_rad = Channel(t, e, f"{vas}.roll_body/pitch_body/yaw_body")

    vrs = "vehicle_rates_setpoint"
    if tp.has(vrs, "roll", "pitch", "yaw"):
        t, v = tp.get(vrs, "roll", "pitch", "yaw")
        raw.rates_sp_frd_rad_s = Channel(t, v, f"{vrs}.roll/pitch/yaw")

    for topic, fields in (
        ("trajectory_setpoint", ("position[0]", "position[1]", "position[2]")),
        ("trajectory_setpoint", ("x", "y", "z")),
        ("vehicle_local_position_setpoint", ("x", "y", "z")),
    ):
        if tp.has(topic, *fields):
            t, v = tp.get(topic, *fields)
            if np.isfinite(v).all(axis=1).sum() >= 2:
                raw.pos_sp_ned_m = Channel(t, v, f"{topic}.{'/'.join(fields)}")
                if tp.has(topic, "yaw"):
                    ty, y = tp.get(topic, "yaw")
                    raw.yaw_sp_rad = Channel(ty, y, f"{topic}.yaw")
                break

    if tp.has("vehicle_land_detected", "landed"):
        t, v = tp.get("vehicle_land_detected", "landed")
        raw.airborne = Channel(t, 1.0 - v, "vehicle_land_detected.landed")
    if tp.has("vehicle_status", "arming_state"):
        t, v = tp.get("vehicle_status", "arming_state")
        raw.armed = Channel(
            t, (v == _ARMING_STATE_ARMED).astype(float), "vehicle_status.arming_state"
        )
    if tp.has("vehicle_status", "nav_state"):
        t, v = tp.get("vehicle_status", "nav_state")
        raw.offboard = Channel(
            t, (v == _NAV_STATE_OFFBOARD).astype(float), "vehicle_status.nav_state"
        )
    return raw


def read_ulog(path: str | Path, cfg: SeriesConfig | None = None) -> FlightSeries:
    """Return the ``FlightSeries`` of a PX4 ULog file.

    Raises ``LogFormatError`` for an empty, unreadable or stateless file. A file cut mid-message
    is read up to the cut, with a warning.
    """
    from pyulog import ULog  # the only pyulog import of the project

    p = Path(path)
    data = p.read_bytes()
    if not data:
        raise LogFormatError(f"{p}: the file is empty")
    if not data.startswith(ULOG_MAGIC):
        raise LogFormatError(f"{p}: not a ULog file (no 'ULog' magic)")
    if len(data) < 16:
        raise LogFormatError(f"{p}: truncated ULog ({len(data)} bytes, the header alone is 16)")
    bad_def = ulog_definitions_corrupt_at(data)
    if bad_def is not None:
        raise LogFormatError(
            f"{p}: corrupt ULog definitions section (message header at byte {bad_def}): the"
            " message formats cannot be read, so no data can be; no replay mode is possible"
        )
    cut, corrupt = ulog_scan(data)
    out = io.StringIO()
    try:
        # pyulog reports corruption with print(); keep it out of our stdout, turn it into warnings.
        with contextlib.redirect_stdout(out):
            # From memory (the bytes are read already): pyulog leaves its own file handle open
            # when it raises on a damaged file.
            ulog = ULog(io.BytesIO(data), message_name_filter_list=_TOPICS)
    except Exception as exc:  # pyulog raises bare exceptions of several kinds on bad files
        raise LogFormatError(f"{p}: unreadable ULog ({type(exc).__name__}: {exc})") from exc
    raw = ulog_to_raw(ulog, str(p))
    if cut is not None:
        raw.warnings.append(
            f"file truncated: the message at byte {cut} of {len(data)} is cut off; read up to it"
        )
    said = out.getvalue().strip()
    if getattr(ulog, "file_corruption", False) or said or corrupt:
        raw.frames_skipped += max(1, corrupt)
        raw.warnings.append(
            f"{max(1, corrupt)} corrupt region(s) skipped (resynchronised on the next sync"
            " message)" + (f"; pyulog: {said}" if said else "")
        )
    if raw.pos_ned_m is None and cut is not None:
        raise LogFormatError(
            f"{p}: truncated ULog: it ends (byte {cut} of {len(data)}) before any"
            " vehicle_local_position data; no replay mode is possible"
        )
    return build_series(raw, cfg)
