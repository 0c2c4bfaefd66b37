"""Tests of the plant: eq. (1) exactly, hover, free fall, RK4 order, NED signs, effects, limits."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pmpc_offboard.errors import ConfigError, InputError
from pmpc_offboard.frames import body_rates_from_euler_rates, rotation_from_euler
from sim_bridge.core import paper_frame as pf
from sim_bridge.core import rotor_maps
from sim_bridge.core.airframe import PLANT_NX, Airframe, Disturbance, Effects, TrueParams
from sim_bridge.core.physics import QuadrotorPlant, derivative
from sim_bridge.core.rotor_maps import (
    rotor_commands_to_speeds,
    torque_inputs_from_rotor_speeds,
    torque_inputs_to_rotor_speeds,
)

AF = Airframe()
W_HOVER = 500.0
ONLY = {  # one extra effect on at a time (eq. (1) otherwise)
    name: Effects(**{**Effects.none().__dict__, name: True})
    for name in ("rotor_dynamics", "aero_drag", "blade_flapping", "hub_force", "full_rigid_body")
}


def hover_state(z_ned_m: float = -10.0, omega: float = W_HOVER) -> np.ndarray:
    x = np.zeros(PLANT_NX)
    x[2] = z_ned_m
    x[12:] = omega
    return x


# -- eq. (1), evaluated literally in the paper's z-up frame ---------------------------------
def eq1_paper(s: np.ndarray, u: np.ndarray, omega_r: float, m: float, inertia, jr, g, L):
    """Eq. (1) exactly as printed (z up, φ about x, θ about y, ψ about z)."""
    _, _, _, xd, yd, zd, phi, th, psi, phid, thd, psid = s
    u1, u2, u3, u4 = u
    ix, iy, iz = inertia
    c, sn = math.cos, math.sin
    xdd = (c(phi) * sn(th) * c(psi) + sn(phi) * sn(psi)) * u1 / m
    ydd = (c(phi) * sn(th) * sn(psi) - sn(phi) * c(psi)) * u1 / m
    zdd = -g + (c(phi) * c(th)) * u1 / m
    thdd = phid * psid * (iz - ix) / iy + jr / iy * phid * omega_r + L / iy * u3
    phidd = thd * psid * (iy - iz) / ix - jr / ix * thd * omega_r + L / ix * u2
    psidd = phid * thd * (ix - iy) / iz + u4 / iz
    return np.array([xd, yd, zd, xdd, ydd, zdd, phid, thd, psid, phidd, thdd, psidd])


def paper_inputs_from_rotor_speeds(w: np.ndarray, kf: float, kappa: float, L: float):
    """U and Ω_R in the paper's frame, derived independently in FLU (z up) geometry."""
    d = L / math.sqrt(2.0)
    t = kf * w**2
    # FLU positions: 1 front-right (d, -d), 2 rear-left (-d, d), 3 front-left (d, d),
    # 4 rear-right (-d, -d)
    pos = np.array([[d, -d], [-d, d], [d, d], [-d, -d]])
    # thrust +z: τ = r × (0, 0, T) = (y T, -x T, 0)
    tau_x = float(np.sum(pos[:, 1] * t))
    tau_y = float(-np.sum(pos[:, 0] * t))
    # CCW rotors (1, 2) spin about +z_FLU; their drag torque on the body is -κ T about +z
    spin_up = np.array([1.0, 1.0, -1.0, -1.0])
    tau_z = float(-np.sum(spin_up * kappa * t))
    omega_r_paper = float(np.sum(spin_up * w))
    return np.array([t.sum(), tau_x / L, tau_y / L, tau_z]), omega_r_paper


SIGN = np.array([1, -1, -1, 1, -1, -1, 1, -1, -1, 1, -1, -1], dtype=float)


