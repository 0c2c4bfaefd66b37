"""The paper's experiment in process: a --quick run in CI, through the real CLI."""

import json

import numpy as np
import pytest

from pmpc_offboard.cli import main
from pmpc_offboard.errors import ConfigError
from pmpc_offboard.experiment.reproduce import ExperimentConfig, evaluate_targets


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce")
    # GIVEN the paper scenario (mass +30 % and rotor 1 -15 % at 10 s), seed 0, 16 s
    code = main(["reproduce", "--quick", "--seed", "0", "--out", str(out)])
    assert code == 0
    return out, json.loads((out / "summary.json").read_text())


def test_quick_reproduction_writes_summary_table_and_figures(quick_run):
    out, summary = quick_run
    assert set(summary["controllers"]) == {"pmpc", "nominal_mpc"}
    for name in ("fig3_tracks_3d.png", "fig4_states.png", "fig5_errors.png",
                 "model_error_and_step_time.png", "results.md"):
        assert (out / name).stat().st_size > 1000, name
    pm = summary["controllers"]["pmpc"]
    for key in ("rmse_m", "mean_err_m", "max_err_m", "convergence_time_s", "recovery_time_s",
                "constraint_violation", "step_time_ms", "onestep_pred_error_m"):
        assert key in pm, key
    assert set(pm["rmse_m"]) >= {"full", "pre_change", "post_change"}
    assert summary["machine"]["cores"] >= 1


def test_pmpc_beats_nominal_mpc_after_the_mass_change(quick_run):
    _, summary = quick_run
    c = summary["controllers"]
    pmpc, nominal = c["pmpc"]["rmse_m"]["post_change"], c["nominal_mpc"]["rmse_m"]["post_change"]
    # THEN the learner has taken over and PMPC tracks better than the 5 %-off nominal MPC
    # after the change (measured at seed 0: 0.74x over the quick run's 12-16 s window, the
    # hand-over waiting for three passing fits; 0.53x over the 40 s run's 12-20 s window)
    assert c["pmpc"]["learned_fraction"] > 0.3
    assert pmpc < 0.85 * nominal, (pmpc, nominal)
    assert c["pmpc"]["convergence_time_s"] is not None
    assert c["pmpc"]["convergence_time_s"] < 8.0
    assert c["pmpc"]["fallbacks"] == 0


def test_runs_are_saved_for_later_analysis(quick_run):
    out, _ = quick_run
    runs = np.load(out / "runs.npz")
    assert runs["pmpc__state"].shape[1] == 12
    assert np.all(np.isfinite(runs["pmpc__u"]))


def test_targets_report_ratios_and_unknowns():
    per = {"pmpc": {"rmse_m": {"post_change": 0.02, "full": 0.1}},
           "nominal_mpc": {"rmse_m": {"post_change": 0.05}},
           "oracle_mpc": {"rmse_m": {"full": 0.1}}}
    t = evaluate_targets(per)
    assert t["post_change_vs_nominal"]["ratio"] == pytest.approx(0.4)
    assert t["post_change_vs_nominal"]["ok"] is True
    assert t["full_vs_oracle"]["ok"] is True
    assert t["post_change_below_frozen"]["ok"] is None


@pytest.mark.parametrize(("kw", "match"), [
    ({"controllers": ("pmpc", "magic")}, "controllers: unknown"),
    ({"duration_s": -1.0}, "duration_s must be > 0"),
    ({"horizon": 0}, "horizon must be >= 1"),
])
def test_bad_experiment_config_names_the_field(kw, match):
    with pytest.raises(ConfigError, match=match):
        ExperimentConfig(**kw)


def test_cli_reports_bad_usage_with_exit_code_2(tmp_path, capsys):
    assert main(["reproduce", "--controllers", "nope", "--out", str(tmp_path)]) == 2
    assert "controllers" in capsys.readouterr().err


def _cfg(argv):
    from pmpc_offboard.cli import build_parser
    from pmpc_offboard.commands.reproduce import config_from_args

    return config_from_args(build_parser().parse_args(["reproduce", *argv]))


def test_toml_values_are_used_unless_a_flag_is_given(tmp_path):
    # GIVEN an [experiment] table that sets every field the flags also set
    toml = tmp_path / "exp.toml"
    toml.write_text(
        '[experiment]\nscenario = "nominal"\ntrajectory = "circle"\ninterface = "torque"\n'
        'horizon = 12\nseed = 3\nduration_s = 7.0\ncontrollers = ["nominal_mpc"]\n')
    # WHEN no flag is given THEN the file's values are used, not the CLI's defaults
    cfg = _cfg(["--config", str(toml)])
    assert (cfg.scenario, cfg.trajectory, cfg.interface.value, cfg.horizon, cfg.seed,
            cfg.duration_s, cfg.controllers) == (
        "nominal", "circle", "torque", 12, 3, 7.0, ("nominal_mpc",))
    # WHEN flags are given THEN they win, field by field, and the rest still comes from the file
    cfg = _cfg(["--config", str(toml), "--seed", "5", "--trajectory", "helix",
                "--controllers", "pmpc,nominal_mpc"])
    assert (cfg.seed, cfg.trajectory, cfg.controllers) == (5, "helix", ("pmpc", "nominal_mpc"))
    assert (cfg.scenario, cfg.interface.value, cfg.horizon, cfg.duration_s) == (
        "nominal", "torque", 12, 7.0)
    # WHEN neither THEN ExperimentConfig's defaults (the paper's Sec. 4)
    assert _cfg([]) == ExperimentConfig()


