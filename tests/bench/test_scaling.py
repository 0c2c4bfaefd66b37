"""Item 5: scaling sweeps on tiny sizes."""

from __future__ import annotations

import numpy as np
import pytest

from pmpc_offboard.algorithm.quadrotor import nominal_model
from pmpc_offboard.bench.scaling import (
    ScalingConfig,
    excitation_data,
    markdown,
    run_scaling_benchmark,
)
from pmpc_offboard.errors import ConfigError


def test_excitation_data_is_the_model_one_step() -> None:
    model = nominal_model("attitude")
    snap = excitation_data(model, 50, np.random.default_rng(0))
    assert len(snap) == 50
    np.testing.assert_allclose(snap.s_next, model.predict(snap.s, snap.u))
    assert np.all(snap.u[:, 0] >= 0.0) and np.all(snap.u[:, 0] <= 1.0)


def test_config_validation() -> None:
    with pytest.raises(ConfigError, match="horizons"):
        ScalingConfig(horizons=())
    with pytest.raises(ConfigError, match="repeats"):
        ScalingConfig(repeats=0)


def test_tiny_sweep_and_budget_breaks() -> None:
    # GIVEN a fake clock: every reading is 7 ms later, so each timed call is ≥ 7 ms
    t = [0.0]

    def clock() -> float:
        t[0] += 7e-3
        return t[0]

    cfg = ScalingConfig(horizons=(3, 6), mpc_steps=3, pool_sizes=(60, 120), widths=(8,),
                        methods=("lstsq",), repeats=1, width_pool_size=60, width_horizon=3)
    r = run_scaling_benchmark(cfg, clock=clock)
    assert set(r["mpc_step_vs_horizon"]) == {"3", "6"}
    assert set(r["fit_ms_vs_pool_size"]["lstsq"]) == {"60", "120"}
    # one fit is timed by two clock readings: 7 ms
    assert r["fit_ms_vs_pool_size"]["lstsq"]["60"] == pytest.approx(7.0)
    # 7 ms fits both update budgets (500 / 250 ms): no break in the sweep
    assert r["breaks"]["100Hz"]["fit_pool_breaks_at"]["lstsq"] is None
    assert "Where the budgets break" in markdown(r)