def test_plant_derivative_is_eq1_exactly_at_random_states():
    # GIVEN random states, rotor speeds and (unequal) inertias, every extra effect off
    rng = np.random.default_rng(1)
    for _ in range(200):
        s_ned = np.concatenate(
            [
                rng.normal(0, 5, 3),
                rng.normal(0, 2, 3),
                rng.uniform(-1.2, 1.2, 3),
                rng.normal(0, 2, 3),
            ]
        )
        w = rng.uniform(110.0, 860.0, 4)
        params = TrueParams(
            mass_kg=rng.uniform(0.05, 0.1),
            inertia_kg_m2=tuple(rng.uniform(1e-3, 6e-3, 3)),
        )
        x16 = np.concatenate([s_ned, w])
        # WHEN the plant's derivative is taken
        got = derivative(x16, w, params, Effects.none(), None, AF)
        # THEN it equals eq. (1) evaluated in the paper's frame and mapped to NED
        u_p, om_p = paper_inputs_from_rotor_speeds(
            w, AF.k_thrust, AF.torque_thrust_ratio_m, AF.arm_length_m
        )
        want_p = eq1_paper(
            SIGN * s_ned,
            u_p,
            om_p,
            params.mass_kg,
            params.inertia_kg_m2,
            AF.rotor_inertia_kg_m2,
            AF.gravity_m_s2,
            AF.arm_length_m,
        )
        np.testing.assert_allclose(got[:12], SIGN * want_p, rtol=1e-10, atol=1e-10)
        np.testing.assert_array_equal(got[12:], 0.0)
        # and the module's documented maps agree with the derivation
        np.testing.assert_array_equal(pf.paper_to_ned_state(SIGN * s_ned), s_ned)
        u_frd = torque_inputs_from_rotor_speeds(w, AF)
        np.testing.assert_allclose(pf.paper_to_frd_inputs(u_p), u_frd, rtol=1e-12)


def test_paper_map_is_a_rotation_of_pi_about_x():
    # GIVEN paper (z-up) Euler angles; WHEN mapped; THEN R_ned = Rx(π) R_paper Rx(π)
    rng = np.random.default_rng(2)
    rx = np.diag([1.0, -1.0, -1.0])
    for _ in range(20):
        e_p = rng.uniform(-1.3, 1.3, 3)
        s_p = np.zeros(12)
        s_p[6:9] = e_p
        e_n = pf.paper_to_ned_state(s_p)[6:9]
        np.testing.assert_allclose(
            rotation_from_euler(*e_n), rx @ rotation_from_euler(*e_p) @ rx, atol=1e-12
        )
        np.testing.assert_array_equal(pf.ned_to_paper_state(pf.paper_to_ned_state(s_p)), s_p)
    u = np.array([1.0, 2.0, 3.0, 4.0])
    np.testing.assert_array_equal(pf.frd_to_paper_inputs(pf.paper_to_frd_inputs(u)), u)


def test_full_rigid_body_matches_euler_equations_on_body_rates():
    # GIVEN the full rigid body: body rates ω_b = W(Θ)Θ̇ must satisfy I ω̇ = τ − ω × Iω
    rng = np.random.default_rng(3)
    eff = ONLY["full_rigid_body"]
    params = TrueParams(inertia_kg_m2=(2e-3, 3e-3, 5e-3))
    inertia = np.array(params.inertia_kg_m2)
    for _ in range(30):
        x = hover_state()
        x[6:9] = rng.uniform(-1.0, 1.0, 3)
        x[9:12] = rng.normal(0, 1.5, 3)
        w = rng.uniform(200, 800, 4)
        x[12:] = w
        xd = derivative(x, w, params, eff, None, AF)
        h = 1e-6  # ω̇_b by central difference of W(Θ)Θ̇ along the exact Euler-rate motion
        body = body_rates_from_euler_rates
        wb_p = body(x[6:9] + h * xd[6:9], x[9:12] + h * xd[9:12])
        wb_m = body(x[6:9] - h * xd[6:9], x[9:12] - h * xd[9:12])
        wdot = (wb_p - wb_m) / (2 * h)
        wb = body(x[6:9], x[9:12])
        u = torque_inputs_from_rotor_speeds(w, AF)
        tau = np.array([AF.arm_length_m * u[1], AF.arm_length_m * u[2], u[3]])
        omega_r = -w[0] - w[1] + w[2] + w[3]
        tau += -np.cross(wb, [0.0, 0.0, AF.rotor_inertia_kg_m2 * omega_r])
        want = (tau - np.cross(wb, inertia * wb)) / inertia
        np.testing.assert_allclose(wdot, want, rtol=1e-5, atol=1e-6)