def test_quick_keeps_the_files_values_it_does_not_set(tmp_path):
    toml = tmp_path / "exp.toml"
    toml.write_text('[experiment]\nseed = 4\nfrozen_training_s = 3.0\n')
    cfg = _cfg(["--config", str(toml), "--quick"])
    assert (cfg.seed, cfg.frozen_training_s, cfg.duration_s) == (4, 3.0, 16.0)
    assert cfg.controllers == ("pmpc", "nominal_mpc")
    assert _cfg(["--quick", "--duration", "9", "--controllers", "oracle_mpc"]).duration_s == 9.0


def test_unknown_toml_key_is_a_config_error_naming_it(tmp_path):
    toml = tmp_path / "exp.toml"
    toml.write_text('[experiment]\nhorizn = 12\n')
    with pytest.raises(ConfigError, match=r"experiment\.horizn"):
        _cfg(["--config", str(toml)])


def test_controllers_see_the_estimate_and_metrics_use_the_true_state():
    from pmpc_offboard.algorithm.layout import Interface
    from pmpc_offboard.algorithm.references import Hover
    from pmpc_offboard.experiment.closed_loop import Command, run_closed_loop, start_in_offboard
    from sim_bridge.core.simulation import SensorNoise, Simulation

    cfg = ExperimentConfig(sensor_noise="px4", estimator_delay_s=0.01)
    assert cfg.noise() == SensorNoise.px4(delay_s=0.01)
    sim = Simulation(seed=0, sensor_noise=cfg.noise())
    start_in_offboard(sim, (0.0, 0.0, -1.0))
    seen = []

    class Spy:
        name = "spy"

        def step(self, t_s, state, sim_):
            seen.append((state.copy(), sim_.estimate, sim_.state[:12]))
            return Command(u=np.array([0.327, 0.0, 0.0, 0.0]))

    rec = run_closed_loop(sim, Spy(), Hover((0.0, 0.0, -1.0)), Interface.ATTITUDE, 0.5)
    assert all(np.array_equal(s, est) for s, est, _ in seen)
    assert all(not np.array_equal(s, true) for s, _, true in seen)
    np.testing.assert_array_equal(rec.state, np.array([true for _, _, true in seen]))
    with pytest.raises(ConfigError, match="unknown preset"):
        ExperimentConfig(sensor_noise="gps")


def test_learner_and_ablate_come_from_flags_or_toml(tmp_path):
    from pmpc_offboard.algorithm.learner_config import LearnerConfig
    from pmpc_offboard.algorithm.pmpc_config import ModelSelection
    from pmpc_offboard.experiment.reproduce import _new_sim, _reference, build_controllers
    from sim_bridge.core.scenario import named_scenario

    toml = tmp_path / "exp.toml"
    toml.write_text('[experiment]\nablate = ["watchdog"]\nlearner = { preset = "rls" }\n')
    cfg = _cfg(["--config", str(toml)])
    assert cfg.ablate == ("watchdog",) and cfg.learner == LearnerConfig.preset("rls")
    cfg = _cfg(["--config", str(toml), "--learner", "paper", "--ablate", "gate,trust_region"])
    assert cfg.ablate == ("gate", "trust_region") and cfg.learner == LearnerConfig.paper()
    assert _cfg(["--ablate", "none"]).ablate == ()
    # THEN the pmpc controller is built with them
    cfg = ExperimentConfig(controllers=("pmpc",), ablate=("gate", "watchdog"), learner="paper")
    (ctl,) = build_controllers(cfg, _reference(cfg), _new_sim(cfg, named_scenario("paper")))
    assert ctl.pmpc.config.ablate == frozenset({"gate", "watchdog"})
    assert ctl.pmpc.config.model_selection is ModelSelection.GATE
    assert ctl.pmpc.learner.config == LearnerConfig.paper()
    with pytest.raises(ConfigError, match="unknown layer"):
        ExperimentConfig(ablate=("gatee",))
    with pytest.raises(ConfigError, match="unknown preset"):
        ExperimentConfig(learner="best")


def test_scenario_tables_and_overrides_build_the_run_scenario():
    from pmpc_offboard.experiment.reproduce import scenario_label, scenario_of
    from sim_bridge.core.scenario_events import Impulse

    cfg = ExperimentConfig(scenario={"base": "paper", "name": "mine"}, seed=4,
                           scenario_overrides={"impulse.duration_s": 1.0, "change.t_s": 8.0})
    sc = scenario_of(cfg)
    assert sc.seed == 4 and sc.change_times_s == (8.0,)
    assert [e.duration_s for e in sc.events if isinstance(e, Impulse)] == [1.0]
    assert scenario_label(cfg) == "mine (impulse.duration_s=1.0, change.t_s=8.0)"


@pytest.mark.parametrize(("kw", "match"), [
    ({"scenario_overrides": {"impulse.duration_s": 0.0}}, "must be > 0"),
    ({"scenario": "nominal", "scenario_overrides": {"impulse.t_s": 3.0}}, "no impulse event"),
    ({"scenario": {"base": "paper", "seed": 3}}, "scenario.seed"),
    ({"trajectory": "spiral"}, "unknown name 'spiral'"),
])
def test_bad_scenarios_and_references_fail_when_the_config_is_built(kw, match):
    with pytest.raises(ConfigError, match=match):
        ExperimentConfig(**kw)
