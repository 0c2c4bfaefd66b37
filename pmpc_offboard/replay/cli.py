"""``pmpc-offboard replay``: argparse front end of ``replay.run.run_replay`` (thin).

Registered like the other subcommands: add ``"pmpc_offboard.replay.cli"`` to
``pmpc_offboard.cli.COMMAND_MODULES``. A ``LogFormatError`` propagates to the top-level CLI,
which prints it and exits with code 5.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

HELP = """\
Replay a flight log offline through the learner and the MPC. LOG is a PX4 ULog, a MAVLink .tlog,
a CSV export or a pmpc-offboard flight directory (detected by content). Only airborne segments
are used unless --include-ground. Writes DIR/summary.json (learned/nominal one-step and N-step
position prediction errors in m, segments, frames_skipped) and, per mode: fit -> model.npz
(checkpoint for `fly --model`), fit_errors.csv; shadow -> shadow_commands.csv; report ->
flight.png, fit_errors.png, summary.md."""


def register(sub: Any) -> None:
    """Add the ``replay`` subcommand."""
    p = sub.add_parser(
        "replay",
        help="replay a flight log through the learner and the MPC",
        description=HELP,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("log", type=Path, metavar="LOG", help="log file or flight directory")
    p.add_argument("--mode", choices=("fit", "shadow", "report"), default="report")
    p.add_argument("--out", type=Path, default=Path("out/replay"), metavar="DIR")
    p.add_argument("--rate", type=float, default=50.0, metavar="HZ", help="resampling rate")
    p.add_argument("--include-ground", action="store_true", help="also use ground/bench time")
    p.add_argument("--model", type=Path, default=None, metavar="CKPT",
                   help="shadow: a fit checkpoint's model (default: fit on the log)")  # fmt: skip
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the replay and print the summary's headline figures; return 0."""
    from pmpc_offboard.replay.run import ERROR_KEYS, run_replay

    summary = run_replay(
        args.log, args.mode, args.out, rate_hz=args.rate, include_ground=args.include_ground,
        model_path=args.model,
    )  # fmt: skip
    head = {k: summary.get(k) for k in (*ERROR_KEYS, "segments", "frames_skipped")}
    print(json.dumps(head, indent=2))
    print(f"wrote {Path(args.out) / 'summary.json'}")
    return 0
