import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from pmpc_offboard import frames

angle = st.floats(-math.pi + 1e-3, math.pi - 1e-3)
pitch = st.floats(-1.4, 1.4)
rate = st.floats(-5, 5)


@given(angle, pitch, angle)
def test_quaternion_euler_round_trip(r, p, y):
    q = frames.quat_from_euler(r, p, y)
    assert np.isclose(np.linalg.norm(q), 1.0)
    np.testing.assert_allclose(frames.euler_from_quat(q), [r, p, y], atol=1e-9)
    np.testing.assert_allclose(frames.rotation_from_quat(q), frames.rotation_from_euler(r, p, y),
                               atol=1e-12)


@given(angle, pitch, angle, rate, rate, rate)
def test_body_and_euler_rates_are_inverse(r, p, y, a, b, c):
    e = [r, p, y]
    back = frames.body_rates_from_euler_rates(e, frames.euler_rates_from_body_rates(e, [a, b, c]))
    np.testing.assert_allclose(back, [a, b, c], atol=1e-8)


def test_ned_frd_directions():
    # GIVEN a positive pitch (nose up), THEN the body x axis points up (negative NED z)
    r = frames.rotation_from_euler(0.0, 0.3, 0.0)
    assert (r @ [1, 0, 0])[2] < 0
    # GIVEN a positive roll (right wing down), THEN the body y axis points down (positive NED z)
    r = frames.rotation_from_euler(0.3, 0.0, 0.0)
    assert (r @ [0, 1, 0])[2] > 0
    # GIVEN yaw of +90 deg, THEN the nose points east
    r = frames.rotation_from_euler(0.0, 0.0, math.pi / 2)
    np.testing.assert_allclose(r @ [1, 0, 0], [0, 1, 0], atol=1e-12)


def test_wrap_angle():
    np.testing.assert_allclose(frames.wrap_angle([3 * math.pi / 2, -3 * math.pi / 2, 0.1]),
                               [-math.pi / 2, math.pi / 2, 0.1])
