"""CPU use of the simulated vehicle in real time, and steps/s with --speed and in lockstep.

    python tools/bench_vehicle.py [--duration 5] [--speeds 1,10,inf] [--no-lockstep]

Thin over ``pmpc_offboard.bench.vehicle.run_vehicle_benchmarks``.
"""

from __future__ import annotations

import argparse
import functools

from pmpc_offboard.bench.vehicle import run_vehicle_benchmarks


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=5.0, help="[s] wall time per run")
    p.add_argument("--speeds", default="1,10,inf", help="comma-separated speeds")
    p.add_argument("--no-lockstep", action="store_true")
    args = p.parse_args(argv)
    speeds = [float(text) for text in args.speeds.split(",")]
    run_vehicle_benchmarks(args.duration, speeds, lockstep=not args.no_lockstep,
                           emit=functools.partial(print, flush=True))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
