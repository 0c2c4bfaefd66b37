"""Replay fit mode: Alg. 3's pool + learner over real PX4 flights, against the nominal model."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from pmpc_offboard.checkpoint import load_checkpoint
from pmpc_offboard.errors import ConfigError, LogFormatError
from pmpc_offboard.replay import read_log
from pmpc_offboard.replay.fit import (
    FitConfig,
    calibrated_params,
    replay_fit,
    save_checkpoint,
)
from tests.replay.conftest import BROWNOUT_ULG, DRONEKIT_TLOG, MOTOR_FAILURE_ULG, SAMPLE_ULG

SUMMARY_KEYS = (
    "learned_onestep_error",
    "nominal_onestep_error",
    "learned_nstep_error",
    "nominal_nstep_error",
    "segments",
    "frames_skipped",
)


def _check_learned_beats_nominal(path: Path, cfg: FitConfig, margin: float) -> None:
    s = read_log(path)
    r = replay_fit(s, cfg)
    sm = r.summary
    for key in SUMMARY_KEYS:
        assert key in sm
    assert sm["horizon"] == 20 and sm["n_eval_nstep"] > 70
    # THEN the learned model's 20-step position error is clearly below the nominal's
    assert sm["learned_nstep_error"] < margin * sm["nominal_nstep_error"], sm
    # its one-step error is about the nominal's: both are ~1 mm at 50 Hz, the level of the
    # 10 Hz position estimate's interpolation (brownout: learned 1.16 mm, nominal 1.06 mm)
    assert sm["learned_onestep_error"] < 1.2 * sm["nominal_onestep_error"], sm
    # per-segment figures add up to the evaluated ticks
    assert sum(x.n_eval_nstep for x in r.segments) == sm["n_eval_nstep"]
    assert sm["segments"] == len(s.segment_list)


@pytest.mark.parametrize(
    ("path", "margin"),
    [(MOTOR_FAILURE_ULG, 0.85), (SAMPLE_ULG, 0.6)],
    ids=["old-px4", "sitl"],
)
def test_fit_learns_a_better_model_than_the_nominal(path: Path, margin: float) -> None:
    # measured (learned / nominal, m): 0.097 / 0.128 and 0.063 / 0.146
    _check_learned_beats_nominal(path, FitConfig(), margin)


@pytest.mark.slow
def test_fit_learns_a_better_model_on_the_real_hover_flight() -> None:
    # 69 s airborne (~6 s to replay on a loaded 2-core machine); measured 0.036 / 0.046 m
    _check_learned_beats_nominal(BROWNOUT_ULG, FitConfig(), 0.85)


def test_nominal_is_calibrated_to_the_logs_hover_thrust() -> None:
    s = read_log(MOTOR_FAILURE_ULG)
    from pmpc_offboard.algorithm.quadrotor import QuadrotorParams

    p = calibrated_params(s, QuadrotorParams())
    inside = s.segment_id >= 0
    assert p.hover_thrust_norm == pytest.approx(float(np.nanmedian(s.u[inside, 0])), abs=0.01)


def test_errors_are_prequential_no_peeking(tmp_path: Path) -> None:
    # GIVEN a fit; WHEN the log after some tick is replaced by garbage-free but different data,
    # THEN the errors evaluated before that tick do not change (the model never saw the future)
    s = read_log(SAMPLE_ULG)
    cfg = FitConfig()
    r1 = replay_fit(s, cfg)
    seg = s.segment_list[-1]
    cut = seg.start + seg.n // 2
    state2 = s.state.copy()
    state2[cut + 25 :, 0] += np.linspace(0.0, 1.0, state2.shape[0] - cut - 25)
    s2 = replace(s, state=state2)
    r2 = replay_fit(s2, cfg)
    e1, e2 = r1.error_series, r2.error_series
    before = e1[:, 0] < s.t_s[cut] - 0.5  # N-step windows end before the change
    assert before.sum() > 50
    assert np.allclose(e1[before, 1:], e2[before, 1:], equal_nan=True)


def test_checkpoint_round_trip(tmp_path: Path) -> None:
    s = read_log(SAMPLE_ULG)
    cfg = FitConfig()
    r = replay_fit(s, cfg)
    ckpt = save_checkpoint(tmp_path / "model.npz", r, cfg, s.dt_s)
    learner, snap = load_checkpoint(ckpt)
    assert len(snap) == len(r.final_pool)
    x, u = r.final_pool.s[:50], r.final_pool.u[:50]
    assert np.allclose(learner.model().predict(x, u), r.learner.model().predict(x, u), atol=1e-9)
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(LogFormatError, match="not a pmpc-offboard model checkpoint"):
        load_checkpoint(bad)


def test_fit_on_a_log_without_input_names_the_problem() -> None:
    s = read_log(DRONEKIT_TLOG)
    with pytest.raises(LogFormatError, match=r"'fit' is not possible.*ATTITUDE_TARGET"):
        replay_fit(s)


def test_fit_config_is_validated() -> None:
    with pytest.raises(ConfigError, match="pool_capacity"):
        FitConfig(pool_capacity=0)
    with pytest.raises(ConfigError, match="interface"):
        FitConfig(interface="torque")