# -- equilibrium, free fall, integrator order ------------------------------------------------
@pytest.mark.parametrize("effects", [Effects.none(), Effects.all()], ids=["eq1", "all"])
def test_hover_holds_for_30_s(effects):
    # GIVEN the design hover speed at nominal mass, 10 m up
    plant = QuadrotorPlant(effects=effects, x0=hover_state())
    # WHEN flown for 30 s at 1 kHz
    for _ in range(30_000):
        x = plant.step([W_HOVER] * 4)
    # THEN position drifts < 1 mm and attitude < 0.01 rad
    assert plant.t_s == pytest.approx(30.0)
    assert np.max(np.abs(x[:3] - hover_state()[:3])) < 1e-3
    assert np.max(np.abs(x[6:9])) < 0.01
    assert not plant.landed


def test_free_fall_at_minimum_rotor_speed():
    # GIVEN eq. (1) and all rotors at ω_min = 110 rad/s
    plant = QuadrotorPlant(effects=Effects.none(), x0=hover_state(-100.0, 110.0))
    for _ in range(2000):
        x = plant.step([0.0] * 4)  # commands below ω_min saturate at idle
    # THEN z follows ½ a t², a = g − 4 k_f ω_min² / m (down, NED)
    a = AF.gravity_m_s2 - 4 * AF.k_thrust * 110.0**2 / AF.mass_kg
    assert a == pytest.approx(9.8 * (1 - (110 / 500) ** 2))
    assert x[2] == pytest.approx(-100.0 + 0.5 * a * 2.0**2, rel=1e-9)
    assert x[5] == pytest.approx(a * 2.0, rel=1e-9)
    np.testing.assert_array_equal(x[12:], 110.0)


def test_free_fall_with_all_effects_hits_the_ground_and_lands():
    plant = QuadrotorPlant(x0=hover_state(-2.0, 110.0))
    zs = []
    for _ in range(3000):
        x = plant.step([110.0] * 4)
        zs.append(x[2])
        assert x[2] <= AF.ground_z_ned_m  # never below ground
    assert plant.landed
    assert x[2] == AF.ground_z_ned_m
    np.testing.assert_array_equal(x[3:6], 0.0)
    # drag makes the fall slower than eq. (1)'s
    free = QuadrotorPlant(effects=Effects.none(), x0=hover_state(-2.0, 110.0))
    for _ in range(400):
        xf = free.step([110.0] * 4)
    assert zs[399] < xf[2]


def _vertical_spinup_exact(t, z0, w0, c, af):
    """z(t) and ω(t) of eq. (1) level flight with a first-order rotor lag (closed form)."""
    tau = af.motor_time_constant_s
    a = w0 - c
    e1, e2 = math.exp(-t / tau), math.exp(-2 * t / tau)
    k = 4 * af.k_thrust / af.mass_kg
    int_w2 = (
        c * c * t**2 / 2
        + 2 * c * a * tau * (t - tau * (1 - e1))
        + a * a * tau / 2 * (t - tau / 2 * (1 - e2))
    )
    return z0 + af.gravity_m_s2 * t**2 / 2 - k * int_w2, c + a * e1


def test_rk4_is_fourth_order_on_a_known_trajectory():
    # GIVEN level flight with rotors spinning up from 300 to 700 rad/s (closed-form solution)
    errors = []
    for dt in (4e-3, 2e-3, 1e-3):
        plant = QuadrotorPlant(
            effects=ONLY["rotor_dynamics"], dt_s=dt, x0=hover_state(-50.0, 300.0)
        )
        n = round(0.2 / dt)
        for _ in range(n):
            x = plant.step([700.0] * 4)
        z, w = _vertical_spinup_exact(n * dt, -50.0, 300.0, 700.0, AF)
        errors.append(abs(x[2] - z) + abs(x[12] - w) * 1e-3)
    orders = [math.log2(errors[i] / errors[i + 1]) for i in range(2)]
    # THEN halving dt divides the error by ≈ 16
    assert all(3.7 < o < 4.3 for o in orders), (errors, orders)


