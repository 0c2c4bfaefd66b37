"""One exit-code mapping for every command: outcomes, project errors, and each --help says it."""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import pytest

from pmpc_offboard.cli import build_parser, main
from pmpc_offboard.commands.exit_codes import (
    EXIT_FAILURE,
    EXIT_LINK,
    EXIT_LOG,
    EXIT_OK,
    EXIT_USAGE,
    EXIT_VEHICLE,
    OUTCOME_EXIT,
    exit_code_of_outcome,
    run_command,
)
from pmpc_offboard.errors import (
    ConfigError,
    InputError,
    LinkError,
    LogFormatError,
    PmpcError,
    UriError,
    VehicleError,
)
from pmpc_offboard.service.flight_outcome import Outcome

ROOT = Path(__file__).resolve().parents[1]


def test_every_flight_outcome_has_its_exit_code():
    # a new Outcome must be given a code here (it would otherwise exit 1 unnoticed)
    assert set(OUTCOME_EXIT) == {str(o) for o in Outcome}
    assert exit_code_of_outcome(Outcome.COMPLETED) == EXIT_OK
    assert exit_code_of_outcome(Outcome.INTERRUPTED) == EXIT_OK
    assert exit_code_of_outcome(Outcome.ABORTED) == EXIT_FAILURE
    for o in (Outcome.TAKEN_OVER, Outcome.FAILSAFE, Outcome.SAFETY_STOP):
        assert exit_code_of_outcome(o) == EXIT_VEHICLE, o
    assert exit_code_of_outcome("something new") == EXIT_FAILURE


@pytest.mark.parametrize(("exc", "code", "prefix"), [
    (ConfigError("rate_hz must be > 0"), EXIT_USAGE, "error"),
    (InputError("bad value"), EXIT_USAGE, "error"),
    (UriError("bad URI"), EXIT_USAGE, "error"),  # a link's usage error is bad usage
    (LinkError("port in use"), EXIT_LINK, "link error"),
    (VehicleError("arming refused"), EXIT_VEHICLE, "vehicle error"),
    (LogFormatError("truncated"), EXIT_LOG, "log error"),
])
def test_project_errors_map_to_their_code_with_the_message(exc, code, prefix, capsys):
    def handler(args: argparse.Namespace) -> int:
        raise exc

    assert run_command(handler, argparse.Namespace(), prog="x") == code
    assert capsys.readouterr().err.strip() == f"x: {prefix}: {exc}"


def test_other_exceptions_are_not_swallowed():
    def handler(args: argparse.Namespace) -> int:
        raise PmpcError("a project error without a code") if args.project else RuntimeError("bug")

    with pytest.raises(PmpcError):
        run_command(handler, argparse.Namespace(project=True))
    with pytest.raises(RuntimeError):
        run_command(handler, argparse.Namespace(project=False))


def test_every_help_names_the_exit_codes():
    parser = build_parser()
    assert "exit codes: 0 success" in parser.format_help()
    commands = parser._subparsers._group_actions[0].choices
    assert {"fly", "demo", "reproduce", "campaign", "replay", "bench"} <= set(commands)
    for name, sub in commands.items():
        assert "exit codes" in sub.format_help(), name


def test_no_command_is_bad_usage(capsys):
    assert main([]) == EXIT_USAGE
    assert "COMMAND" in capsys.readouterr().out


def test_python_m_service_exits_like_fly(tmp_path):
    # GIVEN a [fly] table with a safety limit where it no longer belongs
    bad = tmp_path / "fly.toml"
    bad.write_text("[fly]\ntilt_max_rad = 0.4\n")
    # WHEN the daemon's own entry point is started with it
    proc = subprocess.run(
        [sys.executable, "-m", "pmpc_offboard.service", "--config", str(bad), "--out",
         str(tmp_path / "o"), "-q"],
        capture_output=True, text=True, timeout=120, cwd=ROOT)
    # THEN it is the bad-usage code of `pmpc-offboard fly`, with the key to use instead
    assert proc.returncode == EXIT_USAGE, proc.stderr[-2000:]
    assert "tilt_max_rad -> safety.tilt_max_rad" in proc.stderr
    assert not (tmp_path / "o").exists()  # nothing flew
