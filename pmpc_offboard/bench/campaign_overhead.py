"""Campaign engine overhead benchmark: the same cells on the local pool and on Ray, per cell.

For every cell: latency = from the driver's submit to the driver's receipt of the record, and
the cell's own wall time measured inside the worker; overhead = latency − cell wall. Also the
engine's start (process pool / ``ray.init``) and whether both engines gave the same seeded
results. ``tools/bench_campaign.py`` is the command line over :func:`engine_overhead`.
"""

from __future__ import annotations

import json
import os
import platform
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pmpc_offboard.campaign.cells import TIMING_KEYS, CellTask
from pmpc_offboard.campaign.engines import LocalEngine, RayEngine
from pmpc_offboard.campaign.runner import run_campaign
from pmpc_offboard.campaign.spec import Cell, Plan, plan_from_dict

Emit = Callable[[str], None]


class Timed:
    """An engine wrapper timing its start and each cell from submit to receipt (perf_counter s)."""

    def __init__(self, engine: Any, clock: Callable[[], float] = time.perf_counter) -> None:
        self.engine = engine
        self.name = engine.name
        self.clock = clock
        self.start_s = 0.0
        self.submitted: dict[str, float] = {}
        self.received: dict[str, float] = {}
        #: the wrapped engine's worker count
        self.workers = int(engine.workers)

    def start(self) -> None:
        """Start the engine, timing it."""
        t0 = self.clock()
        self.engine.start()
        self.start_s = self.clock() - t0

    def submit(self, task: CellTask) -> None:
        """Submit a cell, noting the time."""
        self.submitted[task.id] = self.clock()
        self.engine.submit(task)

    def results(self, timeout_s: float) -> list[dict[str, Any]]:
        """Return the engine's records, noting when each arrived."""
        out = self.engine.results(timeout_s)
        now = self.clock()
        for rec in out:
            self.received[rec["id"]] = now
        return out

    def abandon(self, task_id: str) -> None:
        """Pass on to the engine."""
        self.engine.abandon(task_id)

    def stop(self, kill: bool) -> None:
        """Pass on to the engine."""
        self.engine.stop(kill)


class _Quiet:
    """A campaign observer that shows nothing (the benchmark prints its own lines)."""

    def begin(self, plan: Plan, finished: dict[str, dict[str, Any]], todo: int,
              workers: int) -> None:
        """Ignore."""

    def started(self, cell: Cell) -> None:
        """Ignore."""

    def finished(self, cell: Cell, record: dict[str, Any]) -> None:
        """Ignore."""

    def tick(self) -> None:
        """Ignore."""


def time_campaign(engine: Any, plan: Plan) -> tuple[Timed, dict[str, dict[str, Any]], float]:
    """Run ``plan`` on ``engine`` in a temporary directory; return (timings, records, total s).

    Raises ``RuntimeError`` if a cell did not succeed (the overhead of failed cells means
    nothing).
    """
    timed = Timed(engine)
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        out = run_campaign(plan, Path(d), timed, observer=_Quiet())
        total = time.perf_counter() - t0
        if out.ok != len(plan.cells):
            raise RuntimeError(f"{engine.name}: {out.ok} of {len(plan.cells)} cells ok ({out})")
        recs = {p.stem: json.loads(p.read_text()) for p in (Path(d) / "cells").glob("*.json")}
    return timed, recs, total


def overhead_report(name: str, timed: Timed, recs: dict[str, dict[str, Any]], total: float,
                    workers: int, emit: Emit) -> dict[str, float]:
    """Emit one engine's overhead lines; return its figures (fractions of the cells' wall time).

    The first ``workers`` cells also pay each worker's start (imports): that share is reported
    once per campaign (``startup``, s); ``warm_frac`` is the overhead of the cells after it.
    """
    order = sorted(timed.submitted, key=timed.submitted.__getitem__)
    walls = [recs[i]["wall_s"] for i in order]
    lat = [timed.received[i] - timed.submitted[i] for i in order]
    over = [a - w for a, w in zip(lat, walls, strict=True)]
    warm = over[workers:]  # the first wave also starts each worker (imports): once per campaign
    startup = statistics.fmean(over[:workers])
    frac = sum(over) / sum(walls)
    warm_frac = sum(warm) / sum(walls[workers:]) if warm else float("nan")
    emit(f"{name}: campaign {total:.1f} s for {len(order)} cells on {workers} workers; cell "
         f"wall median {statistics.median(walls):.2f} s")
    emit(f"  per cell, after the first wave: overhead (latency - cell wall) median "
         f"{statistics.median(warm):.3f} s, max {max(warm):.3f} s = {100 * warm_frac:.2f} % "
         "of the cell time")
    emit(f"  once per campaign: engine start {timed.start_s:.2f} s, then each worker's start "
         f"(imports) {startup:.2f} s, paid by the first wave of cells; over these "
         f"{len(order)} cells everything together is {100 * frac:.2f} % of the cell time")
    for i, a, w in zip(order, lat, walls, strict=True):
        emit(f"    {i}  cell {w:7.2f} s  latency {a:7.2f} s  overhead {a - w:6.3f} s")
    return {"frac": frac, "warm_frac": warm_frac, "total": total, "startup": startup,
            "start": timed.start_s}


def same_seeded_results(a: dict[str, dict[str, Any]], b: dict[str, dict[str, Any]]) -> bool:
    """Return True if two runs' cell records agree on everything but their wall-clock figures."""

    def seeded(r: dict[str, Any]) -> Any:
        return ({k: v for k, v in r["summary"].items() if k not in TIMING_KEYS}, r["config"])

    return sorted(a) == sorted(b) and all(seeded(a[i]) == seeded(b[i]) for i in a)


def _load_average() -> list[str]:
    with open("/proc/loadavg") as fh:
        return fh.read().split()[:3]


def engine_overhead(cells: int, duration_s: float, controller: str, workers: int,
                    emit: Emit) -> bool:
    """Run ``cells`` seeds of ``controller`` on both engines; emit the report; True if equal.

    The header lines start with ``#`` (the command and the machine); the result is the same
    seeded records on both engines (the exit status of the tool).
    """
    plan = plan_from_dict(
        {"campaign": {"controllers": [controller], "seeds": list(range(cells))},
         "experiment": {"duration_s": duration_s}}, Path("."), "engine_overhead")
    load0 = _load_average()
    emit(f"# tools/bench_campaign.py --cells {cells} --duration {duration_s:g} "
         f"--controller {controller} --workers {workers}")
    emit(f"# {platform.node()}, {os.cpu_count()} cores, python {platform.python_version()}; "
         f"load average at start {' '.join(load0)}")
    lt, lrecs, ltotal = time_campaign(LocalEngine(workers), plan)
    loc = overhead_report("local", lt, lrecs, ltotal, workers, emit)
    import ray

    rt, rrecs, rtotal = time_campaign(RayEngine(workers), plan)
    ray_fig = overhead_report(f"ray {ray.__version__}", rt, rrecs, rtotal, workers, emit)
    same = same_seeded_results(lrecs, rrecs)
    load1 = _load_average()
    emit(f"same seeded results on both engines: {'yes' if same else 'NO'}")
    emit(f"Ray overhead per cell: {100 * ray_fig['warm_frac']:.2f} % of the cell time (local "
         f"pool {100 * loc['warm_frac']:.2f} %; target < 5 %), plus once per campaign "
         f"{ray_fig['start']:.1f} s of ray.init and {ray_fig['startup']:.1f} s per worker "
         f"(local: {loc['start']:.1f} s and {loc['startup']:.1f} s)")
    emit(f"# load average at end {' '.join(load1)}")
    return same