def test_rk4_self_convergence_on_a_tumbling_trajectory_with_all_effects():
    # GIVEN a nonlinear tumbling flight with every effect (ground far away), wind and torque
    x0 = hover_state(-500.0, 400.0)
    x0[3:6] = [3.0, -2.0, 1.0]
    x0[6:12] = [0.3, -0.2, 0.5, 1.0, -0.7, 0.4]
    dist = Disturbance(torque_frd_n_m=(1e-3, -5e-4, 2e-4), wind_ned_m_s=(2.0, 1.0, 0.0))
    cmd = [800.0, 300.0, 600.0, 450.0]

    def run(dt):
        p = QuadrotorPlant(dt_s=dt, x0=x0)
        for _ in range(round(0.4 / dt)):
            x = p.step(cmd, disturbance=dist)
        return x

    ref = run(2.5e-4)
    errs = [np.max(np.abs(run(dt)[:12] - ref[:12])) for dt in (8e-3, 4e-3, 2e-3)]
    orders = [math.log2(errs[i] / errs[i + 1]) for i in range(2)]
    assert all(3.5 < o < 4.5 for o in orders), (errs, orders)


# -- NED / FRD signs -------------------------------------------------------------------------
def test_more_thrust_moves_up_in_ned():
    # GIVEN hover; WHEN all rotors speed up; THEN z decreases (NED down is positive)
    plant = QuadrotorPlant(x0=hover_state())
    for _ in range(200):
        x = plant.step([520.0] * 4)
    assert x[5] < 0.0 and x[2] < -10.0
    plant = QuadrotorPlant(x0=hover_state())
    for _ in range(200):
        x = plant.step([480.0] * 4)
    assert x[5] > 0.0 and x[2] > -10.0


@pytest.mark.parametrize(
    ("axis", "u_index", "rate_index"), [("roll", 1, 9), ("pitch", 2, 10), ("yaw", 3, 11)]
)
def test_positive_torque_gives_positive_rate(axis, u_index, rate_index):
    # GIVEN hover thrust plus a positive roll / pitch / yaw input through the torque interface
    u = np.array([AF.mass_kg * AF.gravity_m_s2, 0.0, 0.0, 0.0])
    u[u_index] = 0.02 if u_index < 3 else 1e-3
    w = torque_inputs_to_rotor_speeds(u, AF)
    np.testing.assert_allclose(torque_inputs_from_rotor_speeds(w, AF), u, rtol=1e-9, atol=1e-12)
    plant = QuadrotorPlant(x0=np.concatenate([hover_state()[:12], w]))
    for _ in range(100):
        x = plant.step(w)
    # THEN the matching FRD rate is positive (p: right wing down, q: nose up, r: nose right)
    assert x[rate_index] > 0.0, axis
    assert body_rates_from_euler_rates(x[6:9], x[9:12])[rate_index - 9] > 0.0


def test_px4_quad_x_geometry_and_spin():
    # Front-right rotor 1 faster: rolls left (p < 0), pitches nose up (q > 0), yaws right (CCW)
    w = np.array([520.0, 500.0, 500.0, 500.0])
    xd = derivative(np.concatenate([hover_state()[:12], w]), w, effects=Effects.none())
    assert xd[9] < 0 and xd[10] > 0 and xd[11] > 0
    # CW rotors 3 (front-left) and 4 (rear-right) faster: yaw left, no roll/pitch
    w = np.array([500.0, 500.0, 520.0, 520.0])
    xd = derivative(np.concatenate([hover_state()[:12], w]), w, effects=Effects.none())
    assert xd[11] < 0 and abs(xd[9]) < 1e-12 and abs(xd[10]) < 1e-12
    pos = AF.rotor_positions_frd_m
    assert pos[0, 0] > 0 and pos[0, 1] > 0  # 1 front-right
    assert pos[1, 0] < 0 and pos[1, 1] < 0  # 2 rear-left
    assert pos[2, 0] > 0 and pos[2, 1] < 0  # 3 front-left
    assert pos[3, 0] < 0 and pos[3, 1] > 0  # 4 rear-right


# -- each extra effect, in its documented direction -----------------------------------------
def _xd(effects, x, w=(W_HOVER,) * 4, dist=None, params=None):
    return derivative(x, w, params, effects, dist, AF)


