"""``pmpc-offboard``: the command-line entry point.

Exit codes (documented in ``--help`` and the README):

- 0  success (also after a Ctrl-C that ended in a clean landing)
- 1  the run failed (the vehicle did not complete the flight, a run raised)
- 2  bad usage or configuration (the message names the option or key)
- 3  link error (URI, port, serial device) or no vehicle answered
- 4  the vehicle refused a command (arming, mode switch) or a safety check stopped the run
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
from pmpc_offboard.errors import ConfigError, InputError, LinkError, LogFormatError, VehicleError

EXIT_OK = 0
EXIT_FAILURE = 1
EXIT_USAGE = 2
EXIT_LINK = 3
EXIT_VEHICLE = 4
EXIT_LOG = 5

#: Modules that provide ``register(subparsers)``; only subcommands that really work are listed.
COMMAND_MODULES: tuple[str, ...] = (
    "pmpc_offboard.commands.fly",
    "pmpc_offboard.commands.reproduce",
    "pmpc_offboard.commands.campaign",
    "pmpc_offboard.replay.cli",
    "pmpc_offboard.bench.cli",
)

EPILOG = """\
exit codes: 0 success, 1 run failed, 2 bad usage/config, 3 link error or no vehicle,
            4 vehicle refused a command / safety stop, 5 unreadable flight log
README.md has the quick start, docs/output-formats.md every output file."""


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
    try:
        return int(args.func(args))
    except (ConfigError, InputError) as exc:
        print(f"pmpc-offboard: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except LinkError as exc:
        print(f"pmpc-offboard: link error: {exc}", file=sys.stderr)
        return EXIT_LINK
    except VehicleError as exc:
        print(f"pmpc-offboard: vehicle error: {exc}", file=sys.stderr)
        return EXIT_VEHICLE
    except LogFormatError as exc:
        print(f"pmpc-offboard: log error: {exc}", file=sys.stderr)
        return EXIT_LOG


if __name__ == "__main__":
    sys.exit(main())
