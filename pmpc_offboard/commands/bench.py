"""``pmpc-offboard bench``: the benchmark suite, side by side (thin over ``suite.run_suite``)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from pmpc_offboard.commands.console_progress import progress_bars
from pmpc_offboard.commands.exit_codes import EXIT_FAILURE, EXIT_OK

HELP = """\
Run the benchmark suite on this machine, side by side in one process, and write
DIR/bench.json and DIR/bench.md (docs/performance.md quotes it). Items: step_time (MPC step per
solver: Clarabel, OSQP, CasADi+IPOPT NMPC), tracking (PMPC vs baselines on the same plant),
learning (artificial-system variants after a dynamics change), loop (daemon tick latency),
scaling (horizon, pool size, network width). Needs the bench extra: pip install -e '.[bench]'.

exit codes: 0 every item ran, 1 an item failed (its error is in DIR/bench.json)."""


def register(subparsers: Any) -> None:
    """Add the ``bench`` subcommand to an ``argparse`` subparsers object."""
    p = subparsers.add_parser(
        "bench", help="run the benchmark suite (solvers, tracking, learning, loop, scaling)",
        description=HELP, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=Path("out/bench"), metavar="DIR",
                   help="output directory (default out/bench)")
    p.add_argument("--quick", action="store_true",
                   help="tiny problems (seconds): checks the benchmark code runs, for CI")
    p.add_argument("--only", default=None, metavar="ITEM,...",
                   help="comma-separated subset of step_time,tracking,learning,loop,scaling")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the suite with a rich progress bar; return 0, or 1 if an item failed."""
    from rich.console import Console

    from pmpc_offboard.bench.suite import parse_only, run_suite

    only = parse_only(args.only)
    console = Console(stderr=True)
    # one bar per item: its labels start with the item's name
    with progress_bars(console, key=lambda label: label.split(" ", 1)[0]) as progress:
        result = run_suite(args.out, quick=args.quick, only=only, progress=progress)
    console.print(f"wrote {args.out / 'bench.json'} and {args.out / 'bench.md'} "
                  f"({result['wall_time_s']['total']:.1f} s)")
    for name, err in result["errors"].items():
        console.print(f"[red]item {name} failed: {err}")
    return EXIT_FAILURE if result["errors"] else EXIT_OK
