"""``pmpc-offboard bench``: the benchmark suite, side by side (thin over ``suite.run_suite``)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from pmpc_offboard.commands.exit_codes import EXIT_FAILURE, EXIT_OK

HELP = """\
Run the benchmark suite on this machine, side by side in one process, and write
DIR/bench.json and DIR/bench.md (the table the README quotes). Items: step_time (MPC step per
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
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from pmpc_offboard.bench.suite import parse_only, run_suite

    only = parse_only(args.only)
    console = Console(stderr=True)
    with Progress(TextColumn("[bold]{task.description}"), BarColumn(),
                  TextColumn("{task.percentage:>3.0f}%"), TimeElapsedColumn(),
                  console=console, transient=False) as prog:
        tasks: dict[str, Any] = {}

        def progress(label: str, frac: float) -> None:
            key = label.split(" ", 1)[0]
            if key not in tasks:
                tasks[key] = prog.add_task(label, total=1.0)
            prog.update(tasks[key], completed=min(max(frac, 0.0), 1.0), description=label)

        result = run_suite(args.out, quick=args.quick, only=only, progress=progress)
    console.print(f"wrote {args.out / 'bench.json'} and {args.out / 'bench.md'} "
                  f"({result['wall_time_s']['total']:.1f} s)")
    for name, err in result["errors"].items():
        console.print(f"[red]item {name} failed: {err}")
    return EXIT_FAILURE if result["errors"] else EXIT_OK
