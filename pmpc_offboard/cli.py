"""``pmpc-offboard``: the command-line entry point (the subcommands live in ``commands/``).

Exit codes (one mapping for every subcommand, ``commands/exit_codes.py``; documented in
``--help`` and the README):

- 0  success (also after a Ctrl-C that ended in a clean landing)
- 1  the run failed or was aborted (the vehicle did not complete the flight, a run raised)
- 2  bad usage or configuration (the message names the option or key)
- 3  link error (URI, port, serial device) or no vehicle answered
- 4  the vehicle refused a command (arming, mode switch), a pilot or PX4's failsafe took over,
  or a safety check stopped the run
- 5  a flight log could not be read (replay)
"""

from __future__ import annotations

import os

# Before numpy loads: one BLAS thread per process. The learner's least-squares fits are small;
# OpenBLAS's thread pool fighting the control loop for the cores made them 13x slower (measured).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse
import importlib
import logging
import sys
from collections.abc import Sequence

from pmpc_offboard import __version__
from pmpc_offboard.commands.exit_codes import (
    EXIT_CODES_HELP,
    EXIT_FAILURE,
    EXIT_LINK,
    EXIT_LOG,
    EXIT_OK,
    EXIT_USAGE,
    EXIT_VEHICLE,
    run_command,
)

#: Modules that provide ``register(subparsers)``; only subcommands that really work are listed.
COMMAND_MODULES: tuple[str, ...] = (
    "pmpc_offboard.commands.fly",
    "pmpc_offboard.commands.reproduce",
    "pmpc_offboard.commands.campaign",
    "pmpc_offboard.commands.replay",
    "pmpc_offboard.commands.bench",
)

EPILOG = f"""\
{EXIT_CODES_HELP}
See README.md for the quick start and docs/output-formats.md for every output file."""


def build_parser() -> argparse.ArgumentParser:
    """Return the argument parser with every registered subcommand."""
    parser = argparse.ArgumentParser(
        prog="pmpc-offboard",
        description=(
            "Fly a PX4 multicopter offboard with the NN-based Parallel MPC of Qi et al. "
            "(Processes 2023, 11, 1706): a neural 'artificial system' learns the vehicle's "
            "dynamics online from an experience pool while a constrained MPC predicts with it and "
            "sends "
            "thrust/attitude setpoints over MAVLink. Without --connect, commands fly the built-in "
            "loopback simulator."
        ),
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    parser.add_argument(
        "-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)"
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI and return its exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    level = logging.WARNING - 10 * min(int(args.verbose), 2)
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    if not getattr(args, "func", None):
        parser.print_help()
        return EXIT_USAGE
    return run_command(args.func, args)

__all__ = ["EXIT_FAILURE", "EXIT_LINK", "EXIT_LOG", "EXIT_OK", "EXIT_USAGE", "EXIT_VEHICLE",
           "build_parser", "main"]


if __name__ == "__main__":
    sys.exit(main())
