"""The library functions behind tools/bench_*.py: what each emits and returns.

How fast this machine is stays the benchmarks' output; here the runs are short and only the
structure and the arithmetic are checked (a fake timing where the figures matter).
"""

from __future__ import annotations

import math
import re

import pytest

from pmpc_offboard.bench.campaign_overhead import Timed, overhead_report, same_seeded_results
from pmpc_offboard.bench.replay_speed import READ_SPEEDUP_TARGET, replay_bench
from pmpc_offboard.bench.sim_speed import sim_speed
from pmpc_offboard.bench.vehicle import run_vehicle_benchmarks
from tests.replay.conftest import DRONEKIT_TLOG, MOTOR_FAILURE_ULG


def test_sim_speed_reports_the_best_of_its_repeats() -> None:
    lines: list[str] = []
    best = sim_speed(0.5, "nominal", repeat=2, emit=lines.append)
    assert (best.sim_s, best.steps) == (0.5, 500)
    assert len(lines) == 5 and lines[0] == "scenario 'nominal': 0 s simulated, 500 steps at 1 kHz"
    assert f"wall {best.wall_s:.2f} s" in lines[1]
    # the verdict is the wall time against a tenth of the simulated time
    verdict = "met" if best.wall_s <= 0.05 else "NOT met"
    assert lines[3].startswith(f"  target <= 0.1 s wall (10x real time): {verdict};")


@pytest.mark.timeout(60)
def test_vehicle_benchmarks_run_each_speed_then_lockstep() -> None:
    lines: list[str] = []
    results = run_vehicle_benchmarks(0.3, [math.inf], lockstep=True, emit=lines.append)
    assert [r.mode for r in results] == ["speed inf", "lockstep"]
    assert lines == [r.line() for r in results]
    assert results[1].lockstep_steps_per_s > 0.0 and results[0].lockstep_steps_per_s == 0.0


def test_replay_bench_tables_and_verdict() -> None:
    lines: list[str] = []
    rows, fits, ok = replay_bench([MOTOR_FAILURE_ULG, DRONEKIT_TLOG], repeats=1, fit=True,
                                  emit=lines.append)
    # the read table: a header and one row per log
    assert lines[0].split() == ["log", "fmt", "flight", "s", "air", "s", "wall", "s", "x", "real"]
    assert [r.format for r in rows] == ["ulog", "tlog"]
    assert lines[1].startswith(MOTOR_FAILURE_ULG.name) and lines[2].startswith(DRONEKIT_TLOG.name)
    assert ok == all(r.speedup >= READ_SPEEDUP_TARGET for r in rows)
    # the fit table: the ULog is fitted, the tlog (no commanded input) is a 'skipped' row
    assert lines[3].startswith("\nfit")
    assert [f.path for f in fits] == [str(MOTOR_FAILURE_ULG)]
    assert lines[4].startswith(MOTOR_FAILURE_ULG.name)
    assert re.match(rf"{re.escape(DRONEKIT_TLOG.name)}\s+skipped: ", lines[5])
    assert len(lines) == 6


class _Engine:
    name = "fake"
    workers = 2


def test_overhead_report_arithmetic() -> None:
    # GIVEN four cells on two workers: submitted at 0, 0, 1, 1 s, received at 3, 4, 4, 5 s,
    # each measured 2 s inside its worker
    timed = Timed(_Engine())
    timed.start_s = 0.5
    timed.submitted = {"a": 0.0, "b": 0.0, "c": 1.0, "d": 1.0}
    timed.received = {"a": 3.0, "b": 4.0, "c": 4.0, "d": 5.0}
    recs = {k: {"wall_s": 2.0} for k in "abcd"}
    lines: list[str] = []
    fig = overhead_report("fake", timed, recs, 5.0, 2, lines.append)
    # THEN overheads 1, 2, 1, 2 s: the first wave is the workers' start (1.5 s on average),
    # the rest 3 s over 4 s of cells; everything 6 s over 8 s
    assert fig == {"frac": 0.75, "warm_frac": 0.75, "total": 5.0, "startup": 1.5, "start": 0.5}
    assert lines[0] == ("fake: campaign 5.0 s for 4 cells on 2 workers; cell wall median 2.00 s")
    assert "median 1.500 s, max 2.000 s = 75.00 %" in lines[1]
    assert "engine start 0.50 s" in lines[2] and "(imports) 1.50 s" in lines[2]
    assert len(lines) == 3 + 4 and lines[3].split()[0] == "a"


def test_same_seeded_results_ignores_only_the_timing_figures() -> None:
    a = {"x": {"summary": {"rmse_m": 0.1, "step_time_ms": 3.0}, "config": {"seed": 0}}}
    b = {"x": {"summary": {"rmse_m": 0.1, "step_time_ms": 9.0}, "config": {"seed": 0}}}
    c = {"x": {"summary": {"rmse_m": 0.2, "step_time_ms": 3.0}, "config": {"seed": 0}}}
    assert same_seeded_results(a, b)
    assert not same_seeded_results(a, c) and not same_seeded_results(a, {})
