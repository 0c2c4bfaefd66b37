"""tlog reader: the vehicle messages of a MAVLink telemetry log -> ``RawLog`` -> ``FlightSeries``.

The records are walked and decoded by ``pmpc_offboard.link.tlog_io.scan_tlog`` (corrupt frames
and garbage are counted there, never fatal); this module turns the messages replay needs into
channels.

Time base: the vehicle's own clock (``time_boot_ms`` / ``time_usec`` of the message), so a log of
a simulator run faster than real time replays correctly; messages without a vehicle time
(HEARTBEAT, EXTENDED_SYS_STATE) take the latest vehicle time seen. A vehicle reboot (clock going
back) is stitched with an offset and splits segments.

Messages: LOCAL_POSITION_NED (32), ATTITUDE (30) / ATTITUDE_QUATERNION (31), ATTITUDE_TARGET (83)
or the controller's own SET_ATTITUDE_TARGET (82), POSITION_TARGET_LOCAL_NED (85) /
SET_POSITION_TARGET_LOCAL_NED (84), HEARTBEAT (0, armed = base_mode bit 128) and
EXTENDED_SYS_STATE (245, landed_state).
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from pmpc_offboard.errors import LogFormatError
from pmpc_offboard.frames import euler_from_quat_array
from pmpc_offboard.link import message_ids as msg_id
from pmpc_offboard.link.tlog_io import TlogScan, scan_tlog
from pmpc_offboard.mavlink_enums import (
    ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE,
    MavAutopilot,
    MavLandedState,
    MavType,
)
from pmpc_offboard.px4_modes import MAV_MODE_FLAG_SAFETY_ARMED, Px4MainMode, px4_mode_numbers
from pmpc_offboard.replay.build import build_series
from pmpc_offboard.replay.timeseries import (
    Channel,
    FlightSeries,
    RawLog,
    SeriesConfig,
)

_LOG = logging.getLogger(__name__)

#: The messages replay decodes from a tlog.
WANTED_MESSAGES = frozenset(
    {
        msg_id.HEARTBEAT,
        msg_id.ATTITUDE,
        msg_id.ATTITUDE_QUATERNION,
        msg_id.LOCAL_POSITION_NED,
        msg_id.SET_ATTITUDE_TARGET,
        msg_id.ATTITUDE_TARGET,
        msg_id.SET_POSITION_TARGET_LOCAL_NED,
        msg_id.POSITION_TARGET_LOCAL_NED,
        msg_id.EXTENDED_SYS_STATE,
    }
)
#: landed states the ``air`` channel counts as airborne (taking off does not count)
_LANDED_IN_AIR = frozenset({MavLandedState.IN_AIR, MavLandedState.LANDING})
_REBOOT_BACKSTEP_S = 1.0


def _autopilot_sysid(scan: TlogScan) -> int | None:
    """Return the system id of the vehicle (the first non-GCS HEARTBEAT), if any."""
    for _, m in scan.messages:
        if (
            m.get_msgId() == msg_id.HEARTBEAT
            and m.type != MavType.GCS
            and m.autopilot != MavAutopilot.INVALID
        ):
            return int(m.get_srcSystem())
    return None


def tlog_to_raw(scan: TlogScan, source: str) -> RawLog:
    """Return the ``RawLog`` of a scanned tlog (vehicle messages only, vehicle time base)."""
    raw = RawLog(source=source, format="tlog")
    raw.missing_hint = {
        "position": "LOCAL_POSITION_NED",
        "attitude": "ATTITUDE or ATTITUDE_QUATERNION",
        "input": "ATTITUDE_TARGET or SET_ATTITUDE_TARGET",
    }
    raw.frames_skipped = scan.frames_skipped
    if scan.frames_skipped:
        raw.warnings.append(
            f"{scan.frames_skipped} corrupt frame(s) skipped ({scan.bad_crc} bad CRC,"
            f" {scan.garbage_runs} garbage run(s), {scan.garbage_bytes} bytes)"
        )
    if scan.truncated_tail:
        raw.warnings.append(
            f"file truncated: the last {scan.truncated_tail} bytes are an incomplete frame"
        )
    sysid = _autopilot_sysid(scan)

    keys = (
        "pos", "vel", "euler", "rates", "q", "thr", "attsp", "ratesp", "s_thr", "s_attsp",
        "s_ratesp", "possp", "yawsp", "armed", "air", "offb",
    )  # fmt: skip
    rows: dict[str, list[list[float]]] = {k: [] for k in keys}
    t_vehicle: float | None = None  # latest vehicle time in s (stitched across reboots)
    offset_s = 0.0
    last_boot_s: float | None = None

    def vehicle_time(boot_s: float) -> float:
        nonlocal offset_s, last_boot_s
        if last_boot_s is not None and boot_s < last_boot_s - _REBOOT_BACKSTEP_S:
            offset_s += last_boot_s - boot_s + 1.0
            raw.reset_t_s.append(boot_s + offset_s)
            raw.warnings.append(
                f"vehicle clock went back from {last_boot_s:.1f} s to {boot_s:.1f} s (reboot):"
                " stitched and split"
            )
            last_boot_s = boot_s
        else:
            last_boot_s = boot_s if last_boot_s is None else max(boot_s, last_boot_s)
        return boot_s + offset_s

    for _, m in scan.messages:
        mid = m.get_msgId()
        src = int(m.get_srcSystem())
        # Setpoints the offboard controller sent (82, 84) come from another system id.
        if (
            sysid is not None
            and src != sysid
            and mid not in (msg_id.SET_ATTITUDE_TARGET, msg_id.SET_POSITION_TARGET_LOCAL_NED)
        ):
            continue
        if mid == msg_id.HEARTBEAT:
            if (
                m.type == MavType.GCS
                or m.autopilot == MavAutopilot.INVALID
                or t_vehicle is None
            ):
                continue
            rows["armed"].append(
                [t_vehicle, float(bool(m.base_mode & MAV_MODE_FLAG_SAFETY_ARMED))]
            )
            if m.autopilot == MavAutopilot.PX4:
                main_mode, _ = px4_mode_numbers(int(m.custom_mode))
                rows["offb"].append([t_vehicle, float(main_mode == Px4MainMode.OFFBOARD)])
            continue
        if mid == msg_id.EXTENDED_SYS_STATE:
            if t_vehicle is not None:
                rows["air"].append([t_vehicle, float(m.landed_state in _LANDED_IN_AIR)])
            continue
        sent = mid in (msg_id.SET_ATTITUDE_TARGET, msg_id.SET_POSITION_TARGET_LOCAL_NED)
        if sent:
            # The controller's own time_boot_ms is not the vehicle clock: stamp a setpoint
            # with the latest vehicle time (when the vehicle got it, to the log's resolution).
            if t_vehicle is None:
                continue
            t = t_vehicle
        else:
            t = vehicle_time(m.time_boot_ms * 1e-3)
            t_vehicle = t
        if mid == msg_id.LOCAL_POSITION_NED:
            rows["pos"].append([t, m.x, m.y, m.z])
            rows["vel"].append([t, m.vx, m.vy, m.vz])
        elif mid == msg_id.ATTITUDE:
            rows["euler"].append([t, m.roll, m.pitch, m.yaw])
            rows["rates"].append([t, m.rollspeed, m.pitchspeed, m.yawspeed])
        elif mid == msg_id.ATTITUDE_QUATERNION:
            rows["q"].append([t, m.q1, m.q2, m.q3, m.q4])
        elif mid in (msg_id.ATTITUDE_TARGET, msg_id.SET_ATTITUDE_TARGET):
            pre = "s_" if sent else ""
            rows[pre + "thr"].append([t, m.thrust])
            if m.type_mask & ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE:
                rows[pre + "ratesp"].append(
                    [t, m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate]
                )
            else:
                q = np.asarray(m.q, dtype=float).reshape(1, 4)
                if np.linalg.norm(q) > 0.5:
                    rows[pre + "attsp"].append([t, *euler_from_quat_array(q)[0]])
        elif mid in (msg_id.POSITION_TARGET_LOCAL_NED,
                     msg_id.SET_POSITION_TARGET_LOCAL_NED) and not (
            m.type_mask & 0x7  # position not ignored
        ):
            rows["possp"].append([t, m.x, m.y, m.z])
            rows["yawsp"].append([t, m.yaw])

    def ch(key: str, name: str) -> Channel | None:
        r = rows[key]
        if not r:
            return None
        a = np.asarray(r, dtype=float)
        return Channel(a[:, 0], a[:, 1:], name)

    raw.pos_ned_m = ch("pos", "LOCAL_POSITION_NED.x/y/z")
    raw.vel_ned_m_s = ch("vel", "LOCAL_POSITION_NED.vx/vy/vz")
    raw.q_wxyz = ch("q", "ATTITUDE_QUATERNION.q1..q4")
    raw.euler_rad = ch("euler", "ATTITUDE.roll/pitch/yaw")
    raw.rates_frd_rad_s = ch("rates", "ATTITUDE.rollspeed/pitchspeed/yawspeed")
    # What the offboard controller sent (SET_ATTITUDE_TARGET) is the commanded input; the
    # vehicle's ATTITUDE_TARGET echo is the fallback (e.g. a log of a manual or PX4 flight).
    pre, name = ("s_", "SET_ATTITUDE_TARGET") if rows["s_thr"] else ("", "ATTITUDE_TARGET")
    raw.thrust_norm = ch(pre + "thr", f"{name}.thrust")
    raw.att_sp_euler_rad = ch(pre + "attsp", f"{name}.q")
    raw.rates_sp_frd_rad_s = ch(pre + "ratesp", f"{name}.body_*_rate")
    raw.pos_sp_ned_m = ch("possp", "POSITION_TARGET_LOCAL_NED.x/y/z")
    raw.yaw_sp_rad = ch("yawsp", "POSITION_TARGET_LOCAL_NED.yaw")
    raw.armed = ch("armed", "HEARTBEAT.base_mode")
    raw.airborne = ch("air", "EXTENDED_SYS_STATE.landed_state")
    raw.offboard = ch("offb", "HEARTBEAT.custom_mode")
    if raw.pos_ned_m is not None and raw.pos_ned_m.n >= 2:
        rate = 1.0 / raw.pos_ned_m.median_period_s()
        if rate < 5.0:
            raw.warnings.append(f"LOCAL_POSITION_NED only at {rate:.1f} Hz: predictions are coarse")
    return raw


def read_tlog(path: str | Path, cfg: SeriesConfig | None = None) -> FlightSeries:
    """Return the ``FlightSeries`` of a MAVLink telemetry log.

    Raises ``LogFormatError`` for an empty file, a file with no decodable frame, or one without
    vehicle state (the message names the missing messages and the modes still possible).
    """
    p = Path(path)
    data = p.read_bytes()
    if not data:
        raise LogFormatError(f"{p}: the file is empty")
    scan = scan_tlog(data, WANTED_MESSAGES)
    if not scan.messages:
        if scan.frames_total == 0:
            raise LogFormatError(
                f"{p}: no MAVLink frame found ({len(data)} bytes"
                + (", truncated mid-frame" if scan.truncated_tail else "")
                + "); not a readable .tlog"
            )
        raise LogFormatError(
            f"{p}: {scan.frames_total} MAVLink frame(s) but none with vehicle state"
            " (LOCAL_POSITION_NED, ATTITUDE); no replay mode is possible"
        )
    raw = tlog_to_raw(scan, str(p))
    return build_series(raw, cfg)
