"""Item 1: the interleaved step-time benchmark runs every solver on the same flight."""

from __future__ import annotations

import itertools

import pytest

from pmpc_offboard.bench.mpc_timing import (
    PRODUCT,
    StepTimeConfig,
    available_solvers,
    markdown,
    percentiles,
    run_step_time_benchmark,
)
from pmpc_offboard.errors import ConfigError


def test_percentiles_in_ms() -> None:
    p = percentiles([0.001] * 99 + [0.1])
    assert p["p50_ms"] == pytest.approx(1.0)
    assert p["max_ms"] == pytest.approx(100.0)
    assert p["p50_ms"] <= p["p99_ms"] <= p["max_ms"]


def test_config_rejects_bad_values() -> None:
    with pytest.raises(ConfigError, match="solvers"):
        StepTimeConfig(solvers=("osqp",))
    with pytest.raises(ConfigError, match="solvers"):
        StepTimeConfig(solvers=("clarabel", "gurobi"))
    with pytest.raises(ConfigError, match="horizons"):
        StepTimeConfig(horizons=(0,))
    with pytest.raises(ConfigError, match="duration_s"):
        StepTimeConfig(duration_s=-1.0)


def test_short_flight_times_every_solver_on_the_same_ticks() -> None:
    # GIVEN a fake clock that advances 1 ms per reading (deterministic timings)
    ticks = itertools.count()

    def clock() -> float:
        return next(ticks) * 1e-3

    # (HiGHS's QP solver, through qpsolvers, fails some of these QPs without a status: the
    # bench reports its solved fraction; this test checks the solvers that solve them all)
    solvers = tuple(s for s in available_solvers() if s != "highs")
    cfg = StepTimeConfig(horizons=(5,), duration_s=0.2, solvers=solvers)
    # WHEN the benchmark flies 10 ticks
    r = run_step_time_benchmark(cfg, clock=clock)
    per = r["horizons"]["5"]
    # THEN every solver was timed on every tick, solved it, and the product's ratio is 1
    for name in solvers:
        assert per[name]["steps"] == 10
        assert per[name]["solved_fraction"] == 1.0
        assert per[name]["p50_ms"] > 0.0
    assert per[PRODUCT]["ratio_p50"] == 1.0
    for name in solvers[1:]:
        # shadows solve the same problem: their first inputs agree with the product's
        assert per[name]["u0_diff_to_product_p50"] < 0.05
    # N = 20 was not flown: no target is judged
    assert r["targets"] == {"note": "N = 20 not measured"}
    table = markdown(r)
    assert table.count("\n") == 2 + len(solvers)


@pytest.mark.parametrize(("ms_per_reading", "ok"), [(0.1, True), (11.0, False)])
def test_the_p99_target_is_judged_on_the_product_at_n20(ms_per_reading: float, ok: bool) -> None:
    # GIVEN a fake clock advancing ``ms_per_reading`` per reading: a timed solve lasts a whole
    # number of readings, well under 10 ms at 0.1 ms each, over 10 ms at 11 ms each
    ticks = itertools.count()
    cfg = StepTimeConfig(horizons=(20,), duration_s=0.1, solvers=(PRODUCT,))
    r = run_step_time_benchmark(cfg, clock=lambda: next(ticks) * ms_per_reading * 1e-3)
    # THEN the target reports the product's p99 at N = 20 and judges it against 10 ms
    prod = r["horizons"]["20"][PRODUCT]
    readings = prod["p99_ms"] / ms_per_reading
    assert prod["steps"] == 5 and readings >= 1.0 and readings == pytest.approx(round(readings))
    target = r["targets"]["product_p99_le_10ms"]
    assert target == {"measured_ms": prod["p99_ms"], "target_ms": 10.0, "ok": ok}
    # AND without the NMPC flown there is no speed-up target to judge
    assert set(r["targets"]) == {"product_p99_le_10ms", "millisecond_step_n20"}
    ms = r["targets"]["millisecond_step_n20"][PRODUCT]
    assert "nmpc_over_this_p50" not in ms
    assert ms["p99_le_2ms"] is (prod["p99_ms"] <= 2.0)
