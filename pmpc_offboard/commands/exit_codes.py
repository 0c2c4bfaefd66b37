"""The exit codes of every ``pmpc-offboard`` command, and the one mapping of errors and outcomes.

- 0  success (also after a Ctrl-C that ended in a clean landing)
- 1  the run failed or was aborted (the vehicle did not complete the flight, a run raised,
  a campaign was interrupted, a benchmark item failed, ``bench --check-rate`` found no rate
  that holds)
- 2  bad usage or configuration (the message names the option or key)
- 3  link error (URI, port, serial device) or no vehicle answered
- 4  the vehicle refused a command (arming, mode switch), a pilot or ground station took over,
  PX4's failsafe acted, or a safety check stopped the run
- 5  a flight log could not be read (replay)
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable

from pmpc_offboard.errors import (
    ConfigError,
    InputError,
    LinkError,
    LogFormatError,
    PmpcError,
    VehicleError,
)

EXIT_OK = 0
EXIT_FAILURE = 1
EXIT_USAGE = 2
EXIT_LINK = 3
EXIT_VEHICLE = 4
EXIT_LOG = 5

#: the epilog of every ``--help`` that lists the codes
EXIT_CODES_HELP = """\
exit codes: 0 success, 1 run failed/aborted, 2 bad usage/config, 3 link error or no vehicle,
            4 vehicle refused a command / taken over / failsafe / safety stop,
            5 unreadable flight log"""

#: flight outcome (``service.supervisor.Outcome`` value) -> exit code; any other outcome is 1
OUTCOME_EXIT: dict[str, int] = {
    "completed": EXIT_OK,
    "interrupted": EXIT_OK,  # Ctrl-C / SIGTERM, landed and disarmed
    "taken_over": EXIT_VEHICLE,
    "failsafe": EXIT_VEHICLE,
    "safety_stop": EXIT_VEHICLE,
    "aborted": EXIT_FAILURE,
}

#: project exception -> (exit code, message prefix); the first matching class wins
_ERROR_EXIT: tuple[tuple[type[Exception], int, str], ...] = (
    (ConfigError, EXIT_USAGE, "error"),  # UriError (a ConfigError and a LinkError) is usage
    (InputError, EXIT_USAGE, "error"),
    (LinkError, EXIT_LINK, "link error"),
    (VehicleError, EXIT_VEHICLE, "vehicle error"),
    (LogFormatError, EXIT_LOG, "log error"),
)


def exit_code_of_outcome(outcome: str) -> int:
    """Return the exit code of a flight's outcome (``Outcome`` or its string value)."""
    return OUTCOME_EXIT.get(str(outcome), EXIT_FAILURE)


def _error_exit(exc: BaseException) -> tuple[int, str] | None:
    """Return (exit code, message prefix) of a project exception, None for any other."""
    for cls, code, kind in _ERROR_EXIT:
        if isinstance(exc, cls):
            return code, kind
    return None


def run_command(func: Callable[[argparse.Namespace], int], args: argparse.Namespace,
                prog: str = "pmpc-offboard") -> int:
    """Run a command's handler; return its code, or the code of the project error it raised.

    The error's message goes to stderr, prefixed with ``prog`` and its kind; any other
    exception propagates (a bug: its traceback is the report).
    """
    try:
        return int(func(args))
    except PmpcError as exc:
        mapped = _error_exit(exc)
        if mapped is None:
            raise
        print(f"{prog}: {mapped[1]}: {exc}", file=sys.stderr)
        return mapped[0]
