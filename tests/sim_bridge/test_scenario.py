"""Tests of scenarios: the paper's events, dynamics changes, wind, battery, TOML tables."""

from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest

from pmpc_offboard.errors import ConfigError, InputError
from sim_bridge.core import scenario as sc
from sim_bridge.core.airframe import PLANT_NX, Airframe, Disturbance, Effects, TrueParams
from sim_bridge.core.environment import Battery, Wind
from sim_bridge.core.physics import QuadrotorPlant, derivative
from sim_bridge.core.rotor_maps import hover_thrust_norm, rotor_commands_to_speeds
from sim_bridge.core.scenario import SCENARIO_NAMES, Scenario, named_scenario, scenario_from_dict
from sim_bridge.core.scenario_events import (
    CogShift,
    Impulse,
    InertiaChange,
    MassChange,
    RotorEfficiencyChange,
)

AF = Airframe()
NOMINAL = TrueParams.nominal(AF)


def hover_state(z: float = -10.0, w: float = 500.0) -> np.ndarray:
    x = np.zeros(PLANT_NX)
    x[2] = z
    x[12:] = w
    return x


def fly_open_loop(scenario: Scenario, t0: float, t1: float, effects=None, omega=500.0):
    """Hover commands under the scenario's conditions from t0 to t1; return the final state."""
    plant = QuadrotorPlant(effects=effects or Effects(ground_contact=False), x0=hover_state())
    n = round((t1 - t0) / plant.dt_s)
    for k in range(n):
        cond = scenario.conditions(t0 + k * plant.dt_s)
        x = plant.step([omega] * 4, cond.params, cond.disturbance)
    return x


# -- the paper's scenario ---------------------------------------------------------------------
def test_paper_scenario_schedule():
    s = named_scenario("paper")
    before = s.conditions(9.999)
    assert before.params == NOMINAL and before.disturbance == Disturbance()
    after = s.conditions(10.0)
    assert after.params.mass_kg == pytest.approx(1.3 * AF.mass_kg)
    assert after.params.rotor_efficiency == (0.85, 1.0, 1.0, 1.0)
    assert s.conditions(19.999).disturbance.force_ned_n == (0.0, 0.0, 0.0)
    assert s.conditions(20.0).disturbance.force_ned_n == (0.25, 0.0, 0.0)
    assert s.conditions(20.499).disturbance.force_ned_n == (0.25, 0.0, 0.0)
    assert s.conditions(20.5).disturbance.force_ned_n == (0.0, 0.0, 0.0)
    assert s.conditions(30.0).params == after.params  # the change persists
    assert s.change_times_s == (10.0,)


def test_paper_events_change_the_response_in_the_documented_directions():
    # GIVEN hover speeds that balance the nominal vehicle
    s = named_scenario("paper")
    eq1 = Effects.none()
    x = hover_state()
    nominal = derivative(
        x, [500.0] * 4, s.conditions(5.0).params, eq1, s.conditions(5.0).disturbance
    )
    np.testing.assert_allclose(nominal[3:6], 0.0, atol=1e-12)
    np.testing.assert_allclose(nominal[9:12], 0.0, atol=1e-12)
    # WHEN the payload and rotor-1 loss arrive (t = 10 s)
    c = s.conditions(10.0)
    after = derivative(x, [500.0] * 4, c.params, eq1, c.disturbance)
    # THEN it sinks (NED z grows), rolls right (front-right rotor weaker), pitches nose down,
    # and yaws left (the weaker rotor 1 is CCW, its yaw torque was positive)
    assert after[5] > 0.0
    assert after[9] > 0.0 and after[10] < 0.0 and after[11] < 0.0
    # WHEN the push acts (t = 20 s) THEN it accelerates north by 0.25 N / m
    c = s.conditions(20.2)
    push = derivative(x, [500.0] * 4, c.params, eq1, c.disturbance)
    assert push[3] == pytest.approx(0.25 / c.params.mass_kg)


