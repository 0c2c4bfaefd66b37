"""Scenario parameter overrides: the push's force and length, the change's size and time."""

import pytest

from pmpc_offboard.errors import ConfigError
from sim_bridge.core.scenario import named_scenario
from sim_bridge.core.scenario_events import Impulse, MassChange, RotorEfficiencyChange
from sim_bridge.core.scenario_overrides import override_scenario


def test_push_force_and_length_are_replaced_and_act_as_given():
    base = named_scenario("paper", seed=3)
    sc = override_scenario(base, {"impulse.force_ned_n": [1.0, 0.0, 0.0],
                                  "impulse.duration_s": 2.0})
    (push,) = [e for e in sc.events if isinstance(e, Impulse)]
    assert push.force_ned_n == (1.0, 0.0, 0.0) and push.duration_s == 2.0 and push.t_s == 20.0
    # the plant sees the new push: on at 21.5 s (inside 2 s), off in the original
    assert sc.disturbance_at(21.5).force_ned_n == (1.0, 0.0, 0.0)
    assert base.disturbance_at(21.5).force_ned_n == (0.0, 0.0, 0.0)
    assert sc.seed == 3 and sc.name == "paper"
    # the base scenario is unchanged
    (orig,) = [e for e in base.events if isinstance(e, Impulse)]
    assert orig.duration_s == 0.5


def test_change_time_moves_every_dynamics_change_and_size_is_per_type():
    sc = override_scenario(named_scenario("paper"), {"change.t_s": 12.0, "mass.factor": 1.5})
    assert sc.change_times_s == (12.0,)
    mass = next(e for e in sc.events if isinstance(e, MassChange))
    rotor = next(e for e in sc.events if isinstance(e, RotorEfficiencyChange))
    assert mass.factor == 1.5 and rotor.t_s == 12.0
    nominal_mass = sc.nominal.mass_kg
    assert sc.params_at(11.9).mass_kg == nominal_mass
    assert sc.params_at(12.0).mass_kg == pytest.approx(1.5 * nominal_mass)


def test_an_index_picks_one_event_of_a_type():
    sc = override_scenario(named_scenario("paper"), {"impulse[0].t_s": 25.0})
    assert [e.t_s for e in sc.events if isinstance(e, Impulse)] == [25.0]
    with pytest.raises(ConfigError, match=r"has 1 impulse event"):
        override_scenario(named_scenario("paper"), {"impulse[1].t_s": 25.0})


@pytest.mark.parametrize(("overrides", "match"), [
    ({"impulse.duration_s": -1.0}, r"'impulse.duration_s'.*must be > 0"),
    ({"impulse.strength": 1.0}, r"Impulse has no field 'strength'"),
    ({"gust.t_s": 1.0}, r"'gust' unknown"),
    ({"mass": 1.0}, r"expected '<event>.<field>'"),
    ({"change.factor": 1.0}, r"'change' takes only 't_s'"),
    ({"wind.ramp_s": 1.0}, r"has no wind"),
])
def test_bad_overrides_name_the_key(overrides, match):
    with pytest.raises(ConfigError, match=match):
        override_scenario(named_scenario("paper"), overrides)


def test_an_override_that_matches_nothing_is_an_error_not_ignored():
    with pytest.raises(ConfigError, match=r"scenario 'nominal' has no impulse event"):
        override_scenario(named_scenario("nominal"), {"impulse.duration_s": 1.0})


def test_wind_fields_are_overridden_through_their_validation():
    sc = override_scenario(named_scenario("wind", seed=1), {"wind.gust_rms_m_s": [0, 0, 0]})
    assert sc.wind is not None and sc.wind.gust_rms_m_s == (0.0, 0.0, 0.0)
    assert sc.wind.mean_ned_m_s == (1.2, 0.9, 0.0)
