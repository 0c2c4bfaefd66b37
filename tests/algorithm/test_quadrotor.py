import dataclasses

import numpy as np
import pytest

from pmpc_offboard.algorithm.layout import (
    NU,
    NX,
    PITCH,
    ROLL,
    ROLL_RATE,
    VX,
    VY,
    VZ,
    YAW,
    Interface,
)
from pmpc_offboard.algorithm.quadrotor import (
    THRUST_MAX_N,
    THRUST_MIN_N,
    AttitudeLoopModel,
    DiscreteModel,
    QuadrotorParams,
    RatesLoopModel,
    TorqueModel,
    input_bounds,
    nominal_model,
)
from pmpc_offboard.errors import ConfigError, InputError

INTERFACES = [Interface.TORQUE, Interface.ATTITUDE, Interface.RATES]


def _random_point(rng: np.random.Generator, iface: Interface, b: int) -> tuple:
    lo, hi = input_bounds(iface)
    lo, hi = np.where(np.isfinite(lo), lo, -1.0), np.where(np.isfinite(hi), hi, 1.0)
    x = rng.normal(size=(b, NX)) * 0.3
    u = lo + (hi - lo) * rng.uniform(size=(b, NU))
    if iface is Interface.ATTITUDE:
        u[:, 3] = x[:, YAW] + rng.normal(size=b) * 0.5  # stay away from the ±π wrap of the error
    return x, u


@pytest.mark.parametrize("iface", INTERFACES)
def test_jacobians_match_central_differences(iface: Interface) -> None:
    # GIVEN a nominal model and random states/inputs within the bounds
    rng = np.random.default_rng(1)
    model = nominal_model(iface)
    x, u = _random_point(rng, iface, 6)
    # WHEN linearised analytically and by central differences
    f, a, b = model.linearize(x, u)
    eps = 1e-6
    a_fd = np.zeros_like(a)
    b_fd = np.zeros_like(b)
    for i in range(NX):
        d = np.zeros(NX)
        d[i] = eps
        a_fd[:, :, i] = (model.predict(x + d, u) - model.predict(x - d, u)) / (2 * eps)
    for i in range(NU):
        d = np.zeros(NU)
        d[i] = eps
        b_fd[:, :, i] = (model.predict(x, u + d) - model.predict(x, u - d)) / (2 * eps)
    # THEN they agree to the finite-difference error and f is the prediction
    np.testing.assert_allclose(f, model.predict(x, u), rtol=0, atol=1e-14)
    np.testing.assert_allclose(a, a_fd, rtol=0, atol=1e-7)
    np.testing.assert_allclose(b, b_fd, rtol=0, atol=1e-7 * max(1.0, np.abs(b).max()))


@pytest.mark.parametrize("iface", INTERFACES)
def test_substeps_compose_jacobians(iface: Interface) -> None:
    rng = np.random.default_rng(2)
    model = nominal_model(iface, substeps=3)
    x, u = _random_point(rng, iface, 3)
    f, a, _ = model.linearize(x, u)
    eps = 1e-6
    d = np.zeros(NX)
    d[ROLL] = eps
    col = (model.predict(x + d, u) - model.predict(x - d, u)) / (2 * eps)
    np.testing.assert_allclose(a[:, :, ROLL], col, atol=1e-7)
    # 3 RK4 substeps of one 20 ms period ~ 1 RK4 step (the fastest inner-loop pole, ~33 /s,
    # gives λ·dt ≈ 0.7: one RK4 step is within a few 0.1 % even at these extreme inputs)
    np.testing.assert_allclose(f, nominal_model(iface).predict(x, u), rtol=5e-3, atol=2e-4)


@pytest.mark.parametrize("iface", INTERFACES)
def test_trim_input_is_an_equilibrium(iface: Interface) -> None:
    model = nominal_model(iface)
    x = np.zeros(NX)
    x[:3] = [1.0, -2.0, -3.0]
    x[YAW] = 0.7
    nxt = model.predict(x[None], model.trim_input(x)[None])[0]
    np.testing.assert_allclose(nxt, x, atol=1e-12)
    assert isinstance(model, DiscreteModel)
    assert model.interface is iface
    assert model.dt_s == pytest.approx(0.02)


def test_ned_frd_signs_attitude_model() -> None:
    # GIVEN hover at rest, level
    model = AttitudeLoopModel()
    p = model.params
    x = np.zeros(NX)
    hover = model.trim_input(x)
    # nose-up pitch with hover thrust accelerates south (−x_n); right-wing-down roll goes east
    xp = x.copy()
    xp[PITCH] = 0.1
    assert model.predict(xp[None], hover[None])[0, VX] < 0.0
    xr = x.copy()
    xr[ROLL] = 0.1
    assert model.predict(xr[None], hover[None])[0, VY] > 0.0
    # more thrust climbs: vz (down) becomes negative
    up = hover.copy()
    up[0] += 0.1
    vz = model.predict(x[None], up[None])[0, VZ]
    expected = -(0.1 * (p.thrust_max_n - p.thrust_min_n) / p.mass_kg) * model.dt_s
    assert vz == pytest.approx(expected, rel=1e-9)
    # a roll setpoint makes the roll rate grow in its direction
    roll_sp = hover.copy()
    roll_sp[1] = 0.2
    assert model.predict(x[None], roll_sp[None])[0, ROLL_RATE] > 0.0


