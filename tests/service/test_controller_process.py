"""The parallel MPC in a child process (``service/controller_process.py``)."""

from __future__ import annotations

import functools
import math
import os
import signal

import numpy as np
import pytest

from pmpc_offboard.algorithm.layout import NX
from pmpc_offboard.checkpoint import load_checkpoint
from pmpc_offboard.errors import InputError
from pmpc_offboard.service.controller_process import ControllerProcess, ControllerProcessError
from pmpc_offboard.service.controller_setup import (
    build_controller,
    build_reference,
)
from pmpc_offboard.service.flight_config import FlightConfig
from pmpc_offboard.service.plan import FlightPlan


def _plan(cfg: FlightConfig) -> FlightPlan:
    plan = FlightPlan(build_reference(cfg), cfg.safety)
    plan.hold([0.0, 0.0, -1.0], 0.0)
    return plan


def _states(n: int) -> list[np.ndarray]:
    rng = np.random.default_rng(7)
    out = []
    for _ in range(n):
        x = np.zeros(NX)
        x[2] = -1.0
        out.append(x + rng.normal(0.0, 0.01, NX))
    return out


@pytest.mark.timeout(60)
def test_the_child_steps_exactly_like_the_controller_in_process(tmp_path):
    # GIVEN the same controller (no training: deterministic) in process and in a child
    cfg = FlightConfig(pmpc={"train_every_ticks": 0})
    plan_here, plan_child = _plan(cfg), _plan(cfg)
    here, _ = build_controller(cfg, plan_here, None, is_simulator=True)
    here.defer_preparation = True  # as the daemon's thread path runs it (the child does too)
    child = ControllerProcess(
        functools.partial(build_controller, cfg, plan_child, None, is_simulator=True), plan_child)
    try:
        u = None
        for k, x in enumerate(_states(30)):
            if k == 15:  # the supervisor moves on: both plans switch to tracking
                plan_here.track(k * 0.02)
                plan_child.track(k * 0.02)
            a = here.step(x, k * 0.02, u, input_delay_s=0.006, applied_delay_s=0.007)
            b = child.step(x, k * 0.02, u, input_delay_s=0.006, applied_delay_s=0.007)
            # THEN every setpoint is bit for bit the same (the plan's segment travelled along)
            np.testing.assert_array_equal(a.u, b.u)
            assert a.status == b.status and a.pool_size == b.pool_size
            # (beyond RTI_TOLERANCE of the prediction, the first stage is refreshed: still prepared)
            assert a.mpc.prepared == b.mpc.prepared == (k > 0)
            np.testing.assert_array_equal(a.onestep_pred_error_m, b.onestep_pred_error_m)
            here.prepare_next()  # (the child prepares after its reply)
            u = a.u
        # (with a delay the transitions are stored one tick late: 30 ticks, 28 transitions)
        assert child.counters()["pool_size"] == len(here.pool) == 28
        assert child.model_in_use[0] == here.model_in_use[0]
    finally:
        here.close()
        # AND closing writes the live pool as a checkpoint from the child
        name = child.close(tmp_path / "model.ckpt")
    assert name is not None and (tmp_path / name).exists()
    _, snap = load_checkpoint(tmp_path / name)
    assert len(snap) == 28  # the child's checkpoint holds the whole live pool
    assert child.close() is None  # a second close is a no-op


@pytest.mark.timeout(60)
def test_bad_input_is_raised_in_the_caller_and_a_dead_child_is_fatal():
    cfg = FlightConfig(pmpc={"train_every_ticks": 0})
    plan = _plan(cfg)
    child = ControllerProcess(
        functools.partial(build_controller, cfg, plan, None, is_simulator=True), plan)
    try:
        with pytest.raises(InputError, match="state12"):
            child.step(np.full(NX, math.nan), 0.0)
        child.step(_states(1)[0], 0.0)  # still serving after the error
        # WHEN the child dies
        os.kill(child.pid, signal.SIGKILL)
        with pytest.raises(ControllerProcessError) as info:
            child.step(_states(1)[0], 0.02)
        # THEN the error is one the control loop does not hover through
        assert getattr(info.value, "fatal", False)
    finally:
        child.close()


def test_a_controller_that_cannot_be_built_fails_the_start_with_its_reason(tmp_path):
    bad = tmp_path / "model.ckpt"
    bad.write_bytes(b"not a checkpoint")
    cfg = FlightConfig(model_path=str(bad))
    plan = _plan(cfg)
    with pytest.raises(ControllerProcessError, match="failed to start"):
        ControllerProcess(
            functools.partial(build_controller, cfg, plan, None, is_simulator=True), plan)
