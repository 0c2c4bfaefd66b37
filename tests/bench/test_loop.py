"""The loop benchmark: a separate real-time simulator process, the daemon flying it over UDP.

Real time on a shared machine: only the shape of the result and a sane flight are checked, never
the timing figures (those are the benchmark's output, docs/performance.md).
"""

from __future__ import annotations

import asyncio
import math

import pytest

from pmpc_offboard.bench.loop import bench_loop


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_loop_bench_flies_a_separate_simulator_and_phases_the_metrics_by_its_scenario(tmp_path):
    # GIVEN the paper scenario in its own process, its clock started with the tracking (t = 12 s)
    # WHEN the daemon tracks 15 s of the helix at 50 Hz against it, in real time
    r = asyncio.run(bench_loop(50.0, 15.0, out_dir=tmp_path, track_start_s=12.0))
    # THEN the flight completed with the figures the benchmark reports
    assert r["outcome"] == "completed"
    assert set(r["tick_latency_ms"]) == {"p50", "p99", "max"}
    assert r["ticks"] > 15 * 50 * 0.9 and r["learner_updates"] > 0
    # AND the metrics are phased by the simulator's scenario (its change falls at t = 10 s)
    rmse = r["rmse_m"]
    assert rmse["post_change"] is not None and math.isfinite(rmse["post_change"])
    # AND the vehicle tracked the helix;
    # 0.5 m is generous: the machine may be loaded and real-time steps then run over budget
    assert rmse["full"] < 0.5, r
