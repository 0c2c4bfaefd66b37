"""``pmpc-offboard replay``: argparse front end of ``replay.run.run_replay`` (thin).

A ``LogFormatError`` propagates to the top-level CLI, which prints it and exits with code 5.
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
flight.png, fit_errors.png, summary.md.

Our own flight directories (controller.csv) are replayed on their recorded tick times when the
ticks are one control period apart (as in lockstep): no resampling, so the transitions are the
ones the flight's experience pool stored.

shadow --trajectory NAME: the MPC runs on the logged states against that trajectory (built as
`fly --trajectory NAME [--config F.toml]` builds it) instead of the log's own setpoints.
Alignment: trajectory time 0 is the first instant the vehicle is in OFFBOARD inside an airborne
segment (logs that record the flight mode), else the start of the first airborne segment, or
--trajectory-t0; --anchor start (default) translates the trajectory so its start is the logged
position at that instant, --anchor origin keeps it where fly flies it. Only ticks from
trajectory time 0 on are solved. summary.json: "reference" = "trajectory:NAME" (or
"log_setpoints"), "alignment" = {t0_s, t0_rule, anchor, offset_ned_m}.

exit codes: 0 replayed, 2 bad option or config, 5 the log cannot be read or lacks what the mode
needs."""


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
    p.add_argument("--trajectory", default=None, metavar="NAME",
                   help="shadow: track this trajectory (helix, circle, figure8, hover, ...; as"
                        " `fly --trajectory`) instead of the log's setpoints")  # fmt: skip
    p.add_argument("--config", type=Path, default=None, metavar="FILE.toml",
                   help="shadow --trajectory: a TOML [fly] table (trajectory_params,"
                        " takeoff_alt_m), as `fly --config`")  # fmt: skip
    p.add_argument("--trajectory-t0", type=float, default=None, metavar="S",
                   help="shadow --trajectory: vehicle time [s] of trajectory time 0"
                        " (default: aligned, see above)")  # fmt: skip
    p.add_argument("--anchor", choices=("start", "origin"), default="start",
                   help="shadow --trajectory: translate its start to the logged position"
                        " (start) or keep it as fly flies it (origin)")  # fmt: skip
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the replay and print the summary's headline figures; return 0."""
    from pmpc_offboard.replay.run import ERROR_KEYS, run_replay, trajectory_spec

    traj = None
    if args.trajectory is not None:
        traj = trajectory_spec(args.trajectory, args.config, args.trajectory_t0, args.anchor)
    elif args.config is not None or args.trajectory_t0 is not None:
        from pmpc_offboard.errors import InputError

        raise InputError("--config and --trajectory-t0 need --trajectory")
    summary = run_replay(
        args.log, args.mode, args.out, rate_hz=args.rate, include_ground=args.include_ground,
        model_path=args.model, trajectory=traj,
    )  # fmt: skip
    keys = (*ERROR_KEYS, "segments", "frames_skipped", "reference")
    head = {k: summary.get(k) for k in keys if k in summary}
    print(json.dumps(head, indent=2))
    print(f"wrote {Path(args.out) / 'summary.json'}")
    return 0
