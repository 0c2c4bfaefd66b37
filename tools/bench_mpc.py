"""Benchmark the LTV-MPC step (linearise + QP) in closed loop on the nominal model.

Usage: python tools/bench_mpc.py [--interface attitude] [--horizon 20] [--steps 500] [--clock cpu]
       [--solver clarabel|condensed_daqp|piqp|...] [--rti]

``--rti`` prepares each step after the previous one (the real-time iteration the daemon runs):
the step times are then the feedback phase.

``--clock cpu`` times the control thread's CPU time (time.thread_time): on a shared machine wall
time mostly measures the neighbours.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

from pmpc_offboard.algorithm.mpc_config import SOLVERS, MPCConfig
from pmpc_offboard.bench.mpc_closed_loop import benchmark_closed_loop


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--interface", default="attitude", choices=["attitude", "rates", "torque"])
    ap.add_argument("--horizon", type=int, default=20)
    ap.add_argument("--steps", type=int, default=500)
    ap.add_argument("--sqp-iterations", type=int, default=1)
    ap.add_argument("--clock", default="wall", choices=["wall", "cpu"])
    ap.add_argument("--qpsolvers", action="store_true", help="fresh solve through qpsolvers")
    ap.add_argument("--solver", default=MPCConfig.solver, choices=SOLVERS, help="QP backend")
    ap.add_argument("--rti", action="store_true", help="time the RTI feedback phase")
    args = ap.parse_args()
    cfg = MPCConfig(
        interface=args.interface,
        horizon=args.horizon,
        sqp_iterations=args.sqp_iterations,
        persistent_solver=not args.qpsolvers,
        solver=args.solver,
    )
    clock = time.thread_time if args.clock == "cpu" else time.perf_counter
    report = benchmark_closed_loop(cfg, steps=args.steps, time_fn=clock,
                                   real_time_iteration=args.rti)
    print(json.dumps(dataclasses.asdict(report), indent=2))


if __name__ == "__main__":
    main()
