"""Benchmark: wall time to simulate 60 s of flight in-process (physics at 1 kHz + autopilot).

Thin over ``pmpc_offboard.bench.sim_speed.sim_speed`` (timing by
``sim_bridge.demo.run_benchmark``). Target: at least 10x faster than real time, i.e. 60 s
simulated in under 6 s.

    python tools/bench_sim.py [--duration 60] [--scenario nominal] [--repeat 1]
"""

from __future__ import annotations

import argparse
import sys

from pmpc_offboard.bench.sim_speed import sim_speed
from sim_bridge.core.scenario import SCENARIO_NAMES


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=60.0, help="simulated seconds")
    parser.add_argument("--scenario", choices=SCENARIO_NAMES, default="nominal")
    parser.add_argument("--repeat", type=int, default=1, help="runs (the best is reported)")
    args = parser.parse_args(argv)
    sim_speed(args.duration, args.scenario, args.repeat, emit=print)
    return 0


if __name__ == "__main__":
    sys.exit(main())
