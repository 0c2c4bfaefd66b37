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
