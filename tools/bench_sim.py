"""Benchmark: wall time to simulate 60 s of flight in-process (physics at 1 kHz + autopilot).

Thin wrapper over ``sim_bridge.demo.run_benchmark``. Target (issue #2, Measure): at least 10x
faster than real time, i.e. 60 s simulated in under 6 s.

    python tools/bench_sim.py [--duration 60] [--scenario nominal] [--repeat 1]
"""

from __future__ import annotations

import argparse
import os
import sys

from sim_bridge.core.scenario import SCENARIO_NAMES
from sim_bridge.demo import run_benchmark


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=60.0, help="simulated seconds")
    parser.add_argument("--scenario", choices=SCENARIO_NAMES, default="nominal")
    parser.add_argument("--repeat", type=int, default=1, help="runs (the best is reported)")
    args = parser.parse_args(argv)
    reports = [run_benchmark(args.duration, args.scenario) for _ in range(max(1, args.repeat))]
    best = min(reports, key=lambda r: r.wall_s)
    target = best.sim_s / 10.0
    print(f"scenario {best.scenario!r}: {best.sim_s:.0f} s simulated, {best.steps} steps at 1 kHz")
    print(f"  wall {best.wall_s:.2f} s ({best.realtime_factor:.1f}x real time, "
          f"{best.step_us:.0f} us/step); CPU {best.cpu_s:.2f} s "
          f"({best.realtime_factor_cpu:.1f}x)")
    print(f"  per step (CPU): autopilot {best.autopilot_us:.1f} us, plant {best.plant_us:.1f} us")
    verdict = "met" if best.wall_s <= target else "NOT met"
    print(f"  target <= {target:.1f} s wall (10x real time): {verdict}; "
          f"CPU-time target: {'met' if best.cpu_s <= target else 'NOT met'}")
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"  (1-min load average {load:.2f} on {os.cpu_count()} CPUs: wall time includes "
          f"waiting for other processes; CPU time does not)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