def test_paper_scenario_through_the_plant():
    s = named_scenario("paper")
    x_before = fly_open_loop(s, 9.0, 10.0)
    assert abs(x_before[5]) < 1e-9  # nominal hover holds
    x_after = fly_open_loop(s, 10.0, 10.5)
    assert x_after[5] > 0.1  # sinking
    x_push = fly_open_loop(named_scenario("nominal"), 20.0, 20.5)
    x_push_paper = fly_open_loop(Scenario("push", [Impulse(20.0, 0.5, (0.25, 0, 0))]), 20.0, 20.5)
    assert x_push[3] == pytest.approx(0.0, abs=1e-9)
    assert x_push_paper[3] > 0.5  # ≈ 0.25 / 0.0698 · 0.5 minus drag


# -- each event type ---------------------------------------------------------------------------
def test_cog_shift_forward_pitches_nose_down():
    s = Scenario("cog", [CogShift(1.0, (0.01, 0.0, 0.0))])
    c = s.conditions(1.0)
    assert c.params.cog_offset_frd_m == (0.01, 0.0, 0.0)
    xd = derivative(hover_state(), [500.0] * 4, c.params, Effects.none())
    # weight acts ahead of the rotors' centre: τ_y = −c_x ΣT < 0
    assert xd[10] == pytest.approx(-0.01 * AF.mass_kg * AF.gravity_m_s2 / 3.4e-3)
    xd = derivative(
        hover_state(),
        [500.0] * 4,
        Scenario("c", [CogShift(0, (0, 0.01, 0))]).conditions(0).params,
        Effects.none(),
    )
    assert xd[9] > 0.0  # cog to the right: rolls right


def test_inertia_change_slows_angular_acceleration():
    s = Scenario("inertia", [InertiaChange(2.0, (2.0, 2.0, 2.0))])
    w = [520.0, 500.0, 500.0, 500.0]
    x = hover_state(w=0)
    x[12:] = w
    a0 = derivative(x, w, s.conditions(1.0).params, Effects.none())
    a1 = derivative(x, w, s.conditions(2.0).params, Effects.none())
    np.testing.assert_allclose(a1[9:12], 0.5 * a0[9:12], rtol=1e-12)


def test_later_events_override_and_rotor_changes_are_per_rotor():
    s = Scenario(
        "seq",
        [
            MassChange(5.0, 1.2),
            RotorEfficiencyChange(5.0, 3, 0.5),
            MassChange(8.0, 1.0),
            RotorEfficiencyChange(8.0, 1, 0.9),
        ],
    )
    assert s.conditions(6.0).params.mass_kg == pytest.approx(1.2 * AF.mass_kg)
    assert s.conditions(6.0).params.rotor_efficiency == (1.0, 1.0, 0.5, 1.0)
    assert s.conditions(9.0).params.mass_kg == pytest.approx(AF.mass_kg)
    assert s.conditions(9.0).params.rotor_efficiency == (0.9, 1.0, 0.5, 1.0)
    assert s.change_times_s == (5.0, 8.0)


def test_impulses_add_force_and_torque_while_active():
    s = Scenario(
        "imp",
        [
            Impulse(1.0, 1.0, force_ned_n=(0, 0.1, 0)),
            Impulse(1.5, 1.0, torque_frd_n_m=(0, 0, 1e-3)),
        ],
    )
    assert s.conditions(0.9).disturbance == Disturbance()
    d = s.conditions(1.7).disturbance
    assert d.force_ned_n == (0.0, 0.1, 0.0) and d.torque_frd_n_m == (0.0, 0.0, 1e-3)
    assert s.conditions(2.2).disturbance.force_ned_n == (0.0, 0.0, 0.0)
    xd = derivative(
        hover_state(), [500.0] * 4, NOMINAL, Effects.none(), s.conditions(1.7).disturbance
    )
    assert xd[4] > 0.0 and xd[11] > 0.0  # pushed east, yawed right


# -- wind ---------------------------------------------------------------------------------------
def test_wind_is_deterministic_per_seed_and_has_the_requested_statistics():
    wind = Wind(mean_ned_m_s=(2.0, -1.0, 0.0), gust_rms_m_s=(0.8, 0.5, 0.0), ramp_s=0.0)
    a = Scenario("w", wind=wind, seed=3)
    b = Scenario("w", wind=wind, seed=3)
    other = Scenario("w", wind=wind, seed=4)
    ts = np.arange(0.0, 2000.0, 0.5)
    wa = np.array([a.conditions(t).disturbance.wind_ned_m_s for t in ts])
    wb = np.array([b.conditions(t).disturbance.wind_ned_m_s for t in ts])
    wo = np.array([other.conditions(t).disturbance.wind_ned_m_s for t in ts])
    np.testing.assert_array_equal(wa, wb)
    assert np.max(np.abs(wa - wo)) > 0.1
    np.testing.assert_allclose(wa.mean(axis=0), [2.0, -1.0, 0.0], atol=0.15)
    np.testing.assert_allclose(wa.std(axis=0), [0.8, 0.5, 0.0], rtol=0.2, atol=1e-12)