def test_aero_drag_opposes_air_relative_velocity():
    x = hover_state()
    x[3] = 5.0  # flying north
    assert _xd(Effects.none(), x)[3] == pytest.approx(0.0, abs=1e-12)
    assert _xd(ONLY["aero_drag"], x)[3] < 0.0
    # wind toward the north pushes a hovering vehicle north
    still = hover_state()
    assert _xd(ONLY["aero_drag"], still, dist=Disturbance(wind_ned_m_s=(5.0, 0, 0)))[3] > 0.0
    # moving with the wind: no drag
    assert _xd(ONLY["aero_drag"], x, dist=Disturbance(wind_ned_m_s=(5.0, 0, 0)))[
        3
    ] == pytest.approx(0.0, abs=1e-12)
    # climbing (vz < 0) meets drag downward
    x = hover_state()
    x[5] = -3.0
    assert _xd(ONLY["aero_drag"], x)[5] > 0.0


def test_blade_flapping_drags_and_pitches_nose_up_in_forward_flight():
    x = hover_state()
    x[3] = 3.0
    xd = _xd(ONLY["blade_flapping"], x)
    assert xd[3] < 0.0  # rotor drag
    assert xd[10] > 0.0  # nose-up moment from the rotor plane above the cog
    # and scales with rotor speed
    x_fast = x.copy()
    assert (
        _xd(ONLY["blade_flapping"], x_fast, w=(700.0,) * 4)[3]
        - _xd(Effects.none(), x_fast, w=(700.0,) * 4)[3]
        < xd[3]
    )


def test_hub_force_damps_translation_and_yaw():
    x = hover_state()
    x[4] = 3.0  # flying east
    assert _xd(ONLY["hub_force"], x)[4] < 0.0
    x = hover_state()
    x[11] = 2.0  # yawing right
    assert _xd(ONLY["hub_force"], x)[11] < 0.0
    assert _xd(Effects.none(), x)[11] == pytest.approx(0.0, abs=1e-12)


def test_gyroscopic_term_couples_roll_rate_into_pitch():
    # GIVEN CW rotors faster (Ω_R > 0 along FRD z) and yaw torque cancelled out of the picture
    w = (480.0, 480.0, 520.0, 520.0)
    x = hover_state()
    x[9] = 1.0  # rolling right
    with_g = _xd(Effects.none(), x, w=w)
    without = _xd(Effects(**{**Effects.none().__dict__, "rotor_gyroscopic": False}), x, w=w)
    # THEN θ̈ gains J_R Ω_R φ̇ / I_y > 0
    omega_r = -480 - 480 + 520 + 520
    assert with_g[10] - without[10] == pytest.approx(
        AF.rotor_inertia_kg_m2 * omega_r * 1.0 / 3.4e-3
    )
    assert with_g[10] > without[10]


def test_rotor_dynamics_lag_the_command():
    plant = QuadrotorPlant(effects=ONLY["rotor_dynamics"], x0=hover_state())
    plant.step([700.0] * 4)
    assert W_HOVER < plant.state[12] < 700.0
    for _ in range(round(AF.motor_time_constant_s / plant.dt_s) - 1):
        x = plant.step([700.0] * 4)
    assert x[12] == pytest.approx(700.0 - 200.0 * math.exp(-1.0), rel=1e-6)
    # without the effect the speed follows at once
    plant = QuadrotorPlant(effects=Effects.none(), x0=hover_state())
    assert plant.step([700.0] * 4)[12] == 700.0


def test_rotor_spin_up_reacts_on_yaw():
    # GIVEN equal rotor speeds (drag torques balanced) and CCW rotors 1, 2 commanded faster
    x = hover_state()
    w_cmd = (600.0, 600.0, 500.0, 500.0)
    xd = _xd(ONLY["rotor_dynamics"], x, w=w_cmd)
    # THEN the CCW rotors' angular momentum grows toward −z (up); the reaction turns the body
    # toward +z_FRD: positive yaw, J_R (ω̇_1 + ω̇_2) / I_z
    wdot = 100.0 / AF.motor_time_constant_s
    assert xd[11] == pytest.approx(AF.rotor_inertia_kg_m2 * 2 * wdot / 3.4e-3)
    assert _xd(Effects.none(), x, w=(500.0,) * 4)[11] == 0.0


