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


def test_array_forms_match_the_one_vector_forms():
    rng = np.random.default_rng(0)
    euler = rng.uniform([-1, -1.4, -3.1], [1, 1.4, 3.1], size=(200, 3))
    rates = rng.normal(size=(200, 3))
    vec = frames.euler_rates_from_body_rates_array(euler, rates)
    ref = np.stack([frames.euler_rates_from_body_rates(e, r)
                    for e, r in zip(euler, rates, strict=True)])
    assert np.allclose(vec, ref, atol=1e-12)
    q = rng.normal(size=(200, 4))
    ref_e = np.stack([frames.euler_from_quat(x) for x in q])
    assert np.allclose(frames.euler_from_quat_array(q), ref_e, atol=1e-12)


@given(angle, pitch, angle, angle, pitch, angle)
def test_float_tuple_quaternion_forms_agree_with_the_rotation_matrices(r, p, y, r2, p2, y2):
    a = frames.quat_from_euler_f(r, p, y)
    b = frames.quat_from_euler_f(r2, p2, y2)
    ra, rb = frames.rotation_from_euler(r, p, y), frames.rotation_from_euler(r2, p2, y2)
    # the product rotates by b then a; the conjugate is the inverse
    np.testing.assert_allclose(frames.rotation_from_quat(frames.quat_mul_f(a, b)), ra @ rb,
                               atol=1e-12)
    np.testing.assert_allclose(frames.rotation_from_quat(frames.quat_conj_f(a)), ra.T, atol=1e-12)
    np.testing.assert_allclose(frames.body_z_in_world_f(a), ra[:, 2], atol=1e-12)
    np.testing.assert_allclose(frames.world_z_in_body_f(a), ra[2, :], atol=1e-12)
    # the shortest rotation between the two body z axes takes one onto the other
    za, zb = frames.body_z_in_world_f(a), frames.body_z_in_world_f(b)
    qab = frames.quat_between_f(za, zb)
    np.testing.assert_allclose(frames.rotation_from_quat(qab) @ za, zb, atol=1e-9)


@given(angle, pitch, angle)
def test_attitude_from_body_z_and_heading_reproduces_the_attitude(r, p, y):
    # GIVEN an attitude tilted less than 90 deg, WHEN rebuilt from its body z axis and its
    # heading THEN it is the same attitude (the Euler heading of a ZYX attitude is its yaw)
    r, p = 0.5 * r, 0.5 * p
    q = frames.quat_from_euler_f(r, p, y)
    back = frames.quat_from_body_z_yaw_f(frames.body_z_in_world_f(q), y)
    np.testing.assert_allclose(frames.rotation_from_quat(back), frames.rotation_from_euler(r, p, y),
                               atol=1e-9)


@given(angle, pitch, rate, rate, rate)
def test_float_tuple_body_rates_equal_the_numpy_form(r, p, a, b, c):
    got = frames.body_rates_from_euler_rates_f(r, p, a, b, c)
    assert tuple(frames.body_rates_from_euler_rates([r, p, 0.0], [a, b, c])) == got
