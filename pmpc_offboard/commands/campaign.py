"""``pmpc-offboard campaign``: the reproduce harness over conditions × controllers × seeds."""

from __future__ import annotations

import argparse
import signal
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from types import FrameType
from typing import Any

HELP = """\
Run an evaluation campaign: every cell is one in-process run of the `reproduce` harness (one
controller, one seed) on one condition of the grid in CAMPAIGN.toml. The same seed gives every
controller the same plant and model error, so the report compares them in pairs.

Writes DIR/plan.json, DIR/cells/<id>.json (one per finished cell, written atomically; the id
is a hash of the cell's configuration), DIR/journal.jsonl, and at the end the report:
DIR/campaign.json, DIR/campaign.md and DIR/figures/*.png (mean ± sd, median, worst, 95 %
intervals, diverged fraction, paired ratios and win rates; schemas in docs/output-formats.md).

Ctrl-C (or SIGTERM) stops at once: only the cells in flight are lost, the workers are
stopped; --resume runs what is missing.
`pmpc-offboard campaign report DIR` rebuilds the report from the cells (bit for bit).

exit codes: 0 every cell finished (failed cells are reported, not fatal), 1 interrupted,
2 bad campaign file or option."""

REPORT_HELP = """\
Rebuild DIR/campaign.json, DIR/campaign.md and DIR/figures from DIR/plan.json and DIR/cells
alone. The output depends on the cells only (fixed order, no clock), so it is the same bit for
bit every time; cells not run yet are reported as such."""


def _terminate(signum: int, frame: FrameType | None) -> None:
    raise KeyboardInterrupt


@contextmanager
def _sigterm_as_interrupt() -> Iterator[None]:
    """SIGTERM (``kill PID``, a service manager) stops the campaign like Ctrl-C does."""
    previous = signal.signal(signal.SIGTERM, _terminate)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def register(sub: Any) -> None:
    """Add the ``campaign`` subcommand (and ``campaign report``)."""
    p = sub.add_parser("campaign", help="run an evaluation campaign over seeds and conditions",
                       description=HELP, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", type=Path, metavar="CAMPAIGN.toml",
                   help="campaign file: [campaign], [experiment] and [grid] (docs/results.md)")
    p.add_argument("--out", type=Path, metavar="DIR", help="output directory")
    p.add_argument("--engine", choices=["local", "ray"], default=None,
                   help="local: a process pool on this machine (default); ray: Ray tasks "
                   "(pip install 'pmpc-offboard[ray]')")
    p.add_argument("--address", default=None, metavar="ADDR",
                   help="address of an existing Ray cluster (default: start Ray locally)")
    p.add_argument("--workers", type=int, default=None, metavar="K",
                   help="cells run at once (default: campaign.workers, else one per core; "
                   "with --address, the cluster's CPUs)")
    p.add_argument("--resume", action="store_true",
                   help="continue the campaign in DIR: finished cells are not run again")
    p.add_argument("--retry-failed", action="store_true",
                   help="with --resume, also run again the cells recorded as failed")
    p.add_argument("--no-report", action="store_true", help="do not build the report at the end")
    p.set_defaults(func=run)
    rsub = p.add_subparsers(dest="campaign_command", metavar="report")
    r = rsub.add_parser("report", help="rebuild the report of a campaign directory",
                        description=REPORT_HELP,
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    r.add_argument("dir", type=Path, metavar="DIR", help="campaign directory")
    r.set_defaults(func=report)


def report(args: argparse.Namespace) -> int:
    """Rebuild the report of ``args.dir``; return 0."""
    from pmpc_offboard.campaign.report import build_report

    rep = build_report(args.dir)
    c = rep["cells"]
    print(f"wrote {args.dir}/campaign.json, campaign.md and figures: {c['ok']} finished, "
          f"{c['failed']} failed, {c['pending']} not run", file=sys.stderr)
    return 0


def run(args: argparse.Namespace) -> int:
    """Run the campaign of ``args.config`` into ``args.out``; return the exit code."""
    from rich.console import Console

    from pmpc_offboard.campaign.engines import make_engine
    from pmpc_offboard.campaign.live import LiveView
    from pmpc_offboard.campaign.report import build_report
    from pmpc_offboard.campaign.runner import run_campaign
    from pmpc_offboard.campaign.spec import describe, load_plan
    from pmpc_offboard.errors import ConfigError

    if args.config is None or args.out is None:
        raise ConfigError("campaign needs --config CAMPAIGN.toml and --out DIR "
                          "(or: campaign report DIR)")
    if args.workers is not None and args.workers < 1:
        raise ConfigError(f"--workers must be >= 1, got {args.workers}")
    if args.retry_failed and not args.resume:
        raise ConfigError("--retry-failed goes with --resume")
    plan = load_plan(args.config)
    s = plan.settings
    engine = make_engine(args.engine or s.engine, args.workers or s.workers,
                         args.address or s.address)
    console = Console(stderr=True)
    for line in describe(plan):
        console.print(line)
    view = LiveView(console)
    try:
        with _sigterm_as_interrupt():
            outcome = run_campaign(plan, args.out, engine, resume=args.resume,
                                   retry_failed=args.retry_failed,
                                   source_text=args.config.read_text(), observer=view)
    except KeyboardInterrupt:  # while preparing DIR, before any cell was handed out
        console.print("interrupted before the campaign started; continue with --resume",
                      soft_wrap=True)
        return 1
    finally:
        view.close()
    if outcome.interrupted:
        console.print(f"interrupted: {outcome.ok + outcome.failed} cell(s) finished in this run, "
                      f"{len(outcome.lost)} in flight lost; continue with --resume",
                      soft_wrap=True)
        return 1
    console.print(f"{outcome.ok} cell(s) finished, {outcome.failed} failed, {outcome.skipped} "
                  "already on disk")
    if not args.no_report:
        build_report(args.out)
        console.print(f"wrote {args.out}/campaign.json, campaign.md and figures")
    return 0