def test_torque_model_is_eq1_in_ned() -> None:
    # GIVEN eq. (1) at a tilted state: compare the continuous derivative with the formula
    model = TorqueModel()
    p = model.params
    phi, th, psi = 0.1, -0.2, 0.3
    x = np.zeros(NX)
    x[6:9] = [phi, th, psi]
    x[9:12] = [0.05, -0.04, 0.03]
    u = np.array([0.8, 0.01, -0.02, 1e-4])
    xdot = model.derivative(x[None], u[None])[0][0]
    c, s = np.cos, np.sin
    ax = -(c(phi) * s(th) * c(psi) + s(phi) * s(psi)) * u[0] / p.mass_kg
    az = p.gravity_m_s2 - c(phi) * c(th) * u[0] / p.mass_kg
    ix = p.inertia_kg_m2[0]
    assert xdot[3] == pytest.approx(ax)
    assert xdot[5] == pytest.approx(az)
    assert xdot[9] == pytest.approx(p.arm_length_m * u[1] / ix)  # I_x = I_y = I_z: no coupling
    assert xdot[11] == pytest.approx(u[3] / p.inertia_kg_m2[2])


def test_rates_model_converges_to_setpoint() -> None:
    model = RatesLoopModel()
    x = np.zeros(NX)
    u = model.trim_input(x)
    u[1] = 0.2
    for _ in range(50):  # 1 s = 20 τ
        x = model.predict(x[None], u[None])[0]
    assert x[ROLL_RATE] == pytest.approx(0.2, rel=1e-3)


def test_params_defaults_and_thrust_map() -> None:
    p = QuadrotorParams()
    assert p.thrust_min_n == pytest.approx(THRUST_MIN_N)
    # hover at 500 rad/s, bounds at 110 and 860 rad/s: T ∝ ω²
    assert p.hover_thrust_n / p.thrust_max_n == pytest.approx((500 / 860) ** 2)
    ratio = THRUST_MIN_N / THRUST_MAX_N
    assert ratio == pytest.approx((110 / 860) ** 2)
    assert float(p.thrust_n(p.hover_thrust_norm)) == pytest.approx(p.hover_thrust_n)


def test_perturbed_is_five_percent_off_and_seeded() -> None:
    p = QuadrotorParams()
    q1 = p.perturbed(np.random.default_rng(7))
    q2 = p.perturbed(np.random.default_rng(7))
    assert q1 == q2
    for name in ("mass_kg", "arm_length_m", "thrust_max_n", "rotor_inertia_kg_m2"):
        ratio = getattr(q1, name) / getattr(p, name)
        assert abs(ratio - 1.0) == pytest.approx(0.05)
    assert q1.gravity_m_s2 == p.gravity_m_s2
    with pytest.raises(ConfigError, match="fraction"):
        p.perturbed(np.random.default_rng(0), fraction=1.5)


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("mass_kg", -1.0),
        ("mass_kg", float("nan")),
        ("arm_length_m", 0.0),
        ("thrust_max_n", 0.01),
        ("attitude_damping", -0.1),
        ("inertia_kg_m2", (1.0, 1.0)),
    ],
)
def test_params_reject_bad_values_naming_the_field(field: str, value: object) -> None:
    with pytest.raises(ConfigError, match=field.split("_")[0]):
        dataclasses.replace(QuadrotorParams(), **{field: value})


def test_bad_shapes_and_names_raise() -> None:
    model = nominal_model("attitude")
    with pytest.raises(InputError, match="x must"):
        model.predict(np.zeros((2, 11)), np.zeros((2, 4)))
    with pytest.raises(InputError, match="u must"):
        model.linearize(np.zeros((2, 12)), np.zeros((3, 4)))
    with pytest.raises(ConfigError, match="interface"):
        nominal_model("thrust_vectoring")
    with pytest.raises(ConfigError, match="dt_s"):
        nominal_model("torque", dt_s=0.0)


def test_input_bounds_torque_from_rotor_speeds() -> None:
    lo, hi = input_bounds("torque")
    assert lo[0] == pytest.approx(THRUST_MIN_N)
    assert hi[0] == pytest.approx(THRUST_MAX_N)
    assert np.all(lo < hi)
    lo_a, hi_a = input_bounds("attitude", tilt_max_rad=0.2)
    assert (lo_a[0], hi_a[0], hi_a[1]) == (0.0, 1.0, 0.2)
    assert (lo_a[3], hi_a[3]) == (-np.inf, np.inf)  # the yaw set-point is an angle: no bound