def test_full_rigid_body_differs_from_eq1_with_the_kinematic_coupling():
    # GIVEN a rolled vehicle and a pure yaw torque: body yaw is not Euler yaw
    x = hover_state()
    x[6] = 0.5
    w = torque_inputs_to_rotor_speeds([AF.mass_kg * 9.8, 0, 0, 1e-3], AF)
    x[12:] = w
    full = _xd(ONLY["full_rigid_body"], x, w=w)
    eq1 = _xd(Effects.none(), x, w=w)
    assert eq1[10] == pytest.approx(0.0, abs=1e-9)
    assert full[10] < 0.0  # θ̈ = −sin φ · ṙ
    assert full[11] == pytest.approx(math.cos(0.5) * eq1[11], rel=1e-6)


def test_ground_contact_no_sinking_landed_and_takeoff():
    plant = QuadrotorPlant()
    assert plant.landed and plant.state[2] == 0.0
    for _ in range(500):  # thrust below weight: stays put
        x = plant.step([400.0] * 4)
        assert x[2] == 0.0 and plant.landed
    for _ in range(500):  # above weight: lifts off
        x = plant.step([560.0] * 4)
    assert not plant.landed and x[2] < -0.05
    for _ in range(3000):  # cut to idle: falls, lands, never below ground
        x = plant.step([110.0] * 4)
        assert x[2] <= 0.0
    assert plant.landed and x[2] == 0.0
    # without ground contact the vehicle falls through the ground plane
    plant = QuadrotorPlant(effects=Effects(ground_contact=False), x0=hover_state(-0.1, 110.0))
    for _ in range(500):
        x = plant.step([110.0] * 4)
    assert x[2] > 0.5 and not plant.landed


def test_external_disturbance_force_and_torque():
    x = hover_state()
    xd = _xd(
        Effects.none(), x, dist=Disturbance(force_ned_n=(0.25, 0, 0), torque_frd_n_m=(1e-3, 0, 0))
    )
    assert xd[3] == pytest.approx(0.25 / AF.mass_kg)
    assert xd[9] == pytest.approx(1e-3 / 3.4e-3)


# -- rotor-speed limits, ESC map --------------------------------------------------------------
def test_thrust_design_figures():
    assert AF.k_thrust == pytest.approx(6.98e-2 * 9.8 / (4 * 500.0**2))
    assert AF.thrust_to_weight == pytest.approx(2.958, abs=1e-3)
    assert rotor_maps.hover_thrust_norm(AF) == pytest.approx(0.327, abs=1e-3)
    assert rotor_maps.hover_omega_rad_s(AF) == pytest.approx(500.0)


def test_rotor_commands_give_affine_thrust_and_respect_battery():
    u = np.array([0.0, 0.25, 0.5, 1.0])
    w = rotor_commands_to_speeds(u, AF)
    assert w[0] == pytest.approx(110.0) and w[3] == pytest.approx(860.0)
    thrust = AF.k_thrust * w**2
    t_min, t_max = AF.k_thrust * 110.0**2, AF.k_thrust * 860.0**2
    np.testing.assert_allclose(thrust, t_min + u * (t_max - t_min), rtol=1e-12)
    low = TrueParams(battery_scale=0.9)
    assert rotor_commands_to_speeds([1, 1, 1, 1], AF, low)[0] == pytest.approx(774.0)
    np.testing.assert_allclose(rotor_maps.speeds_to_rotor_commands(w, AF), u, atol=1e-12)
    assert rotor_maps.hover_thrust_norm(AF, low) > rotor_maps.hover_thrust_norm(AF)


