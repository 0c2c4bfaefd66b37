"""Item 3: learning benchmark helpers and a tiny end-to-end run."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from pmpc_offboard.algorithm.quadrotor import QuadrotorParams, nominal_model
from pmpc_offboard.bench.learning import (
    LearningBenchConfig,
    default_variants,
    markdown,
    rollout_position_rms_m,
    run_learning_benchmark,
)
from pmpc_offboard.errors import ConfigError


def _record(model, steps: int = 60):  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(1)
    x = np.zeros(12)
    x[2] = -1.0
    xs, us = [x], []
    for _ in range(steps):
        u = model.trim_input(x) + np.r_[rng.normal(0, 0.02), rng.normal(0, 0.05, 2), 0.0]
        x = model.predict(x, u)
        xs.append(x)
        us.append(u)
    return np.asarray(xs), np.asarray(us)


def test_rollout_error_is_zero_for_the_true_model_and_grows_for_a_wrong_one() -> None:
    true = nominal_model("attitude")
    xs, us = _record(true)
    assert rollout_position_rms_m(true, xs, us, 10) == pytest.approx(0.0, abs=1e-12)
    heavy = nominal_model("attitude", QuadrotorParams(mass_kg=QuadrotorParams().mass_kg * 1.3))
    e10 = rollout_position_rms_m(heavy, xs, us, 10)
    e20 = rollout_position_rms_m(heavy, xs, us, 20)
    assert 0.0 < e10 < e20  # a constant force error grows with the horizon


def test_config_validation() -> None:
    with pytest.raises(ConfigError, match="change_t_s"):
        LearningBenchConfig(duration_s=8.0, change_t_s=10.0)
    with pytest.raises(ConfigError, match="variants"):
        LearningBenchConfig(variants={})
    with pytest.raises(ConfigError, match="threshold_m"):
        LearningBenchConfig(threshold_m=-1.0)


def test_tiny_run_reports_every_variant() -> None:
    v = default_variants()
    # GIVEN a mass change at 1.5 s and a 3.5 s flight
    scenario = {"name": "t", "events": [{"type": "mass", "t_s": 1.5, "factor": 1.3}]}
    cfg = LearningBenchConfig(variants={"lstsq_delta": v["lstsq_delta"]}, scenario=scenario,
                              duration_s=3.5, change_t_s=1.5, holdout_s=0.5, update_every=20,
                              horizon=5, flight_horizon=5, threshold_m=10.0)
    # (a fake clock: every timed fit lasts the 2 ms between two readings)
    readings = itertools.count()
    r = run_learning_benchmark(cfg, clock=lambda: next(readings) * 2e-3)
    res = r["variants"]["lstsq_delta"]
    assert res["updates"] >= 1
    assert res["fit_ms_p50"] == pytest.approx(2.0)
    # a 10 m threshold is reached at the first update
    assert res["samples_to_threshold"] == 20
    assert r["oracle_model_error_m"] < r["nominal_model_error_m"]
    assert "lstsq_delta" in markdown(r)
