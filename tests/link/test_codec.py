"""Tests of pmpc_offboard.link.codec: typed decode with drop reasons, checked encoders, units."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from pmpc_offboard.errors import InputError
from pmpc_offboard.frames import quat_from_euler
from pmpc_offboard.link import codec
from pmpc_offboard.link.codec import TorqueScale
from pmpc_offboard.link.decoding import (
    Attitude,
    AttitudeQuaternion,
    AttitudeSetpoint,
    BatteryStatus,
    CommandAck,
    ExtendedSysState,
    Heartbeat,
    LocalPosition,
    Odometry,
    PositionSetpoint,
    StatusText,
    SysStatus,
    TorqueSetpoint,
    decode,
    decode_torque_target,
)
from pmpc_offboard.link.transport import DropReason
from pmpc_offboard.px4_modes import PX4_MODES, px4_custom_mode, px4_mode_name

any_float = st.floats(allow_nan=True, allow_infinity=True, width=32)
finite32 = st.floats(-1e3, 1e3, allow_nan=False, width=32)


def wire(msg):
    """Pack as a vehicle would and parse back: what the codec really sees."""
    tx = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    rx = mavlink.MAVLink(None)
    (out,) = rx.parse_buffer(msg.pack(tx))
    return out


def f32(x: float) -> float:
    return float(np.float32(x))


# -- modes ------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", sorted(PX4_MODES))
def test_every_px4_mode_round_trips_through_custom_mode(name: str) -> None:
    main, sub = PX4_MODES[name]
    assert px4_mode_name(1, px4_custom_mode(main, sub)) == name


def test_px4_mode_table_matches_px4_numbers() -> None:
    assert px4_custom_mode(*PX4_MODES["OFFBOARD"]) == 6 << 16
    assert PX4_MODES["AUTO_LOITER"] == (4, 3) and PX4_MODES["AUTO_LAND"] == (4, 6)
    assert px4_mode_name(0, 6 << 16) == "UNKNOWN"  # custom-mode flag missing
    assert px4_mode_name(1, 42 << 16) == "UNKNOWN"


def test_heartbeat_decodes_armed_and_mode() -> None:
    hb = decode(wire(mavlink.MAVLink_heartbeat_message(2, 12, 129, 6 << 16, 4, 3))).value
    assert hb == Heartbeat(2, 12, 129, 6 << 16, 4, True, "OFFBOARD")


# -- telemetry --------------------------------------------------------------------------------
def test_local_position_is_si_ned_with_time_in_seconds() -> None:
    v = decode(wire(mavlink.MAVLink_local_position_ned_message(1500, 1, 2, -3, 0.5, -0.5, 1))).value
    assert v == LocalPosition(1.5, (1.0, 2.0, -3.0), (0.5, -0.5, 1.0))


def test_attitude_and_quaternion_decode() -> None:
    a = decode(wire(mavlink.MAVLink_attitude_message(20, 0.1, -0.2, 3.0, 0.5, 0.25, -1))).value
    assert isinstance(a, Attitude) and a.t_s == 0.02
    assert a.euler_rad == pytest.approx((0.1, -0.2, 3.0), abs=1e-6)
    assert a.rates_frd_rad_s == (0.5, 0.25, -1.0)
    q = quat_from_euler(0.1, 0.2, 0.3) * 1.01  # slightly off unit: renormalised
    aq = decode(wire(mavlink.MAVLink_attitude_quaternion_message(5, *q, 0, 0, 0.5))).value
    assert isinstance(aq, AttitudeQuaternion)
    assert np.linalg.norm(aq.q_wxyz) == pytest.approx(1.0)
    assert aq.q_wxyz == pytest.approx(tuple(quat_from_euler(0.1, 0.2, 0.3)), abs=1e-6)


def test_odometry_body_velocity_is_rotated_to_ned() -> None:
    # GIVEN yaw 90° (nose east) and 1 m/s forward in body FRD
    q = quat_from_euler(0.0, 0.0, math.pi / 2)
    nan21 = [math.nan] * 21
    msg = mavlink.MAVLink_odometry_message(2_000_000, 1, 12, 1, 2, -3, q, 1.0, 0, 0, 0, 0, 0.1,
                                           nan21, nan21)
    o = decode(wire(msg)).value
    # THEN the NED velocity points east
    assert isinstance(o, Odometry) and o.t_s == 2.0
    assert o.vel_ned_m_s == pytest.approx((0.0, 1.0, 0.0), abs=1e-6)
    assert o.pos_ned_m == (1.0, 2.0, -3.0)
    bad = mavlink.MAVLink_odometry_message(0, 8, 12, 0, 0, 0, q, 0, 0, 0, 0, 0, 0, nan21, nan21)
    d = decode(wire(bad))
    assert d.reason is DropReason.UNSUPPORTED_FRAME


def test_status_messages_convert_units_and_unknowns() -> None:
    s = decode(wire(mavlink.MAVLink_sys_status_message(
        1, 2, 3, 0, 15800, 1234, 87, 25, 0, 0, 0, 0, 0))).value
    assert s == SysStatus(1, 2, 3, 15.8, 12.34, 0.87, 0.0025)
    s2 = decode(wire(mavlink.MAVLink_sys_status_message(
        0, 0, 0, 0, 0xFFFF, -1, -1, 0, 0, 0, 0, 0, 0))).value
    assert isinstance(s2, SysStatus)
    assert (s2.voltage_v, s2.current_a, s2.remaining_frac) == (None, None, None)
    cells = [4000, 4100, 4200] + [0xFFFF] * 7
    b = decode(wire(mavlink.MAVLink_battery_status_message(
        0, 0, 0, 2512, cells, 500, 1000, -1, 50))).value
    assert b == BatteryStatus(0, pytest.approx(12.3), 5.0, 0.5, 3600.0, 25.12)
    assert decode(wire(mavlink.MAVLink_extended_sys_state_message(0, 2))).value == \
        ExtendedSysState(2, 0)
    assert decode(wire(mavlink.MAVLink_command_ack_message(400, 2, 0, 0, 1, 191))).value == \
        CommandAck(400, 2, 0, 0, 1, 191)
    assert decode(wire(mavlink.MAVLink_statustext_message(4, b"Arming denied"))).value == \
        StatusText(4, "Arming denied")


def test_unhandled_messages_are_ignored_not_dropped() -> None:
    d = decode(wire(mavlink.MAVLink_vfr_hud_message(1, 2, 3, 4, 5, 6)))
    assert d.value is None and d.reason is None and not d.dropped


@pytest.mark.parametrize(
    ("msg", "reason", "field"),
    [
        (mavlink.MAVLink_local_position_ned_message(0, math.nan, 0, 0, 0, 0, 0),
         DropReason.NON_FINITE, "pos_ned_m[0]"),
        (mavlink.MAVLink_local_position_ned_message(0, 0, 0, 0, 0, math.inf, 0),
         DropReason.NON_FINITE, "vel_ned_m_s[1]"),
        (mavlink.MAVLink_local_position_ned_message(0, 0, 0, 0, 0, 0, 5000),
         DropReason.OUT_OF_RANGE, "vel_ned_m_s[2]"),
        (mavlink.MAVLink_attitude_message(0, 0, 2.0, 0, 0, 0, 0),
         DropReason.OUT_OF_RANGE, "pitch"),
        (mavlink.MAVLink_attitude_quaternion_message(0, 0.5, 0, 0, 0, 0, 0, 0),
         DropReason.OUT_OF_RANGE, "q_wxyz"),
        (mavlink.MAVLink_extended_sys_state_message(0, 9),
         DropReason.OUT_OF_RANGE, "landed_state"),
    ],
)
def test_non_finite_and_out_of_range_telemetry_is_dropped_with_reason(msg, reason, field) -> None:
    d = decode(wire(msg))
    assert d.value is None and d.reason is reason and d.field.startswith(field)


@settings(max_examples=150, deadline=None)
@given(st.lists(any_float, min_size=13, max_size=13), st.integers(0, 2**32 - 1))
def test_fuzzed_float_fields_never_raise_and_accepted_values_are_finite(xs, t_ms) -> None:
    msgs = [
        mavlink.MAVLink_local_position_ned_message(t_ms, *xs[:6]),
        mavlink.MAVLink_attitude_message(t_ms, *xs[:6]),
        mavlink.MAVLink_attitude_quaternion_message(t_ms, *xs[:7]),
        mavlink.MAVLink_odometry_message(t_ms, 1, 12, *xs[:3], xs[3:7], *xs[7:13],
                                         [0.0] * 21, [0.0] * 21),
        mavlink.MAVLink_set_attitude_target_message(t_ms, 1, 1, 0, xs[:4], *xs[4:8]),
    ]
    for m in msgs:
        d = decode(wire(m))
        if d.value is None:
            assert d.reason in (DropReason.NON_FINITE, DropReason.OUT_OF_RANGE)
        else:
            flat = np.array([x for x in _floats(d.value)], dtype=float)
            assert np.all(np.isfinite(flat))
    d0 = decode(wire(msgs[0]))
    if not all(math.isfinite(x) for x in xs[:6]):
        assert d0.dropped and d0.value is None
    elif all(abs(x) <= 1e6 for x in xs[:3]) and all(abs(x) <= 300 for x in xs[3:6]):
        assert isinstance(d0.value, LocalPosition)
        assert d0.value.pos_ned_m == tuple(f32(x) for x in xs[:3])


def _floats(value):
    for v in value.__dict__.values():
        if isinstance(v, float):
            yield v
        elif isinstance(v, tuple):
            yield from (x for x in v if isinstance(x, float))


# -- encoders ---------------------------------------------------------------------------------
@settings(max_examples=100, deadline=None)
@given(st.floats(-3.1, 3.1), st.floats(-1.5, 1.5), st.floats(-3.1, 3.1), st.floats(0, 1),
       st.one_of(st.none(), st.lists(st.floats(-20, 20), min_size=3, max_size=3)),
       st.integers(0, 2**32 - 1))
def test_attitude_target_round_trips_in_si_units(roll, pitch, yaw, thrust, rates, t_ms) -> None:
    q = quat_from_euler(roll, pitch, yaw)
    msg = codec.attitude_target_msg(q, thrust, rates, time_boot_ms=t_ms, target_system=3)
    sp = decode(wire(msg)).value
    assert isinstance(sp, AttitudeSetpoint)
    assert sp.time_boot_ms == t_ms and sp.target_system == 3 and sp.target_component == 1
    assert sp.q_wxyz == pytest.approx(tuple(q), abs=1e-6)
    assert sp.thrust_norm == pytest.approx(thrust, abs=1e-6)
    if rates is None:
        assert sp.type_mask == 7 and sp.rates_frd_rad_s == (None, None, None)
    else:
        assert sp.type_mask == 0
        assert sp.rates_frd_rad_s == pytest.approx([f32(r) for r in rates])


def test_rates_target_uses_type_mask_128() -> None:
    sp = decode(wire(codec.rates_target_msg([0.1, -0.2, 0.3], 0.6))).value
    assert isinstance(sp, AttitudeSetpoint)
    assert sp.type_mask == 128 and sp.q_wxyz is None
    assert sp.rates_frd_rad_s == pytest.approx((0.1, -0.2, 0.3))
    assert sp.thrust_norm == pytest.approx(0.6)


def test_position_target_builds_the_mavsdk_type_masks() -> None:
    m = codec.position_target_msg(pos_ned_m=[1, 2, -3], yaw_rad=0.5)
    assert m.type_mask == 0x9F8 and m.coordinate_frame == 1
    sp = decode(wire(m)).value
    assert isinstance(sp, PositionSetpoint)
    assert sp.pos_ned_m == (1.0, 2.0, -3.0) and sp.vel_ned_m_s is None
    assert sp.yaw_rad == pytest.approx(0.5) and sp.yaw_rate_rad_s is None
    v = codec.position_target_msg(vel_ned_m_s=[1, 0, 0], yaw_rate_rad_s=0.1)
    assert v.type_mask == 0x5C7  # position, accel and yaw ignored
    assert all(math.isfinite(x) for x in (v.x, v.y, v.z, v.yaw))  # ignored fields are 0, not NaN
    with pytest.raises(InputError, match="at least one"):
        codec.position_target_msg()


@settings(max_examples=100, deadline=None)
@given(st.floats(0, 40), st.floats(-10, 10), st.floats(-10, 10), st.floats(-1, 1))
def test_torque_target_round_trips_the_papers_u(u1, u2, u3, u4) -> None:
    scale = TorqueScale()
    msg = codec.actuator_target_msg([u1, u2, u3, u4], scale, time_usec=123)
    sp = decode_torque_target(wire(msg), scale)
    assert isinstance(sp, TorqueSetpoint)
    assert sp.u_torque == pytest.approx((u1, u2, u3, u4), abs=1e-5)
    assert sp.t_s == pytest.approx(123e-6)


@pytest.mark.parametrize(
    ("call", "field"),
    [
        (lambda: codec.attitude_target_msg([1, 0, 0, 0], math.nan), "thrust_norm"),
        (lambda: codec.attitude_target_msg([1, 0, 0, 0], 1.5), "thrust_norm"),
        (lambda: codec.attitude_target_msg([1, 0, 0, 0], -0.1), "thrust_norm"),
        (lambda: codec.attitude_target_msg([math.nan, 0, 0, 0], 0.5), "q_wxyz"),
        (lambda: codec.attitude_target_msg([0.5, 0, 0, 0], 0.5), "unit quaternion"),
        (lambda: codec.attitude_target_msg([1, 0, 0], 0.5), "4 components"),
        (lambda: codec.attitude_target_msg([1, 0, 0, 0], 0.5, [0, math.inf, 0]),
         "body_rates_frd_rad_s"),
        (lambda: codec.rates_target_msg([0, 0, 50], 0.5), "rates_frd_rad_s"),
        (lambda: codec.position_target_msg(pos_ned_m=[0, math.nan, 0]), "pos_ned_m"),
        (lambda: codec.position_target_msg(yaw_rad=math.inf), "yaw_rad"),
        (lambda: codec.actuator_target_msg([50, 0, 0, 0], TorqueScale()), "U1_N"),
        (lambda: codec.actuator_target_msg([10, 0, 0, math.nan], TorqueScale()), "u_torque"),
        (lambda: codec.command_long(400, [math.inf]), "param1"),
        (lambda: codec.attitude_target_msg([1, 0, 0, 0], 0.5, time_boot_ms=-1), "time_boot_ms"),
        (lambda: TorqueScale(u1_max_n=0.0), "u1_max_n"),
    ],
)
def test_encoders_refuse_non_finite_and_out_of_range_values(call, field) -> None:
    with pytest.raises(InputError, match=field.replace("(", r"\(")):
        call()


@settings(max_examples=100, deadline=None)
@given(st.lists(any_float, min_size=4, max_size=4), any_float,
       st.lists(any_float, min_size=3, max_size=3))
def test_no_encoded_setpoint_ever_carries_a_non_finite_value(q, thrust, rates) -> None:
    for make in (lambda: codec.attitude_target_msg(q, thrust, rates),
                 lambda: codec.rates_target_msg(rates, thrust),
                 lambda: codec.position_target_msg(pos_ned_m=rates, yaw_rad=thrust)):
        try:
            msg = make()
        except InputError:
            continue
        values = [v for k in msg.get_fieldnames() for v in np.ravel(getattr(msg, k))]
        assert all(math.isfinite(float(v)) for v in values)


def test_command_long_pads_params_and_allows_nan_for_unused() -> None:
    m = wire(codec.command_long(21, [0, 0, 0, math.nan], target_system=1, confirmation=2))
    assert (m.command, m.confirmation, m.param1) == (21, 2, 0.0)
    assert math.isnan(m.param4) and m.param7 == 0.0


def test_companion_heartbeat_is_an_onboard_controller() -> None:
    m = wire(codec.heartbeat_msg())
    assert (m.type, m.autopilot, m.system_status, m.mavlink_version) == (18, 8, 4, 3)