@settings(max_examples=30, deadline=None, derandomize=True)
@given(
    cmds=st.lists(st.floats(0.0, 860.0), min_size=4, max_size=4),
    scale=st.floats(0.3, 1.0),
    eff=st.floats(0.0, 1.0),
    dyn=st.booleans(),
)
def test_rotor_speeds_never_leave_the_limits(cmds, scale, eff, dyn):
    params = TrueParams(battery_scale=scale, rotor_efficiency=(eff, 1.0, 1.0, 1.0))
    plant = QuadrotorPlant(
        effects=Effects(rotor_dynamics=dyn, ground_contact=False),
        params=params,
        x0=hover_state(-1000.0, 860.0),
    )
    for _ in range(30):
        w = plant.step(cmds)[12:]
        assert np.all(w >= 110.0) and np.all(w <= 860.0)
    assert np.all(
        w <= max(110.0, 860.0 * scale) + 860.0 * (1 - scale) * math.exp(-30e-3 / 0.02) + 0.5
    )
    w_t = torque_inputs_to_rotor_speeds([cmds[0] * 1e-3, 0.5, -0.5, 0.01], AF, params)
    assert np.all(w_t >= 110.0) and np.all(w_t <= 860.0 * scale + 1e-9)


# -- bad input -------------------------------------------------------------------------------
def test_bad_inputs_raise_project_errors_and_never_integrate_nan():
    plant = QuadrotorPlant(x0=hover_state())
    before = plant.state
    for bad in (
        [math.nan, 500, 500, 500],
        [500, math.inf, 500, 500],
        [-1.0, 500, 500, 500],
        [500, 500, 500, 900.0],
        [500, 500, 500],
    ):
        with pytest.raises(InputError, match="omega_cmd"):
            plant.step(bad)
    np.testing.assert_array_equal(plant.state, before)
    with pytest.raises(InputError, match="x16"):
        plant.reset(np.full(PLANT_NX, math.nan))
    bad_w = hover_state()
    bad_w[13] = 900.0
    with pytest.raises(InputError, match="omega_2"):
        plant.reset(bad_w)
    with pytest.raises(InputError, match="mass_kg"):
        TrueParams(mass_kg=0.0)
    with pytest.raises(InputError, match="rotor_efficiency"):
        TrueParams(rotor_efficiency=(1.0, 1.2, 1.0, 1.0))
    with pytest.raises(InputError, match="battery_scale"):
        TrueParams(battery_scale=0.0)
    with pytest.raises(InputError, match="wind_ned_m_s"):
        Disturbance(wind_ned_m_s=(0.0, math.nan, 0.0))
    with pytest.raises(ConfigError, match="inertia_kg_m2"):
        Airframe(inertia_kg_m2=(1e-3, -1e-3, 1e-3))
    with pytest.raises(ConfigError, match="hover_omega_design_rad_s"):
        Airframe(hover_omega_design_rad_s=900.0)
    with pytest.raises(ConfigError, match="dt_s"):
        QuadrotorPlant(dt_s=0.1)
    with pytest.raises(InputError, match="u01"):
        rotor_commands_to_speeds([0.5, 0.5, 1.5, 0.5])
    with pytest.raises(InputError, match="u_torque"):
        torque_inputs_to_rotor_speeds([math.nan, 0, 0, 0])


def test_divergence_raises_instead_of_storing_non_finite_state():
    # GIVEN an absurd external torque that spins the vehicle up without bound
    plant = QuadrotorPlant(effects=Effects(ground_contact=False), x0=hover_state())
    huge = Disturbance(torque_frd_n_m=(50.0, 0.0, 0.0))
    with pytest.raises(InputError, match="diverge"):
        for _ in range(10_000):
            plant.step([W_HOVER] * 4, disturbance=huge)
    assert np.all(np.isfinite(plant.state))


def test_params_change_mid_flight_takes_effect():
    plant = QuadrotorPlant(x0=hover_state())
    heavy = TrueParams(mass_kg=AF.mass_kg * 1.3)
    for _ in range(100):
        x = plant.step([W_HOVER] * 4, params=heavy)
    assert x[5] > 0.0 and plant.params is heavy
    assert plant.total_thrust_n == pytest.approx(AF.mass_kg * AF.gravity_m_s2)


