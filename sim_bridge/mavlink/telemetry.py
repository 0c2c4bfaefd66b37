"""Telemetry encoding: a :class:`VehicleSnapshot` (SI, NED/FRD) -> PX4-shaped MAVLink messages.

Every unit and encoding conversion of the simulator's outgoing side lives here: degrees·1e7,
centimetres, millivolts, centidegrees, PX4 custom modes in HEARTBEAT. Time fields come from the
simulation clock (``time_boot_ms`` = simulated time since start).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Final

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import common as mavlink

from pmpc_offboard.errors import ConfigError
from pmpc_offboard.frames import rotation_from_quat
from pmpc_offboard.geodesy import LocalFrame
from sim_bridge.mavlink import streams as sid

FloatArray = NDArray[np.float64]

_UINT16_MAX: Final = 65535
_INT16_MAX: Final = 32767
#: Earth magnetic field in NED, gauss (roughly PX4 SITL's default location, Zurich).
_MAG_NED_GAUSS: Final = np.array([0.21523, 0.00771, 0.42741])

#: PX4 v1.14.0, FIRMWARE_VERSION_TYPE_OFFICIAL.
FLIGHT_SW_VERSION: Final = (1 << 24) | (14 << 16) | (0 << 8) | 255
#: What AUTOPILOT_VERSION announces: PX4's set minus FTP (no files are served: ``mavlink.ftp``).
CAPABILITIES: Final = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
)

#: SYS_STATUS components PX4 (``streams/SYS_STATUS.hpp``) fills from its health report, and
#: those of them this simulated vehicle has. Bits PX4 does not list stay 0.
_SENSORS_LISTED: Final = (
    mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
    | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink.MAV_SYS_STATUS_SENSOR_GPS
    | mavlink.MAV_SYS_STATUS_SENSOR_RC_RECEIVER
    | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | mavlink.MAV_SYS_STATUS_AHRS
    | mavlink.MAV_SYS_STATUS_LOGGING
    | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink.MAV_SYS_STATUS_SENSOR_DIFFERENTIAL_PRESSURE
)
_SENSORS_PRESENT: Final = (
    mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
    | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink.MAV_SYS_STATUS_SENSOR_GPS
    | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | mavlink.MAV_SYS_STATUS_AHRS
    | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
)
#: [0..1] remaining charge below which the battery reports a warning (PX4 BAT_LOW_THR).
_BAT_LOW_THR: Final = 0.15


@dataclass(frozen=True)
class HomeConfig:
    """Geodetic origin of the local NED frame (PX4 SITL's default: Zurich)."""

    #: [deg] WGS-84 latitude of the NED origin.
    lat_deg: float = 47.397742
    #: [deg] WGS-84 longitude of the NED origin.
    lon_deg: float = 8.545594
    #: [m] altitude AMSL of the NED origin.
    alt_m: float = 488.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.lat_deg) and -89.0 <= self.lat_deg <= 89.0):
            raise ConfigError(f"home.lat_deg: {self.lat_deg!r} not in [-89, 89]")
        if not (math.isfinite(self.lon_deg) and -180.0 <= self.lon_deg <= 180.0):
            raise ConfigError(f"home.lon_deg: {self.lon_deg!r} not in [-180, 180]")
        if not (math.isfinite(self.alt_m) and -500.0 <= self.alt_m <= 9000.0):
            raise ConfigError(f"home.alt_m: {self.alt_m!r} not in [-500, 9000]")

    @property
    def frame(self) -> LocalFrame:
        """Return the local NED frame of this origin (``pmpc_offboard.geodesy``)."""
        return LocalFrame(self.lat_deg, self.lon_deg, self.alt_m)

    def geodetic(self, pos_ned_m: FloatArray) -> tuple[float, float, float]:
        """Return (lat_deg, lon_deg, alt_amsl_m) of a local NED position (PX4's projection)."""
        return self.frame.geodetic_from_ned(
            float(pos_ned_m[0]), float(pos_ned_m[1]), float(pos_ned_m[2])
        )