def test_wind_ramps_in_from_its_start_time():
    s = Scenario("w", wind=Wind(mean_ned_m_s=(3.0, 0, 0), start_s=5.0, ramp_s=2.0))
    assert s.conditions(4.9).disturbance.wind_ned_m_s == (0.0, 0.0, 0.0)
    assert s.conditions(6.0).disturbance.wind_ned_m_s[0] == pytest.approx(1.5)
    assert s.conditions(8.0).disturbance.wind_ned_m_s[0] == pytest.approx(3.0)


def test_wind_pushes_a_hovering_vehicle_downwind():
    s = named_scenario("wind")
    x = fly_open_loop(s, 0.0, 3.0)
    assert x[3] > 0.0 and x[4] > 0.0  # the named wind blows toward north-east
    still = fly_open_loop(s, 0.0, 3.0, effects=Effects.none())
    np.testing.assert_allclose(still[3:5], 0.0, atol=1e-9)  # eq. (1) has no drag


# -- battery ------------------------------------------------------------------------------------
def test_battery_sags_and_drains_so_hover_thrust_drifts_up():
    s = named_scenario("battery")
    assert s.conditions(0.0).params.battery_scale == 1.0
    scales, hovers = [], []
    for k in range(60):
        for _ in range(1000):
            s.step_battery(1e-3, AF.mass_kg * AF.gravity_m_s2)
        p = s.conditions(k + 1.0).params
        scales.append(p.battery_scale)
        hovers.append(hover_thrust_norm(AF, p))
    assert all(np.diff(scales) <= 0.0) and scales[-1] < scales[0] < 1.0
    assert hovers[-1] > hovers[0] > hover_thrust_norm(AF) + 0.01
    assert 0.0 < s.battery_soc < 1.0 and s.battery_current_a == pytest.approx(
        0.2 + 3.0 * 0.684, rel=1e-3
    )
    # full command gives less rotor speed than at full battery
    assert rotor_commands_to_speeds([1, 1, 1, 1], AF, p)[0] < 860.0 * scales[0]
    s.reset()
    assert s.battery_soc == 1.0


def test_battery_scale_is_quantised_and_clipped():
    s = Scenario("b", battery=Battery(capacity_mah=1.0, initial_soc=0.01))
    for _ in range(100):
        s.step_battery(1.0, 20.0)
    assert s.battery_soc == 0.0
    assert s.battery_scale == pytest.approx(0.3)
    scale = s.conditions(0.0).params.battery_scale
    assert abs(scale / sc.BATTERY_SCALE_QUANTUM - round(scale / sc.BATTERY_SCALE_QUANTUM)) < 1e-6
    nb = named_scenario("nominal")
    nb.step_battery(1.0, 1.0)
    assert nb.conditions(0.0).params.battery_scale == 1.0


def test_battery_ocv_curve_is_monotonic():
    b = Battery(cells=3)
    v = [b.open_circuit_voltage_v(s) for s in np.linspace(0, 1, 101)]
    assert all(np.diff(v) > 0) and v[-1] == pytest.approx(12.6) and v[0] == pytest.approx(9.9)


# -- named scenarios and TOML tables ---------------------------------------------------------
@pytest.mark.parametrize("name", SCENARIO_NAMES)
def test_every_named_scenario_builds_and_evaluates(name):
    s = named_scenario(name, seed=1)
    for t in (0.0, 10.0, 20.25, 59.0):
        c = s.conditions(t)
        assert isinstance(c.params, TrueParams) and isinstance(c.disturbance, Disturbance)
    assert s.describe()[0].startswith(f"scenario {name!r}")


