"""The telemetry view of the simulation: a ``Simulation`` and its navigator -> VehicleSnapshot.

The only place of the MAVLink edge that knows the shape of ``core.simulation`` and
``core.autopilot`` objects; everything it produces is SI, NED world / FRD body.
"""

from __future__ import annotations

import math
from typing import Final

import numpy as np
from numpy.typing import NDArray

from pmpc_offboard.frames import body_rates_from_euler_rates, quat_from_euler
from pmpc_offboard.mavlink_enums import MavState
from sim_bridge.core.autopilot.modes import FlightMode
from sim_bridge.core.autopilot.stack import Autopilot
from sim_bridge.core.navigator import Navigator
from sim_bridge.core.simulation import Simulation
from sim_bridge.mavlink.telemetry import VehicleSnapshot

__all__ = ["build_snapshot", "prearm_ok"]

FloatArray = NDArray[np.float64]

#: POSITION_TARGET_TYPEMASK: everything ignored.
_POS_IGNORE_ALL: Final = 0x0FFF & ~0x0200


def build_snapshot(sim: Simulation, navigator: Navigator) -> VehicleSnapshot:
    """Return what the vehicle's telemetry reports about ``sim`` now."""
    ap = sim.autopilot
    x = sim.estimate  # what PX4's estimator reports (``SensorNoise``; exact by default)
    euler = x[6:9]
    rates = body_rates_from_euler_rates(euler, x[9:12])
    q = quat_from_euler(float(euler[0]), float(euler[1]), float(euler[2]))
    att = _attitude_target_fields(ap)
    pos = _position_target_fields(ap)
    batt = _battery_fields(sim)
    status = int(MavState.CRITICAL if ap.failsafe
                 else MavState.ACTIVE if ap.armed else MavState.STANDBY)
    return VehicleSnapshot(
        t_s=float(sim.t_s),
        pos_ned_m=x[0:3].copy(),
        vel_ned_m_s=x[3:6].copy(),
        acc_ned_m_s2=np.asarray(sim.acc_ned_m_s2, dtype=float),
        specific_force_frd_m_s2=np.asarray(sim.specific_force_frd_m_s2, dtype=float),
        q_wxyz=q,
        euler_rad=euler.copy(),
        rates_frd_rad_s=rates,
        armed=bool(ap.armed),
        custom_mode=int(ap.mode.px4_custom_mode),
        landed_state=int(ap.landed_state),
        system_status=status,
        prearm_ok=prearm_ok(ap, euler) and (
            ap.mode is not FlightMode.AUTO_MISSION or navigator.mission_available()),
        geofence_present=navigator.geofence_present,
        geofence_breached=navigator.fence.breached,
        battery_voltage_v=batt[0],
        battery_current_a=batt[1],
        battery_remaining=batt[2],
        battery_consumed_mah=batt[3],
        att_target_type_mask=att[0],
        att_target_q_wxyz=att[1],
        att_target_rates_frd_rad_s=att[2],
        att_target_thrust_norm=att[3],
        pos_target_type_mask=pos[0],
        pos_target_pos_ned_m=pos[1],
        pos_target_vel_ned_m_s=pos[2],
        pos_target_acc_ned_m_s2=pos[3],
        pos_target_yaw_rad=pos[4],
        pos_target_yaw_rate_rad_s=pos[5],
        home_ned_m=np.asarray(ap.home_ned_m or (0.0, 0.0, 0.0), dtype=float),
    )


def prearm_ok(ap: Autopilot, euler_rad: FloatArray) -> bool:
    """Return True if ``Autopilot.arm`` would accept now (the PREARM_CHECK health bit)."""
    if ap.armed:
        return True
    if ap.mode in (FlightMode.AUTO_LAND, FlightMode.AUTO_RTL):
        return False
    if ap.mode is FlightMode.OFFBOARD and not ap.offboard_stream_ok:
        return False
    return math.cos(float(euler_rad[0])) * math.cos(float(euler_rad[1])) >= 0.5


def _battery_fields(sim: Simulation) -> tuple[float, float, float, float]:
    """Return (voltage V, current A or NaN, remaining 0..1, consumed mAh) of the battery model."""
    b = sim.scenario.battery
    remaining = float(sim.battery_remaining)
    consumed = 0.0 if b is None else (float(b.initial_soc) - remaining) * float(b.capacity_mah)
    return (float(sim.battery_voltage_v), float(sim.battery_current_a), remaining, consumed)


def _attitude_target_fields(ap: Autopilot) -> tuple[int, FloatArray, FloatArray, float]:
    a = ap.attitude_target
    return (
        int(a.type_mask),
        np.asarray(a.q_wxyz, dtype=float),
        np.asarray(a.body_rates_frd_rad_s, dtype=float),
        float(a.thrust_norm),
    )


def _position_target_fields(
    ap: Autopilot,
) -> tuple[int, FloatArray, FloatArray, FloatArray, float, float]:
    nan3 = np.full(3, math.nan)
    t = ap.position_target
    if t is None:
        return (_POS_IGNORE_ALL, nan3, nan3, nan3, math.nan, math.nan)
    mask = 0
    vecs = []
    for gi, v in enumerate((t.pos_ned_m, t.vel_ned_m_s, t.acc_ned_m_s2)):
        if v is None:
            mask |= 0b111 << (3 * gi)
            vecs.append(nan3)
        else:
            vecs.append(np.asarray(v, dtype=float))
    yaw = math.nan if t.yaw_rad is None else float(t.yaw_rad)
    yaw_rate = math.nan if t.yaw_rate_rad_s is None else float(t.yaw_rate_rad_s)
    if t.yaw_rad is None:
        mask |= 1024
    if t.yaw_rate_rad_s is None:
        mask |= 2048
    return (mask, vecs[0], vecs[1], vecs[2], yaw, yaw_rate)
