"""CPU use of the simulated vehicle in real time, and steps/s with --speed and in lockstep.

    python tools/bench_vehicle.py [--duration 5] [--speeds 1,10,inf] [--no-lockstep]
"""

from __future__ import annotations

import argparse
import asyncio

from sim_bridge.bench import run_bench


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=5.0, help="[s] wall time per run")
    p.add_argument("--speeds", default="1,10,inf", help="comma-separated speeds")
    p.add_argument("--no-lockstep", action="store_true")
    args = p.parse_args()
    for text in args.speeds.split(","):
        print(asyncio.run(run_bench(args.duration, speed=float(text))).line(), flush=True)
    if not args.no_lockstep:
        print(asyncio.run(run_bench(args.duration, lockstep=True)).line(), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
