"""``pmpc-offboard bench``: the benchmark suite, side by side (thin over ``suite.run_suite``)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from pmpc_offboard.commands import rate_check
from pmpc_offboard.commands.console_progress import progress_bars
from pmpc_offboard.commands.exit_codes import EXIT_FAILURE, EXIT_OK

HELP = """\
Run the benchmark suite on this machine, side by side in one process, and write
DIR/bench.json and DIR/bench.md (docs/performance.md quotes it). Items: step_time (MPC step per
solver: Clarabel, OSQP, CasADi+IPOPT NMPC), tracking (PMPC vs baselines on the same plant),
learning (artificial-system variants after a dynamics change), loop (daemon tick latency),
scaling (horizon, pool size, network width). Needs the bench extra: pip install -e '.[bench]'.

exit codes: 0 every item ran, 1 an item failed (its error is in DIR/bench.json).

"""


def register(subparsers: Any) -> None:
    """Add the ``bench`` subcommand to an ``argparse`` subparsers object."""
    p = subparsers.add_parser(
        "bench", help="run the benchmark suite (solvers, tracking, learning, loop, scaling)",
        description=HELP + rate_check.HELP, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=Path("out/bench"), metavar="DIR",
                   help="output directory (default out/bench)")
    p.add_argument("--quick", action="store_true",
                   help="tiny problems (seconds): checks the benchmark code runs, for CI")
    p.add_argument("--only", default=None, metavar="ITEM,...",
                   help="comma-separated subset of step_time,tracking,learning,loop,scaling")
    p.add_argument("--horizons", default=None, metavar="N,...",
                   help="step_time: the MPC horizons to fly (default 10,20,40)")
    p.add_argument("--interface", default=None, choices=["attitude", "rates", "torque"],
                   help="step_time: the control interface (default attitude)")
    p.add_argument("--load", default="idle", choices=["idle", "busy-core"],
                   help="loop and --check-rate: busy-core runs one busy process on another CPU "
                        "meanwhile")
    p.add_argument("--one-core", action="store_true",
                   help="loop and --check-rate: pin the daemon, its controller process and the "
                        "simulator to one CPU")
    rate_check.add_arguments(p)
    p.set_defaults(func=run)


def step_time_config(horizons: str | None, interface: str | None) -> Any:
    """Return item 1's ``StepTimeConfig`` from ``--horizons`` / ``--interface`` (None: default).

    Raises ConfigError (exit 2) on a malformed horizon list.
    """
    from pmpc_offboard.bench.mpc_timing import StepTimeConfig
    from pmpc_offboard.errors import ConfigError

    if horizons is None and interface is None:
        return None
    kw: dict[str, Any] = {}
    if horizons is not None:
        try:
            kw["horizons"] = tuple(int(h) for h in horizons.split(",") if h.strip())
        except ValueError as exc:
            raise ConfigError(f"--horizons must be integers like 10,20, got {horizons!r}") from exc
    if interface is not None:
        kw["interface"] = interface
    return StepTimeConfig(**kw)


def load_of(args: argparse.Namespace) -> str:
    """Return the load condition of ``--load`` / ``--one-core`` (ConfigError if both)."""
    if args.one_core and args.load != "idle":
        from pmpc_offboard.errors import ConfigError

        raise ConfigError("--one-core and --load busy-core are separate conditions: give one")
    return "one-core" if args.one_core else str(args.load)


def run(args: argparse.Namespace) -> int:
    """Run the suite with a rich progress bar (0, or 1 if an item failed), or the rate check."""
    from rich.console import Console

    from pmpc_offboard.bench.suite import parse_only, run_suite

    loop_load = load_of(args)
    if args.check_rate:
        if args.only or args.quick or args.horizons or args.interface:
            from pmpc_offboard.errors import ConfigError

            raise ConfigError("--check-rate runs alone: --only, --quick, --horizons and "
                              "--interface are the suite's options")
        return rate_check.run(args, loop_load)
    only = parse_only(args.only)
    step_time = step_time_config(args.horizons, args.interface)
    console = Console(stderr=True)
    # one bar per item: its labels start with the item's name
    with progress_bars(console, key=lambda label: label.split(" ", 1)[0]) as progress:
        result = run_suite(args.out, quick=args.quick, only=only, progress=progress,
                           step_time=step_time, loop_load=loop_load)
    console.print(f"wrote {args.out / 'bench.json'} and {args.out / 'bench.md'} "
                  f"({result['wall_time_s']['total']:.1f} s)")
    for name, err in result["errors"].items():
        console.print(f"[red]item {name} failed: {err}")
    return EXIT_FAILURE if result["errors"] else EXIT_OK
