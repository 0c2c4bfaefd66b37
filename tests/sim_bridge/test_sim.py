"""Simulation: composition, determinism, getters for the MAVLink front end, sensor noise."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pmpc_offboard.errors import ConfigError, InputError
from pmpc_offboard.mavlink_enums import MavLandedState, MavResult
from sim_bridge.core.airframe import Airframe, Effects
from sim_bridge.core.autopilot.modes import FlightMode
from sim_bridge.core.scenario import Scenario, named_scenario
from sim_bridge.core.scenario_events import Impulse
from sim_bridge.core.simulation import NOMINAL_CELL_VOLTAGE_V, SensorNoise, Simulation

G = Airframe().gravity_m_s2


def test_starts_disarmed_on_the_ground_and_steps_time() -> None:
    sim = Simulation()
    assert sim.t_s == 0.0 and not sim.armed and sim.mode is FlightMode.POSCTL
    assert sim.landed_state is MavLandedState.ON_GROUND and sim.on_ground
    sim.advance(0.25)
    assert sim.t_s == pytest.approx(0.25)
    assert sim.plant.t_s == pytest.approx(0.25)
    # resting on the ground: the accelerometer reads −g on body z
    np.testing.assert_allclose(sim.specific_force_frd_m_s2, [0.0, 0.0, -G], atol=1e-9)
    np.testing.assert_allclose(sim.state[:3], 0.0)
    np.testing.assert_allclose(sim.attitude_q_wxyz, [1.0, 0.0, 0.0, 0.0])


def test_in_air_start_hovers() -> None:
    sim = Simulation()
    x0 = sim.reset(in_air=True)
    assert sim.armed and sim.mode is FlightMode.AUTO_LOITER and sim.autopilot.in_air
    sim.advance(3.0)
    assert np.linalg.norm(sim.state[:3] - x0[:3]) < 0.02
    np.testing.assert_allclose(sim.rotor_speeds_rad_s, 500.0, atol=3.0)  # design hover speed
    np.testing.assert_allclose(sim.specific_force_frd_m_s2, [0.0, 0.0, -G], atol=0.05)


def test_runs_are_reproducible_bit_for_bit() -> None:
    def fly(seed: int) -> np.ndarray:
        noise = SensorNoise(pos_m=0.01, vel_m_s=0.01, euler_rad=0.002, euler_rate_rad_s=0.01)
        sim = Simulation(scenario=named_scenario("wind", seed=1), seed=seed, sensor_noise=noise)
        sim.reset(in_air=True)
        sim.advance(1.0)
        return sim.state

    a, b, c = fly(0), fly(0), fly(1)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)  # the seed drives the sensor noise


def test_scenario_drives_the_plant() -> None:
    # GIVEN a 0.5 N push north for 0.3 s at t = 1 s
    sc = Scenario("push", events=[Impulse(t_s=1.0, duration_s=0.3, force_ned_n=(0.5, 0.0, 0.0))])
    sim = Simulation(scenario=sc)
    sim.reset(in_air=True)
    sim.advance(0.99)
    assert sim.disturbance().force_ned_n == (0.0, 0.0, 0.0)
    sim.advance(0.1)
    assert sim.disturbance().force_ned_n == (0.5, 0.0, 0.0)
    assert sim.acc_ned_m_s2[0] > 2.0  # 0.5 N on 70 g
    sim.advance(0.5)
    assert sim.state[0] > 0.05  # pushed north, the autopilot then brings it back
    sim.advance(4.0)
    assert abs(sim.state[0]) < 0.1


def test_true_params_follow_the_scenario() -> None:
    sim = Simulation(scenario=named_scenario("paper"))
    sim.reset(in_air=True)
    assert sim.true_params().mass_kg == pytest.approx(Airframe().mass_kg)
    sim.advance(10.05)
    assert sim.true_params().mass_kg == pytest.approx(1.3 * Airframe().mass_kg)
    assert sim.true_params().rotor_efficiency[0] == pytest.approx(0.85)
    sim.advance(2.0)
    assert sim.autopilot.in_air and abs(sim.state[6]) < 0.2  # still flying after the change


def test_battery_getters() -> None:
    sim = Simulation()
    assert sim.battery_voltage_v == NOMINAL_CELL_VOLTAGE_V and sim.battery_remaining == 1.0
    assert math.isnan(sim.battery_current_a)
    sim_b = Simulation(scenario=named_scenario("battery"))
    sim_b.reset(in_air=True)
    sim_b.advance(2.0)
    assert 3.0 < sim_b.battery_voltage_v < 4.2
    assert sim_b.battery_current_a > 1.0
    assert sim_b.battery_remaining < 1.0
    assert sim_b.true_params().battery_scale < 1.0


def test_body_rates_getter_matches_frames() -> None:
    from pmpc_offboard.frames import body_rates_from_euler_rates

    sim = Simulation()
    sim.reset(in_air=True)
    ap = sim.autopilot
    hover = ap.allocation.hover_thrust_norm
    for _ in range(30):
        ap.set_attitude_target(sim.t_s, None, (0.3, -0.2, 0.4), hover, 128)
        sim.advance(0.05)
    ap.set_mode(sim.t_s, FlightMode.OFFBOARD)
    sim.advance(0.2)
    x = sim.state
    np.testing.assert_allclose(
        sim.body_rates_frd_rad_s, body_rates_from_euler_rates(x[6:9], x[9:12]), atol=1e-12
    )


def test_advance_until() -> None:
    sim = Simulation()
    sim.advance(0.05)
    assert sim.autopilot.arm(sim.t_s) is MavResult.ACCEPTED
    sim.autopilot.takeoff(sim.t_s, 1.0)
    assert sim.advance_until(lambda s: s.state[2] < -0.5, 5.0)
    assert not sim.advance_until(lambda s: s.state[2] < -50.0, 0.2)
    with pytest.raises(InputError, match="timeout_s"):
        sim.advance_until(lambda s: True, math.nan)


def test_bad_config_and_input() -> None:
    with pytest.raises(ConfigError, match="physics_dt_s"):
        Simulation(physics_dt_s=0.5)
    with pytest.raises(ConfigError, match="seed"):
        Simulation(seed=-1)
    with pytest.raises(ConfigError, match=r"SensorNoise\.pos_m"):
        SensorNoise(pos_m=math.inf)
    with pytest.raises(InputError, match="duration_s"):
        Simulation().advance(-1.0)


def test_eq1_plant_with_torque_interface() -> None:
    # GIVEN the plant of eq. (1) exactly and the paper-faithful torque interface at hover
    sim = Simulation(effects=Effects.none())
    sim.reset(in_air=True)
    ap = sim.autopilot
    u = np.array([Airframe().mass_kg * G, 0.0, 0.0, 0.0])
    for _ in range(30):
        ap.set_actuator_target(sim.t_s, u)
        sim.advance(0.05)
    assert ap.set_mode(sim.t_s, FlightMode.OFFBOARD) is MavResult.ACCEPTED
    v0 = sim.state[3:6].copy()
    for _ in range(20):
        ap.set_actuator_target(sim.t_s, u)
        sim.advance(0.05)
    # THEN U1 = m g, U2..U4 = 0 is an exact trim: no acceleration (no drag, no rotor lag)
    np.testing.assert_allclose(sim.state[3:6], v0, atol=1e-9)
    np.testing.assert_allclose(sim.state[6:12], 0.0, atol=1e-9)


def test_the_estimate_is_the_true_state_without_noise() -> None:
    sim = Simulation(scenario=named_scenario("paper", seed=0))
    sim.reset(in_air=True)
    for _ in range(5):
        sim.advance(0.02)
        assert np.array_equal(sim.estimate, sim.state[:12])


def test_px4_noise_has_the_stated_standard_deviations_and_is_seeded() -> None:
    # GIVEN PX4-like estimator noise on a hovering vehicle, sampled at 50 Hz for 20 s
    noise = SensorNoise.px4()
    assert (noise.pos_m, noise.vel_m_s, noise.euler_rate_rad_s) == (0.02, 0.05, 0.02)
    assert noise.euler_rad == pytest.approx(math.radians(0.5))

    def errors(seed: int) -> np.ndarray:
        sim = Simulation(seed=seed, sensor_noise=noise)
        sim.reset(in_air=True)
        out = []
        for _ in range(1000):
            sim.advance(0.02)
            e = sim.estimate - sim.state[:12]
            e[6:9] = (e[6:9] + math.pi) % (2 * math.pi) - math.pi
            out.append(e)
        return np.array(out)

    e = errors(0)
    # THEN each component is zero-mean white noise of the stated sigma (1000 samples: ±10 %)
    np.testing.assert_allclose(e.std(axis=0), noise.sigma12(), rtol=0.1)
    assert np.all(np.abs(e.mean(axis=0)) < 0.2 * noise.sigma12())
    lag1 = np.mean(e[1:, 0] * e[:-1, 0]) / np.var(e[:, 0])
    assert abs(lag1) < 0.1
    # AND the same seed draws the same noise, another seed other noise
    assert np.array_equal(e, errors(0))
    assert not np.array_equal(e, errors(1))


def test_estimator_delay_reports_the_state_of_delay_s_ago() -> None:
    sim = Simulation(scenario=named_scenario("paper", seed=0),
                     sensor_noise=SensorNoise(delay_s=0.015))
    sim.reset(in_air=True)
    history = [sim.state[:12]]
    for _ in range(100):
        sim.step()
        history.append(sim.state[:12])
    assert np.array_equal(sim.estimate, history[-16])


def test_sensor_noise_presets_and_bad_values() -> None:
    assert SensorNoise.preset("off") == SensorNoise()
    assert SensorNoise.preset("px4", delay_s=0.01) == SensorNoise.px4(0.01)
    with pytest.raises(ConfigError, match="unknown preset 'gps'"):
        SensorNoise.preset("gps")
    with pytest.raises(ConfigError, match=r"SensorNoise\.delay_s"):
        SensorNoise(delay_s=1.0)
