"""Tick latency (telemetry received -> setpoint sent) and deadline misses, real-time loopback.

    python tools/bench_loop.py --rates 50 100 --duration 40 --controller both
        [--load busy-core | --one-core]

The simulator runs as a separate real-time process (paper scenario), the learner trains in
parallel. Targets: p99 < 10 ms and misses < 0.5 % at 50 Hz on a 2-core machine.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
from pathlib import Path

from pmpc_offboard.bench.loop import run


def main() -> int:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--rates", type=float, nargs="+", default=[50.0, 100.0])
    p.add_argument("--duration", type=float, default=20.0, help="[s] tracking time per rate")
    p.add_argument("--inline", action="store_true",
                   help="run ParallelMPC.step on the event loop (no controller process)")
    p.add_argument("--controller", choices=("process", "thread", "both"), default="process",
                   help="the parallel MPC in a child process (the default in real time), in the "
                        "daemon's step thread, or both one after the other per rate")
    p.add_argument("--keep", type=Path, default=None, metavar="DIR",
                   help="keep each flight's directory (summary.json, controller.csv, flight.tlog) "
                        "under DIR, e.g. to look into a flight that lost the helix")
    p.add_argument("--load", choices=("idle", "busy-core"), default="idle",
                   help="busy-core: one busy process on another CPU for the whole run")
    p.add_argument("--one-core", action="store_true",
                   help="pin the daemon, its controller process and the simulator to one CPU")
    args = p.parse_args()
    if args.one_core and args.load != "idle":
        p.error("--one-core and --load busy-core are separate conditions: give one")
    logging.basicConfig(level=logging.WARNING)
    mode = {"process": True, "thread": False, "both": None}[args.controller]
    results = run(args.rates, args.duration, step_in_thread=not args.inline,
                  controller_process=False if args.inline else mode, keep_dir=args.keep,
                  load="one-core" if args.one_core else args.load)
    print(json.dumps({"cpus": os.cpu_count(), "load_avg": os.getloadavg(), "results": results},
                     indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