@dataclass(frozen=True)
class VehicleSnapshot:
    """What the vehicle's telemetry reports at one instant (SI units, NED world / FRD body)."""

    #: [s] simulation time since start.
    t_s: float
    pos_ned_m: FloatArray
    vel_ned_m_s: FloatArray
    #: [m/s²] NED acceleration (kinematic, gravity not included).
    acc_ned_m_s2: FloatArray
    #: [m/s²] FRD specific force, what an accelerometer reads (the simulated world's gravity).
    specific_force_frd_m_s2: FloatArray
    #: FRD -> NED attitude [w, x, y, z].
    q_wxyz: FloatArray
    #: [rad] ZYX Euler angles [roll, pitch, yaw].
    euler_rad: FloatArray
    #: [rad/s] FRD body rates [p, q, r].
    rates_frd_rad_s: FloatArray
    armed: bool
    #: PX4 custom mode (main << 16 | sub << 24).
    custom_mode: int
    #: MAV_LANDED_STATE value.
    landed_state: int
    #: MAV_STATE value (3 standby, 4 active, 5 critical).
    system_status: int
    #: Pre-arm checks pass (SYS_STATUS PREARM_CHECK health bit).
    prearm_ok: bool
    #: [V] battery voltage, [A] current, [0..1] remaining charge, [mAh] consumed.
    battery_voltage_v: float
    battery_current_a: float
    battery_remaining: float
    battery_consumed_mah: float
    #: Attitude target (ATTITUDE_TARGET): type_mask, q [w,x,y,z], rates FRD rad/s, thrust 0..1.
    att_target_type_mask: int
    att_target_q_wxyz: FloatArray
    att_target_rates_frd_rad_s: FloatArray
    att_target_thrust_norm: float
    #: Position target (POSITION_TARGET_LOCAL_NED): type_mask, pos/vel/acc NED, yaw, yaw rate.
    pos_target_type_mask: int
    pos_target_pos_ned_m: FloatArray
    pos_target_vel_ned_m_s: FloatArray
    pos_target_acc_ned_m_s2: FloatArray
    pos_target_yaw_rad: float
    pos_target_yaw_rate_rad_s: float
    #: [m] home in local NED (set at arming, as PX4; the origin before).
    home_ned_m: FloatArray
    #: a geofence is in force / the vehicle is outside it (SYS_STATUS GEOFENCE bits).
    geofence_present: bool = False
    geofence_breached: bool = False


def _f(x: float) -> float:
    """Return ``x`` as a float, with NaN kept (MAVLink float fields may carry NaN = unknown)."""
    return float(x)


def _i32(x: float, lo: int = -(2**31), hi: int = 2**31 - 1, unknown: int = 0) -> int:
    """Return ``x`` rounded and clipped to [lo, hi]; ``unknown`` if it is not finite."""
    return int(max(lo, min(hi, round(x)))) if math.isfinite(x) else unknown


def time_boot_ms(t_s: float) -> int:
    """Return the MAVLink ``time_boot_ms`` (uint32, wraps) of a simulation time in s."""
    return int(t_s * 1000.0) & 0xFFFFFFFF


def time_usec(t_s: float) -> int:
    """Return a ``time_usec`` field (µs since start) of a simulation time in s."""
    return int(t_s * 1e6)


