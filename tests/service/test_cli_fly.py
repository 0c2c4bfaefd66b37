"""The ``fly`` / ``demo`` command line: options reach the flight, bad input is named."""

import os

from pmpc_offboard.cli import build_parser, main


def test_fly_help_lists_the_options_a_px4_user_needs(capsys):
    parser = build_parser()
    text = parser._subparsers._group_actions[0].choices["fly"].format_help()
    for opt in ("--connect", "--config", "--trajectory", "--duration", "--interface", "--rate",
                "--scenario", "--out", "--confirm-real-vehicle", "--signing-key"):
        assert opt in text, opt
    assert "udpin://0.0.0.0:14540" in text


def test_a_world_readable_signing_key_is_refused_before_anything_flies(tmp_path, capsys):
    # GIVEN a key file anyone may read
    key = tmp_path / "mavlink.key"
    key.write_bytes(os.urandom(32))
    key.chmod(0o644)
    # WHEN fly is asked to sign with it
    code = main(["fly", "--signing-key", str(key), "--out", str(tmp_path / "out")])
    # THEN it stops with a clear message and the bad-usage exit code, and never shows the key
    err = capsys.readouterr().err
    assert code == 2
    assert "chmod 600" in err
    assert key.read_bytes().hex() not in err


def test_bad_config_file_is_a_usage_error(tmp_path, capsys):
    bad = tmp_path / "fly.toml"
    bad.write_text("[fly]\nrate_hz = 'fast'\n")
    assert main(["fly", "--config", str(bad), "--out", str(tmp_path / "out")]) == 2
    assert "rate_hz" in capsys.readouterr().err


def test_the_built_in_simulator_has_px4_like_estimator_noise_unless_turned_off(tmp_path, capsys):
    from pmpc_offboard.commands.fly import build_service_parser as build_arg_parser
    from pmpc_offboard.commands.fly import config_from_args

    assert config_from_args(build_arg_parser().parse_args([])).sim_sensor_noise == "px4"
    off = config_from_args(build_arg_parser().parse_args(["--sensor-noise", "off"]))
    assert off.sim_sensor_noise == "off"
    bad = tmp_path / "fly.toml"
    bad.write_text("[fly]\nsim_sensor_noise = 'gps'\n")
    assert main(["fly", "--config", str(bad), "--out", str(tmp_path / "out")]) == 2
    assert "unknown preset 'gps'" in capsys.readouterr().err


def test_learner_and_ablate_flags_and_toml_reach_the_parallel_mpc(tmp_path, capsys):
    from pmpc_offboard.algorithm.learner_config import LearnerConfig
    from pmpc_offboard.commands.fly import build_service_parser as build_arg_parser
    from pmpc_offboard.commands.fly import config_from_args
    from pmpc_offboard.service.controller_setup import build_pmpc_config

    def cfg_of(argv):
        return config_from_args(build_arg_parser().parse_args(argv))

    cfg = cfg_of(["--learner", "paper", "--ablate", "gate,watchdog"])
    assert build_pmpc_config(cfg).ablate == frozenset({"gate", "watchdog"})
    assert LearnerConfig.from_table(cfg.pmpc["learner"]) == LearnerConfig.paper()
    # GIVEN the same in a TOML file, with a learner table over a preset
    toml = tmp_path / "fly.toml"
    toml.write_text('[fly.pmpc]\nablate = ["trust_region"]\n'
                    '[fly.pmpc.learner]\npreset = "product"\nridge = 0.5\n')
    cfg = cfg_of(["--config", str(toml)])
    assert build_pmpc_config(cfg).ablate == frozenset({"trust_region"})
    assert LearnerConfig.from_table(cfg.pmpc["learner"]) == LearnerConfig.product(ridge=0.5)
    # WHEN flags are given as well THEN they win, and the table's other fields stay
    cfg = cfg_of(["--config", str(toml), "--ablate", "none", "--learner", "rls"])
    assert build_pmpc_config(cfg).ablate == frozenset()
    assert LearnerConfig.from_table(cfg.pmpc["learner"]) == LearnerConfig.preset("rls",
                                                                                  ridge=0.5)
    # AND an unknown layer is a usage error, named, before anything flies
    assert main(["fly", "--ablate", "gatee", "--out", str(tmp_path / "out")]) == 2
    assert "gatee" in capsys.readouterr().err
