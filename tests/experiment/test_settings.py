"""The reproduction's named settings: limits, weights, plant, trajectory parameters."""

import math

import pytest

from pmpc_offboard.algorithm.mpc_config import MPCConfig
from pmpc_offboard.algorithm.references import Circle, Figure8
from pmpc_offboard.cli import build_parser
from pmpc_offboard.commands.reproduce import config_from_args
from pmpc_offboard.errors import ConfigError
from pmpc_offboard.experiment.reproduce import (
    ExperimentConfig,
    _mpc_config,
    _new_sim,
    _reference,
    run_controller,
)
from pmpc_offboard.experiment.settings import plant_effects, with_limits, with_weights
from sim_bridge.core.airframe import Effects
from sim_bridge.core.autopilot.params import AutopilotParams
from sim_bridge.core.scenario import named_scenario


def _cfg(argv):
    return config_from_args(build_parser().parse_args(["reproduce", *argv]))


def test_paper_limits_are_sec_4s_and_the_default():
    mpc = with_limits(MPCConfig(), "paper")
    assert mpc.velocity_max_m_s == (1.0,) * 3 and mpc.velocity_min_m_s == (-1.0,) * 3
    assert mpc.euler_rate_max_rad_s == pytest.approx((math.pi / 15,) * 3)
    assert _mpc_config(ExperimentConfig()) == MPCConfig()


def test_airframe_limits_are_the_simulated_vehicles_px4_limits():
    p = AutopilotParams()
    mpc = _mpc_config(ExperimentConfig(limits="airframe"))
    assert mpc.velocity_max_m_s == (p.MPC_XY_VEL_MAX, p.MPC_XY_VEL_MAX, p.MPC_Z_VEL_MAX_DN)
    assert mpc.velocity_min_m_s == (-p.MPC_XY_VEL_MAX, -p.MPC_XY_VEL_MAX, -p.MPC_Z_VEL_MAX_UP)
    assert mpc.euler_rate_max_rad_s == pytest.approx(
        (math.radians(220.0), math.radians(220.0), math.radians(100.0)))
    # a vehicle configured otherwise gives other limits
    slow = with_limits(MPCConfig(), "airframe", AutopilotParams(MPC_XY_VEL_MAX=1.5))
    assert slow.velocity_max_m_s[0] == 1.5
    with pytest.raises(ConfigError, match="limits: unknown 'fast'"):
        ExperimentConfig(limits="fast")


def test_paper_weights_are_eq_26_in_the_roles_of_eq_20():
    mpc = with_weights(MPCConfig(), "paper")
    assert mpc.state_weights == (1.0,) * 12 and mpc.input_weights == (10.0,) * 4
    assert mpc.input_rate_weights == (0.0,) * 4
    assert (mpc.terminal_cost, mpc.terminal_weight_scale) == ("scaled", 1.0)
    assert with_weights(MPCConfig(), "product") == MPCConfig()
    assert _mpc_config(_cfg(["--weights", "paper"])) == with_weights(MPCConfig(), "paper")


def test_paper_plant_is_eq_1_in_the_simulator():
    assert plant_effects("full") == Effects.all()
    assert plant_effects("paper") == Effects.paper()
    cfg = _cfg(["--plant", "paper", "--interface", "torque"])
    assert _new_sim(cfg, named_scenario("paper")).effects == Effects.paper()
    with pytest.raises(ConfigError, match="plant: unknown"):
        ExperimentConfig(plant="real")


def test_trajectory_params_from_the_file_or_the_flag(tmp_path):
    toml = tmp_path / "exp.toml"
    toml.write_text('[experiment]\ntrajectory = "circle"\n'
                    '[experiment.trajectory_params]\nspeed_m_s = 2.0\n')
    ref = _reference(_cfg(["--config", str(toml)]))
    assert isinstance(ref, Circle) and ref.speed_m_s == 2.0
    assert ref.center_ned_m == (0.0, 0.0, -1.0)  # the start point, unless given
    cfg = _cfg(["--trajectory", "figure8", "--trajectory-param", "peak_speed_m_s=1.5",
                "--trajectory-param", "center_ned_m=[0, 1, -2]"])
    ref = _reference(cfg)
    assert isinstance(ref, Figure8) and ref.peak_speed_m_s == 1.5
    assert ref.center_ned_m == (0.0, 1.0, -2.0)
    with pytest.raises(ConfigError, match="circle"):
        _cfg(["--trajectory", "circle", "--trajectory-param", "sped=2"])
    with pytest.raises(ConfigError, match="KEY=VALUE"):
        _cfg(["--trajectory-param", "2"])


def test_the_papers_torque_setting_flies_on_the_paper_plant():
    # GIVEN eq. (1) as the plant and the torque interface (the paper's setting, literally)
    cfg = ExperimentConfig(plant="paper", interface="torque", controllers=("oracle_mpc",),
                           duration_s=5.6, scenario="nominal")
    m = run_controller(cfg, "oracle_mpc").metrics
    # THEN the MPC on the plant's own model (eq. 1) converges onto the helix within 3 s and
    # tracks it to the millimetre (measured over 15 s: RMSE 0.3 mm over 5-15 s)
    assert m["fallbacks"] == 0 and not m["diverged"]
    assert m["convergence_time_s"] is not None and m["convergence_time_s"] < 3.5
    assert m["rmse_m"]["full"] < 0.01