class TelemetryEncoder:
    """Builds message objects from a snapshot; the caller packs them per peer."""

    def __init__(self, sysid: int, compid: int, home: HomeConfig) -> None:
        # Encoder only: the MAVLink object's sequence number is never used for packing here.
        self._mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.home = home
        self.sysid = sysid

    @property
    def mav(self) -> Any:
        """Return the pymavlink ``MAVLink`` object used as a message factory (``*_encode``)."""
        return self._mav

    def heartbeat(self, s: VehicleSnapshot) -> Any:
        """Return HEARTBEAT: quadrotor, PX4, custom mode enabled (+ armed bit), system status."""
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if s.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        return self._mav.heartbeat_encode(
            mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base, s.custom_mode,
            s.system_status, 3,
        )

    def sys_status(self, s: VehicleSnapshot) -> Any:
        """Return SYS_STATUS with the sensor bits set by PX4's rule.

        For each component PX4 lists: present if the vehicle has it, healthy unless it reports a
        problem (the battery below BAT_LOW_THR), enabled if present or unhealthy; PREARM_CHECK
        healthy when arming would pass. PX4 does not list the geofence; it is reported here by
        the same rule (present when a fence is in force, unhealthy while breached), so ground
        stations that read the bit (MAVProxy) see the fence's real state.
        """
        present = _SENSORS_PRESENT
        health = _SENSORS_LISTED
        if s.battery_remaining < _BAT_LOW_THR:
            health &= ~mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
        fence = mavlink.MAV_SYS_STATUS_GEOFENCE
        if s.geofence_present:
            present |= fence
        if not s.geofence_breached:
            health |= fence
        enabled = present | ((_SENSORS_LISTED | fence) & ~health)
        if s.prearm_ok:
            health |= mavlink.MAV_SYS_STATUS_PREARM_CHECK
        return self._mav.sys_status_encode(
            present, enabled, health, 100,
            _i32(s.battery_voltage_v * 1000.0, 0, _UINT16_MAX - 1),
            _i32(s.battery_current_a * 100.0, -1, _INT16_MAX, -1),
            _i32(s.battery_remaining * 100.0, 0, 100), 0, 0, 0, 0, 0, 0,
        )

    def battery_status(self, s: VehicleSnapshot) -> Any:
        """Return BATTERY_STATUS (total voltage in voltages[0], as PX4 does for one pack)."""
        volts = [_UINT16_MAX] * 10
        volts[0] = _i32(s.battery_voltage_v * 1000.0, 0, _UINT16_MAX - 1)
        return self._mav.battery_status_encode(
            0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, _INT16_MAX, volts,
            _i32(s.battery_current_a * 100.0, -1, _INT16_MAX, -1),
            _i32(s.battery_consumed_mah, -1), -1, _i32(s.battery_remaining * 100.0, 0, 100),
        )

    def extended_sys_state(self, s: VehicleSnapshot) -> Any:
        """Return EXTENDED_SYS_STATE (landed state; MAVSDK's in_air comes from here)."""
        return self._mav.extended_sys_state_encode(mavlink.MAV_VTOL_STATE_UNDEFINED, s.landed_state)

    def attitude(self, s: VehicleSnapshot) -> Any:
        """Return ATTITUDE: Euler angles in rad and FRD body rates in rad/s."""
        r, p, y = (float(v) for v in s.euler_rad)
        w = s.rates_frd_rad_s
        return self._mav.attitude_encode(
            time_boot_ms(s.t_s), r, p, y, float(w[0]), float(w[1]), float(w[2])
        )

    def attitude_quaternion(self, s: VehicleSnapshot) -> Any:
        """Return ATTITUDE_QUATERNION (q FRD->NED [w, x, y, z], body rates rad/s)."""
        q, w = s.q_wxyz, s.rates_frd_rad_s
        return self._mav.attitude_quaternion_encode(
            time_boot_ms(s.t_s), float(q[0]), float(q[1]), float(q[2]), float(q[3]),
            float(w[0]), float(w[1]), float(w[2]),
        )

    def local_position_ned(self, s: VehicleSnapshot) -> Any:
        """Return LOCAL_POSITION_NED (m, m/s)."""
        p, v = s.pos_ned_m, s.vel_ned_m_s
        return self._mav.local_position_ned_encode(
            time_boot_ms(s.t_s), float(p[0]), float(p[1]), float(p[2]),
            float(v[0]), float(v[1]), float(v[2]),
        )

    def odometry(self, s: VehicleSnapshot) -> Any:
        """Return ODOMETRY: pose in LOCAL_NED, velocity and rates in the BODY_FRD child frame."""
        p, q = s.pos_ned_m, s.q_wxyz
        v_body = rotation_from_quat(q).T @ s.vel_ned_m_s
        w = s.rates_frd_rad_s
        nan21 = [math.nan] + [0.0] * 20
        return self._mav.odometry_encode(
            time_usec(s.t_s), mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD,
            float(p[0]), float(p[1]), float(p[2]), [float(v) for v in q],
            float(v_body[0]), float(v_body[1]), float(v_body[2]),
            float(w[0]), float(w[1]), float(w[2]), nan21, nan21, 0,
            mavlink.MAV_ESTIMATOR_TYPE_NAIVE, 100,
        )

    def global_position_int(self, s: VehicleSnapshot) -> Any:
        """Return GLOBAL_POSITION_INT (degE7, mm AMSL / relative, cm/s NED, cdeg heading)."""
        lat, lon, alt = self.home.geodetic(s.pos_ned_m)
        v = s.vel_ned_m_s
        hdg = math.degrees(float(s.euler_rad[2])) % 360.0
        return self._mav.global_position_int_encode(
            time_boot_ms(s.t_s), _i32(lat * 1e7), _i32(lon * 1e7), _i32(alt * 1000.0),
            _i32(-float(s.pos_ned_m[2]) * 1000.0),
            _i32(v[0] * 100.0, -32768, 32767), _i32(v[1] * 100.0, -32768, 32767),
            _i32(v[2] * 100.0, -32768, 32767), _i32(hdg * 100.0, 0, 35999),
        )

    def gps_raw_int(self, s: VehicleSnapshot) -> Any:
        """Return GPS_RAW_INT: 3D fix, 10 satellites, position of the vehicle."""
        lat, lon, alt = self.home.geodetic(s.pos_ned_m)
        v = s.vel_ned_m_s
        ground = math.hypot(float(v[0]), float(v[1]))
        cog = math.degrees(math.atan2(float(v[1]), float(v[0]))) % 360.0 if ground > 0.1 else 0.0
        return self._mav.gps_raw_int_encode(
            time_usec(s.t_s), mavlink.GPS_FIX_TYPE_3D_FIX, _i32(lat * 1e7), _i32(lon * 1e7),
            _i32(alt * 1000.0), 80, 120, _i32(ground * 100.0, 0, _UINT16_MAX - 1),
            _i32(cog * 100.0, 0, 35999), 10, _i32(alt * 1000.0), 500, 800, 200, 0, 0,
        )

    def home_position(self, s: VehicleSnapshot) -> Any:
        """Return HOME_POSITION: where the vehicle was armed (local NED and geodetic)."""
        h = s.home_ned_m
        lat, lon, alt = self.home.geodetic(h)
        return self._mav.home_position_encode(
            _i32(lat * 1e7), _i32(lon * 1e7), _i32(alt * 1000.0),
            float(h[0]), float(h[1]), float(h[2]), [1.0, 0.0, 0.0, 0.0],
            0.0, 0.0, 0.0, time_usec(s.t_s),
        )

    def statustext(self, severity: int, text: str) -> Any:
        """Return STATUSTEXT (text cut to 50 characters), as PX4 reports failsafes and refusals."""
        return self._mav.statustext_encode(severity, text.encode("ascii", "replace")[:50])

    def highres_imu(self, s: VehicleSnapshot) -> Any:
        """Return HIGHRES_IMU: specific force (m/s², FRD), gyro (rad/s), mag (gauss), baro.

        The specific force is the simulation's (``Simulation.specific_force_frd_m_s2``): at rest
        it reads −g with the plant's g (``pmpc_offboard.constants.GRAVITY_M_S2``), not WGS-84's.
        """
        f_body = s.specific_force_frd_m_s2
        mag = rotation_from_quat(s.q_wxyz).T @ _MAG_NED_GAUSS
        _, _, alt = self.home.geodetic(s.pos_ned_m)
        pressure_hpa = 1013.25 * (1.0 - 2.25577e-5 * alt) ** 5.25588
        w = s.rates_frd_rad_s
        return self._mav.highres_imu_encode(
            time_usec(s.t_s), float(f_body[0]), float(f_body[1]), float(f_body[2]),
            float(w[0]), float(w[1]), float(w[2]), float(mag[0]), float(mag[1]), float(mag[2]),
            pressure_hpa, 0.0, alt, 25.0, 0x1FFF, 0,
        )

    def attitude_target(self, s: VehicleSnapshot) -> Any:
        """Return ATTITUDE_TARGET: what the attitude/rate controller is tracking."""
        q, w = s.att_target_q_wxyz, s.att_target_rates_frd_rad_s
        return self._mav.attitude_target_encode(
            time_boot_ms(s.t_s), s.att_target_type_mask, [float(v) for v in q],
            _f(w[0]), _f(w[1]), _f(w[2]), _f(s.att_target_thrust_norm),
        )

    def position_target_local_ned(self, s: VehicleSnapshot) -> Any:
        """Return POSITION_TARGET_LOCAL_NED: the position controller's target (NaN = free)."""
        p, v, a = s.pos_target_pos_ned_m, s.pos_target_vel_ned_m_s, s.pos_target_acc_ned_m_s2
        return self._mav.position_target_local_ned_encode(
            time_boot_ms(s.t_s), mavlink.MAV_FRAME_LOCAL_NED, s.pos_target_type_mask,
            _f(p[0]), _f(p[1]), _f(p[2]), _f(v[0]), _f(v[1]), _f(v[2]),
            _f(a[0]), _f(a[1]), _f(a[2]), _f(s.pos_target_yaw_rad),
            _f(s.pos_target_yaw_rate_rad_s),
        )

    def system_time(self, s: VehicleSnapshot, unix_usec: int) -> Any:
        """Return SYSTEM_TIME (``unix_usec`` from the caller: wall clock is not read here)."""
        return self._mav.system_time_encode(unix_usec, time_boot_ms(s.t_s))

    def autopilot_version(self) -> Any:
        """Return AUTOPILOT_VERSION with capability bits (PX4 1.14-like)."""
        return self._mav.autopilot_version_encode(
            CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8,
            0x26AC, 0x0011, 0x5349_4D00_0000_0000 | self.sysid,
        )

    def encode(self, msg_id: int, s: VehicleSnapshot, unix_usec: int = 0) -> Any | None:
        """Return the message ``msg_id`` for snapshot ``s`` (None if not a telemetry message)."""
        if msg_id == sid.SYSTEM_TIME:
            return self.system_time(s, unix_usec)
        if msg_id == sid.AUTOPILOT_VERSION:
            return self.autopilot_version()
        fn = _BY_ID.get(msg_id)
        return None if fn is None else fn(self, s)


_BY_ID: Final = {
    sid.HEARTBEAT: TelemetryEncoder.heartbeat,
    sid.SYS_STATUS: TelemetryEncoder.sys_status,
    sid.BATTERY_STATUS: TelemetryEncoder.battery_status,
    sid.EXTENDED_SYS_STATE: TelemetryEncoder.extended_sys_state,
    sid.ATTITUDE: TelemetryEncoder.attitude,
    sid.ATTITUDE_QUATERNION: TelemetryEncoder.attitude_quaternion,
    sid.LOCAL_POSITION_NED: TelemetryEncoder.local_position_ned,
    sid.ODOMETRY: TelemetryEncoder.odometry,
    sid.GLOBAL_POSITION_INT: TelemetryEncoder.global_position_int,
    sid.GPS_RAW_INT: TelemetryEncoder.gps_raw_int,
    sid.HOME_POSITION: TelemetryEncoder.home_position,
    sid.HIGHRES_IMU: TelemetryEncoder.highres_imu,
    sid.ATTITUDE_TARGET: TelemetryEncoder.attitude_target,
    sid.POSITION_TARGET_LOCAL_NED: TelemetryEncoder.position_target_local_ned,
}