def test_scenario_from_toml_matches_the_named_paper_scenario():
    text = """
    name = "paper_toml"
    seed = 2
    [[events]]
    type = "mass"
    t_s = 10.0
    factor = 1.3
    [[events]]
    type = "rotor_efficiency"
    t_s = 10.0
    rotor = 1
    efficiency = 0.85
    [[events]]
    type = "impulse"
    t_s = 20.0
    duration_s = 0.5
    force_ned_n = [0.25, 0.0, 0.0]
    """
    s = scenario_from_dict(tomllib.loads(text))
    ref = named_scenario("paper")
    assert s.name == "paper_toml" and s.seed == 2
    for t in (0.0, 10.0, 20.1, 21.0):
        assert s.conditions(t) == ref.conditions(t)


def test_scenario_from_dict_with_base_wind_and_battery():
    s = scenario_from_dict(
        {
            "base": "paper",
            "events": [{"type": "cog_shift", "t_s": 12.0, "offset_frd_m": [0.0, 0.004, 0.0]}],
            "wind": {"mean_ned_m_s": [1.0, 0.0, 0.0]},
            "battery": {"capacity_mah": 300.0},
        }
    )
    assert s.name == "paper"
    assert s.conditions(13.0).params.cog_offset_frd_m == (0.0, 0.004, 0.0)
    assert s.conditions(13.0).params.mass_kg == pytest.approx(1.3 * AF.mass_kg)
    assert s.battery is not None and s.battery.capacity_mah == 300.0
    assert s.conditions(5.0).disturbance.wind_ned_m_s[0] == pytest.approx(1.0)


@pytest.mark.parametrize(
    ("table", "match"),
    [
        ({"nmae": "x"}, "scenario.nmae"),
        ({"seed": -1}, "scenario.seed"),
        ({"base": "nope"}, "scenario.base"),
        ({"events": {"type": "mass"}}, "scenario.events"),
        ({"events": [{"t_s": 1.0}]}, r"scenario.events\[0\]"),
        ({"events": [{"type": "explode", "t_s": 1.0}]}, r"events\[0\].type"),
        ({"events": [{"type": "mass", "t_s": 1.0, "factr": 1.2}]}, r"events\[0\].factr"),
        ({"events": [{"type": "mass", "t_s": 1.0}]}, r"events\[0\]"),
        (
            {"events": [{"type": "rotor_efficiency", "t_s": 1, "rotor": 5, "efficiency": 0.5}]},
            "rotor",
        ),
        (
            {"events": [{"type": "rotor_efficiency", "t_s": 1, "rotor": 2, "efficiency": 1.5}]},
            "efficiency",
        ),
        ({"events": [{"type": "impulse", "t_s": -1, "duration_s": 1}]}, "t_s"),
        ({"events": [{"type": "impulse", "t_s": 1, "duration_s": 0}]}, "duration_s"),
        ({"events": [{"type": "cog_shift", "t_s": 1, "offset_frd_m": [0, 0]}]}, "offset_frd_m"),
        ({"wind": {"gust_rms_m_s": [1, -1, 0]}}, "gust_rms_m_s"),
        ({"wind": {"speed": 3}}, "scenario.wind.speed"),
        ({"battery": {"capacity_mah": 0}}, "capacity_mah"),
        ({"battery": {"cells": 2.5}}, "cells"),
    ],
)
def test_scenario_from_dict_rejects_bad_tables_naming_the_key(table, match):
    with pytest.raises(ConfigError, match=match):
        scenario_from_dict(table)


def test_bad_runtime_inputs():
    s = named_scenario("battery")
    with pytest.raises(InputError, match="t_s"):
        s.conditions(math.nan)
    with pytest.raises(InputError, match="dt_s"):
        s.step_battery(-1.0, 0.5)
    with pytest.raises(InputError, match="total_thrust_n"):
        s.step_battery(1e-3, math.inf)
    with pytest.raises(ConfigError, match="unknown"):
        named_scenario("hurricane")
    with pytest.raises(ConfigError, match="events"):
        Scenario("x", events=["mass"])  # type: ignore[list-item]


def test_conditions_are_cheap_and_cached_between_events():
    s = named_scenario("paper")
    assert s.conditions(11.0).params is s.conditions(12.0).params
    assert s.conditions(1.0).disturbance is s.conditions(2.0).disturbance