def test_angles_stay_in_their_ranges_and_the_attitude_is_continuous():
    # GIVEN the full rigid body pitching up through +90° (a loop)
    x = hover_state(-100.0)
    x[7] = 0.5 * math.pi - 0.002
    x[10] = 3.0
    plant = QuadrotorPlant(effects=Effects(ground_contact=False), x0=x)
    r_before = rotation_from_euler(*x[6:9])
    x1 = plant.step([W_HOVER] * 4)
    # THEN pitch is folded back into [-π/2, π/2] (roll and yaw turn by π), same attitude
    assert abs(x1[7]) <= 0.5 * math.pi
    assert abs(abs(x1[6]) - math.pi) < 0.05 and abs(abs(x1[8]) - math.pi) < 0.05
    assert np.max(np.abs(rotation_from_euler(*x1[6:9]) - r_before)) < 0.01
    assert x1[10] < 0.0  # the folded pitch now decreases
    # AND a fast yaw spin keeps yaw wrapped to [-π, π)
    x = hover_state(-100.0)
    x[11] = 20.0
    plant = QuadrotorPlant(effects=Effects.none(), x0=x)
    for _ in range(1000):
        x = plant.step([W_HOVER] * 4)
        assert -math.pi <= x[8] < math.pi
    assert x[11] == pytest.approx(20.0)


def test_effects_are_validated_and_default_to_all():
    assert Effects() == Effects.all()
    assert Effects.none().rotor_gyroscopic  # eq. (1) contains the J_R Ω_R term
    with pytest.raises(ConfigError, match="aero_drag"):
        Effects(aero_drag="yes")  # type: ignore[arg-type]


@pytest.mark.slow
def test_plant_with_scenario_runs_60_s_well_inside_the_10x_real_time_budget():
    # The whole sim (physics + autopilot) must do 60 s in < 6 s; the plant's share (all effects,
    # 1 kHz, battery scenario, airborne throughout) must stay below 4 s of CPU time.
    import time

    from sim_bridge.core.scenario import named_scenario

    scen = named_scenario("battery")
    plant = QuadrotorPlant(x0=hover_state())
    c0 = time.process_time()
    for k in range(60_000):
        t = k * 1e-3
        plant.step([W_HOVER] * 4, scen.params_at(t), scen.disturbance_at(t))
        scen.step_battery(1e-3, plant.total_thrust_n)
    cpu_s = time.process_time() - c0
    assert not plant.landed and abs(plant.state[2] + 10.0) < 1e-3
    assert cpu_s < 4.0, cpu_s


def test_paper_plant_steps_eq1_exactly_and_clips_rotors_to_the_papers_range():
    # GIVEN the paper's plant (reproduce --plant paper) in the air, off-hover, tilted, spinning
    eff = Effects.paper()
    assert eff == Effects(**{**Effects.none().__dict__, "ground_contact": True})
    assert (AF.omega_min_rad_s, AF.omega_max_rad_s) == (110.0, 860.0)
    x = np.concatenate([[0.3, -0.2, -5.0, 0.4, -0.3, 0.2, 0.1, -0.15, 0.3, 0.2, -0.1, 0.3],
                        [480.0, 520.0, 505.0, 495.0]])
    w = np.array([470.0, 530.0, 860.0, 50.0])  # full speed, and one below idle: saturated
    plant = QuadrotorPlant(AF, eff, dt_s=1e-3, x0=x)
    got = plant.step(w)
    # THEN one step is the classical RK4 of eq. (1), as printed in the paper's frame, with the
    # rotor speeds equal to the saturated commands (no motor lag)
    wc = np.clip(w, 110.0, 860.0)
    u_p, om_p = paper_inputs_from_rotor_speeds(wc, AF.k_thrust, AF.torque_thrust_ratio_m,
                                               AF.arm_length_m)
    nominal = TrueParams.nominal(AF)

    def f(s_ned):
        return SIGN * eq1_paper(SIGN * s_ned, u_p, om_p, nominal.mass_kg, nominal.inertia_kg_m2,
                                AF.rotor_inertia_kg_m2, AF.gravity_m_s2, AF.arm_length_m)

    s, h = x[:12], 1e-3
    k1 = f(s)
    k2 = f(s + h / 2 * k1)
    k3 = f(s + h / 2 * k2)
    k4 = f(s + h * k3)
    np.testing.assert_allclose(got[:12], s + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4),
                               rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(got[12:], wc)
