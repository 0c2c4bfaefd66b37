"""Per-cell overhead of the campaign engines: the same cells on the local pool and on Ray.

For every cell: latency = from the driver's submit to the driver's receipt of the record, and
the cell's own wall time measured inside the worker; overhead = latency - cell wall. Also the
engine's start (process pool / ray.init) and whether both engines gave the same seeded results.

    python tools/bench_campaign.py --cells 6 --duration 20 --workers 2 \
        > docs/results/campaign/engine_overhead.txt
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

from pmpc_offboard.campaign.cells import TIMING_KEYS, CellTask
from pmpc_offboard.campaign.engines import LocalEngine, RayEngine
from pmpc_offboard.campaign.runner import run_campaign
from pmpc_offboard.campaign.spec import Cell, Plan, plan_from_dict


class Timed:
    """An engine wrapper timing its start and each cell from submit to receipt."""

    def __init__(self, engine: Any) -> None:
        self.engine = engine
        self.name = engine.name
        self.start_s = 0.0
        self.submitted: dict[str, float] = {}
        self.received: dict[str, float] = {}

    @property
    def workers(self) -> int:
        return int(self.engine.workers)

    def start(self) -> None:
        t0 = time.perf_counter()
        self.engine.start()
        self.start_s = time.perf_counter() - t0

    def submit(self, task: CellTask) -> None:
        self.submitted[task.id] = time.perf_counter()
        self.engine.submit(task)

    def results(self, timeout_s: float) -> list[dict[str, Any]]:
        out = self.engine.results(timeout_s)
        now = time.perf_counter()
        for rec in out:
            self.received[rec["id"]] = now
        return out

    def abandon(self, task_id: str) -> None:
        self.engine.abandon(task_id)

    def stop(self, kill: bool) -> None:
        self.engine.stop(kill)


class Quiet:
    def begin(self, plan: Plan, finished: dict[str, dict[str, Any]], todo: int,
              workers: int) -> None:
        pass

    def started(self, cell: Cell) -> None:
        pass

    def finished(self, cell: Cell, record: dict[str, Any]) -> None:
        pass

    def tick(self) -> None:
        pass


def run(engine: Any, plan: Plan) -> tuple[Timed, dict[str, dict[str, Any]], float]:
    timed = Timed(engine)
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        out = run_campaign(plan, Path(d), timed, observer=Quiet())
        total = time.perf_counter() - t0
        assert out.ok == len(plan.cells), out
        recs = {p.stem: json.loads(p.read_text()) for p in (Path(d) / "cells").glob("*.json")}
    return timed, recs, total


def report(name: str, timed: Timed, recs: dict[str, dict[str, Any]], total: float,
           workers: int) -> dict[str, float]:
    order = sorted(timed.submitted, key=timed.submitted.get)  # type: ignore[arg-type]
    walls = [recs[i]["wall_s"] for i in order]
    lat = [timed.received[i] - timed.submitted[i] for i in order]
    over = [a - w for a, w in zip(lat, walls, strict=True)]
    warm = over[workers:]  # the first wave also starts each worker (imports): once per campaign
    startup = statistics.fmean(over[:workers])
    frac = sum(over) / sum(walls)
    warm_frac = sum(warm) / sum(walls[workers:]) if warm else float("nan")
    print(f"{name}: campaign {total:.1f} s for {len(order)} cells on {workers} workers; cell "
          f"wall median {statistics.median(walls):.2f} s")
    print(f"  per cell, after the first wave: overhead (latency - cell wall) median "
          f"{statistics.median(warm):.3f} s, max {max(warm):.3f} s = {100 * warm_frac:.2f} % "
          "of the cell time")
    print(f"  once per campaign: engine start {timed.start_s:.2f} s, then each worker's start "
          f"(imports) {startup:.2f} s, paid by the first wave of cells; over these "
          f"{len(order)} cells everything together is {100 * frac:.2f} % of the cell time")
    for i, a, w in zip(order, lat, walls, strict=True):
        print(f"    {i}  cell {w:7.2f} s  latency {a:7.2f} s  overhead {a - w:6.3f} s")
    return {"frac": frac, "warm_frac": warm_frac, "total": total, "startup": startup,
            "start": timed.start_s}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cells", type=int, default=6)
    ap.add_argument("--duration", type=float, default=20.0, help="seconds per flight")
    ap.add_argument("--controller", default="pmpc")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    plan = plan_from_dict(
        {"campaign": {"controllers": [args.controller], "seeds": list(range(args.cells))},
         "experiment": {"duration_s": args.duration}}, Path("."), "engine_overhead")
    with open("/proc/loadavg") as fh:
        load0 = fh.read().split()[:3]
    print(f"# tools/bench_campaign.py --cells {args.cells} --duration {args.duration:g} "
          f"--controller {args.controller} --workers {args.workers}")
    print(f"# {platform.node()}, {os.cpu_count()} cores, python {platform.python_version()}; "
          f"load average at start {' '.join(load0)}")
    lt, lrecs, ltotal = run(LocalEngine(args.workers), plan)
    loc = report("local", lt, lrecs, ltotal, args.workers)
    import ray

    rt, rrecs, rtotal = run(RayEngine(args.workers), plan)
    ray_fig = report(f"ray {ray.__version__}", rt, rrecs, rtotal, args.workers)

    def seeded(r: dict[str, Any]) -> Any:
        return ({k: v for k, v in r["summary"].items() if k not in TIMING_KEYS}, r["config"])

    same = sorted(lrecs) == sorted(rrecs) and all(seeded(lrecs[i]) == seeded(rrecs[i])
                                                   for i in lrecs)
    with open("/proc/loadavg") as fh:
        load1 = fh.read().split()[:3]
    print(f"same seeded results on both engines: {'yes' if same else 'NO'}")
    print(f"Ray overhead per cell: {100 * ray_fig['warm_frac']:.2f} % of the cell time (local "
          f"pool {100 * loc['warm_frac']:.2f} %; target < 5 %), plus once per campaign "
          f"{ray_fig['start']:.1f} s of ray.init and {ray_fig['startup']:.1f} s per worker "
          f"(local: {loc['start']:.1f} s and {loc['startup']:.1f} s)")
    print(f"# load average at end {' '.join(load1)}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
