"""Simulator speed benchmark: wall and CPU time to simulate a flight in process, against 10x.

The timing itself is ``sim_bridge.demo.run_benchmark`` (physics at 1 kHz + the autopilot, a
clean run and an instrumented one); this module repeats it, keeps the best run and judges it
against the target: at least 10x faster than real time (60 s of flight in under 6 s).
``tools/bench_sim.py`` is the command line over :func:`sim_speed`.
"""

from __future__ import annotations

import os
from collections.abc import Callable

from sim_bridge.demo import BenchReport, run_benchmark

#: Simulated seconds per wall second the simulator must reach.
REALTIME_TARGET = 10.0


def sim_speed(
    duration_s: float = 60.0,
    scenario: str = "nominal",
    repeat: int = 1,
    emit: Callable[[str], None] = lambda line: None,
) -> BenchReport:
    """Run the simulator benchmark ``repeat`` times; emit the best run's report; return it."""
    reports = [run_benchmark(duration_s, scenario) for _ in range(max(1, repeat))]
    best = min(reports, key=lambda r: r.wall_s)
    target = best.sim_s / REALTIME_TARGET
    emit(f"scenario {best.scenario!r}: {best.sim_s:.0f} s simulated, {best.steps} steps at 1 kHz")
    emit(f"  wall {best.wall_s:.2f} s ({best.realtime_factor:.1f}x real time, "
         f"{best.step_us:.0f} us/step); CPU {best.cpu_s:.2f} s "
         f"({best.realtime_factor_cpu:.1f}x)")
    emit(f"  per step (CPU): autopilot {best.autopilot_us:.1f} us, plant {best.plant_us:.1f} us")
    verdict = "met" if best.wall_s <= target else "NOT met"
    emit(f"  target <= {target:.1f} s wall (10x real time): {verdict}; "
         f"CPU-time target: {'met' if best.cpu_s <= target else 'NOT met'}")
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    emit(f"  (1-min load average {load:.2f} on {os.cpu_count()} CPUs: wall time includes "
         f"waiting for other processes; CPU time does not)")
    return best
