"""Property tests of the safety filter: no setpoint crosses tilt/thrust/rate limits or the fence."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pmpc_offboard.algorithm.layout import Interface
from pmpc_offboard.errors import ConfigError, InputError
from pmpc_offboard.service.safety import (
    SafetyFlag,
    SafetyLimits,
    clamp_to_geofence,
    filter_setpoint,
    thrust_direction,
    tilt_rad,
)

LIMITS = SafetyLimits(
    tilt_max_rad=math.radians(30.0),
    thrust_min_norm=0.1,
    thrust_max_norm=0.8,
    rate_max_rad_s=1.5,
    geofence_min_ned_m=(-5.0, -4.0, -6.0),
    geofence_max_ned_m=(5.0, 4.0, 0.5),
    altitude_floor_m=None,
)

wild = st.one_of(
    st.floats(-4.0, 4.0),
    st.sampled_from([math.nan, math.inf, -math.inf, 0.0, 1e6, -1e6]),
)
pos_f = st.floats(-8.0, 8.0)
vel_f = st.floats(-5.0, 5.0)
ang_f = st.floats(-1.2, 1.2)


@st.composite
def states(draw):
    x = np.zeros(12)
    x[0:3] = [draw(pos_f), draw(pos_f), draw(st.floats(-8.0, 1.0))]
    x[3:6] = [draw(vel_f), draw(vel_f), draw(vel_f)]
    x[6:9] = [draw(ang_f), draw(ang_f), draw(st.floats(-3.2, 3.2))]
    x[9:12] = [draw(st.floats(-2, 2)) for _ in range(3)]
    return x


def _outward(x, axis, sign, limits=LIMITS):
    lo, hi = limits.fence_lo[axis], limits.fence_hi[axis]
    p, v = x[axis], x[3 + axis]
    stop = p + v * abs(v) / (2 * limits.brake_m_s2)
    if sign > 0:
        return p > hi or ((p >= hi or stop >= hi) and v >= 0)
    return p < lo or ((p <= lo or stop <= lo) and v <= 0)


@settings(max_examples=400, deadline=None)
@given(states(), st.lists(wild, min_size=4, max_size=4), st.floats(0.0, 1.0))
def test_attitude_setpoints_never_cross_limits(x, u, hover):
    out = filter_setpoint(np.array(u), Interface.ATTITUDE, x, LIMITS, hover)
    thrust, roll, pitch, yaw = out.u
    # finite, thrust and tilt within the limits
    assert np.all(np.isfinite(out.u))
    assert LIMITS.thrust_min_norm <= thrust <= LIMITS.thrust_max_norm
    assert tilt_rad(roll, pitch) <= LIMITS.tilt_max_rad + 1e-9
    assert -math.pi <= yaw < math.pi
    # horizontal geofence: where the vehicle is (or will stop) outside, the thrust points inward
    n = thrust_direction(roll, pitch, yaw)
    for axis in (0, 1):
        for sign in (1.0, -1.0):
            if _outward(x, axis, sign):
                assert sign * n[axis] < 0.0, (axis, sign, n)
                assert out.flags & SafetyFlag.GEOFENCE_XY
    # vertical geofence: above the ceiling and climbing -> below hover thrust
    h = min(max(hover, LIMITS.thrust_min_norm), LIMITS.thrust_max_norm)
    if _outward(x, 2, -1.0):
        assert thrust <= h + 1e-12
    if _outward(x, 2, 1.0):
        assert thrust >= min(h, LIMITS.thrust_max_norm) - 1e-12


@settings(max_examples=300, deadline=None)
@given(states(), st.lists(wild, min_size=4, max_size=4), st.floats(0.0, 1.0))
def test_rates_setpoints_never_cross_limits(x, u, hover):
    out = filter_setpoint(np.array(u), Interface.RATES, x, LIMITS, hover)
    assert np.all(np.isfinite(out.u))
    assert LIMITS.thrust_min_norm <= out.u[0] <= LIMITS.thrust_max_norm
    assert np.linalg.norm(out.u[1:]) <= LIMITS.rate_max_rad_s + 1e-9
    roll, pitch = x[6], x[7]
    if tilt_rad(roll, pitch) > LIMITS.tilt_max_rad and not any(
        _outward(x, a, s) for a in (0, 1) for s in (1.0, -1.0)
    ):
        # beyond the tilt limit the commanded rates reduce the tilt: d/dt(cos φ cos θ) >= 0
        p, q, r = out.u[1:]
        dphi = p + (q * math.sin(roll) + r * math.cos(roll)) * math.tan(pitch)
        dtheta = q * math.cos(roll) - r * math.sin(roll)
        d = -math.sin(roll) * math.cos(pitch) * dphi - math.cos(roll) * math.sin(pitch) * dtheta
        assert d >= -1e-9


def test_nan_state_gives_level_hover():
    x = np.full(12, math.nan)
    out = filter_setpoint([0.5, 0.1, 0.1, 0.3], Interface.ATTITUDE, x, LIMITS, 0.4)
    assert out.flags & SafetyFlag.NON_FINITE
    np.testing.assert_allclose(out.u, [0.4, 0.0, 0.0, 0.3], atol=1e-12)


def test_inside_fence_small_setpoint_passes_unchanged():
    # GIVEN a vehicle at rest in the middle of the fence WHEN a modest setpoint comes
    x = np.zeros(12)
    x[2] = -2.0
    u = np.array([0.45, 0.1, -0.05, 0.2])
    out = filter_setpoint(u, Interface.ATTITUDE, x, LIMITS, 0.4)
    # THEN it is sent as is
    assert out.flags == SafetyFlag.NONE
    np.testing.assert_allclose(out.u, u, atol=1e-12)


def test_north_fence_brakes_with_nose_up():
    # GIVEN the vehicle 0.5 m from the north fence flying north at 2 m/s (stops beyond it)
    x = np.zeros(12)
    x[0], x[2], x[3] = 4.5, -2.0, 2.0
    # WHEN the controller asks for more northward acceleration (nose down = negative pitch)
    out = filter_setpoint([0.5, 0.0, -0.3, 0.0], Interface.ATTITUDE, x, LIMITS, 0.4)
    # THEN the setpoint is nose up (pitch > 0 at yaw 0 accelerates south in NED/FRD)
    assert out.flags & SafetyFlag.GEOFENCE_XY
    assert out.u[2] > 0.0


def test_tilt_is_scaled_keeping_the_direction():
    x = np.zeros(12)
    x[2] = -2.0
    out = filter_setpoint([0.5, 0.6, 0.6, 1.0], Interface.ATTITUDE, x, LIMITS, 0.4)
    n_in = thrust_direction(0.6, 0.6, 1.0)
    n_out = thrust_direction(out.u[1], out.u[2], out.u[3])
    assert out.flags & SafetyFlag.TILT
    assert tilt_rad(out.u[1], out.u[2]) == pytest.approx(LIMITS.tilt_max_rad, abs=1e-6)
    h_in, h_out = n_in[:2] / np.linalg.norm(n_in[:2]), n_out[:2] / np.linalg.norm(n_out[:2])
    np.testing.assert_allclose(h_in, h_out, atol=1e-9)


@given(st.lists(st.floats(-50, 50), min_size=3, max_size=3))
def test_clamp_to_geofence_keeps_references_inside(p):
    c = clamp_to_geofence(p, LIMITS, margin_m=0.5)
    assert np.all(c >= LIMITS.fence_lo + 0.5 - 1e-12) and np.all(c <= LIMITS.fence_hi - 0.5 + 1e-12)


def test_bad_limits_and_bad_shapes_are_rejected():
    with pytest.raises(ConfigError, match="tilt_max_rad"):
        SafetyLimits(tilt_max_rad=2.0)
    with pytest.raises(ConfigError, match="thrust"):
        SafetyLimits(thrust_min_norm=0.9, thrust_max_norm=0.5)
    with pytest.raises(ConfigError, match="geofence"):
        SafetyLimits(geofence_min_ned_m=(1.0, 0.0, 0.0), geofence_max_ned_m=(0.0, 1.0, 1.0))
    with pytest.raises(InputError, match="u must"):
        filter_setpoint([0.5, 0.0], Interface.ATTITUDE, np.zeros(12), LIMITS, 0.4)
    with pytest.raises(InputError, match="interface"):
        filter_setpoint([0.5, 0, 0, 0], Interface.TORQUE, np.zeros(12), LIMITS, 0.4)


FLOORED = SafetyLimits(
    tilt_max_rad=math.radians(30.0),
    thrust_min_norm=0.1,
    thrust_max_norm=0.8,
    rate_max_rad_s=1.5,
    geofence_min_ned_m=(-5.0, -4.0, -6.0),
    geofence_max_ned_m=(5.0, 4.0, 0.5),
    altitude_floor_m=0.3,
)


@st.composite
def low_states(draw):
    """States near the ground: 0..1.2 m above the origin, sinking or climbing."""
    x = draw(states())
    x[0:2] = [draw(st.floats(-3.0, 3.0)), draw(st.floats(-3.0, 3.0))]
    x[2] = -draw(st.floats(0.0, 1.2))
    x[5] = draw(st.floats(-1.0, 3.0))
    return x


@settings(max_examples=400, deadline=None)
@given(low_states(), st.lists(wild, min_size=4, max_size=4), st.floats(0.1, 0.7))
def test_near_the_floor_no_attitude_setpoint_lets_the_vehicle_descend(x, u, hover):
    out = filter_setpoint(np.array(u), Interface.ATTITUDE, x, FLOORED, hover)
    thrust, roll, pitch, _ = out.u
    assert FLOORED.thrust_min_norm <= thrust <= FLOORED.thrust_max_norm
    assert tilt_rad(roll, pitch) <= FLOORED.tilt_max_rad + 1e-9
    height, v_down = -x[2], x[5]
    stop = height - max(v_down, 0.0) ** 2 / (2 * FLOORED.brake_m_s2)
    if v_down > -FLOORED.floor_climb_m_s and (height <= 0.3 or stop <= 0.3):
        # THEN the vertical thrust is a climb: 1.25 x hover, or all the thrust limit gives
        assert out.flags & SafetyFlag.ALTITUDE_FLOOR
        vertical = thrust * math.cos(roll) * math.cos(pitch)
        assert vertical >= min(1.25 * hover, FLOORED.thrust_max_norm) * (1 - 1e-9)
    elif height > 0.3 and stop > 0.3:
        assert not out.flags & SafetyFlag.ALTITUDE_FLOOR


@settings(max_examples=300, deadline=None)
@given(low_states(), st.lists(wild, min_size=4, max_size=4), st.floats(0.1, 0.7))
def test_near_the_floor_rates_setpoints_level_and_climb(x, u, hover):
    out = filter_setpoint(np.array(u), Interface.RATES, x, FLOORED, hover)
    assert FLOORED.thrust_min_norm <= out.u[0] <= FLOORED.thrust_max_norm
    assert np.linalg.norm(out.u[1:]) <= FLOORED.rate_max_rad_s + 1e-9
    height, v_down = -x[2], x[5]
    stop = height - max(v_down, 0.0) ** 2 / (2 * FLOORED.brake_m_s2)
    if v_down > -FLOORED.floor_climb_m_s and (height <= 0.3 or stop <= 0.3):
        roll, pitch = x[6], x[7]
        vertical = out.u[0] * math.cos(roll) * math.cos(pitch)
        # the climb thrust at the present tilt, and beyond the tilt the floor allows the rates
        # bring the vehicle level (d/dt cos φ cos θ >= 0)
        assert vertical >= min(1.25 * hover, FLOORED.thrust_max_norm * math.cos(roll)
                               * math.cos(pitch)) * (1 - 1e-9)
        tilt_ok = math.acos(min(1.25 * hover / FLOORED.thrust_max_norm, 1.0))
        if tilt_rad(roll, pitch) > min(FLOORED.tilt_max_rad, tilt_ok) + 1e-9:
            p, q, r = out.u[1:]
            dphi = p + (q * math.sin(roll) + r * math.cos(roll)) * math.tan(pitch)
            dtheta = q * math.cos(roll) - r * math.sin(roll)
            d = (-math.sin(roll) * math.cos(pitch) * dphi
                 - math.cos(roll) * math.sin(pitch) * dtheta)
            assert d >= -1e-9


def test_at_the_floor_a_descent_command_becomes_a_climb_keeping_its_direction():
    # GIVEN 0.25 m up, sinking at 0.5 m/s, and a setpoint that cuts thrust and tilts 30°
    x = np.zeros(12)
    x[2], x[5] = -0.25, 0.5
    hover = 0.6
    out = filter_setpoint([0.1, 0.0, -0.5, 0.0], Interface.ATTITUDE, x, FLOORED, hover)
    # THEN the tilt is cut to what the 0.8 thrust limit can carry at 1.25 x hover, the pitch
    # keeps its sign (the horizontal direction), and the vertical thrust is the climb
    thrust, roll, pitch, _ = out.u
    assert out.flags & SafetyFlag.ALTITUDE_FLOOR
    assert math.cos(tilt_rad(roll, pitch)) == pytest.approx(0.75 / 0.8, abs=1e-9)
    assert pitch < 0.0
    assert thrust * math.cos(tilt_rad(roll, pitch)) == pytest.approx(0.75, abs=1e-9)
    # AND higher up, with no floor set, the same setpoint passes (only the thrust limit acts)
    x[2] = -2.0
    assert not filter_setpoint([0.1, 0.0, -0.5, 0.0], Interface.ATTITUDE, x, FLOORED,
                               hover).flags & SafetyFlag.ALTITUDE_FLOOR
    x[2] = -0.25
    plain = filter_setpoint([0.1, 0.0, -0.5, 0.0], Interface.ATTITUDE, x, LIMITS, hover)
    assert plain.u[0] == pytest.approx(0.1)


def test_the_floor_is_validated():
    with pytest.raises(ConfigError, match="altitude_floor_m"):
        SafetyLimits(altitude_floor_m=-1.0)
    with pytest.raises(ConfigError, match="floor_climb_m_s"):
        SafetyLimits(floor_climb_m_s=math.nan)
