"""A passing warm start keeps flying through the passing online fits after it."""

from __future__ import annotations

import dataclasses

import numpy as np

from pmpc_offboard.algorithm.experience_pool import PoolSnapshot
from pmpc_offboard.algorithm.layout import NU, NX
from pmpc_offboard.algorithm.model_handover import ModelSource
from pmpc_offboard.algorithm.parallel_mpc import ParallelMPC
from pmpc_offboard.algorithm.pmpc_config import PMPCConfig
from pmpc_offboard.algorithm.quadrotor import QuadrotorParams, nominal_model
from pmpc_offboard.algorithm.references import Hover
from tests.algorithm.test_parallel_mpc import FAST_MPC, OracleLearner


def test_a_passing_warm_start_keeps_flying_through_the_passing_online_fits_after_it() -> None:
    # GIVEN a learner that learns the vehicle exactly (30 % heavier than the nominal model),
    # the product's hysteresis (three passing fits in a row), and an earlier flight's data
    truth = QuadrotorParams()
    plant = nominal_model("attitude", dataclasses.replace(truth, mass_kg=truth.mass_kg * 1.3))
    cfg = PMPCConfig(mpc=FAST_MPC, pool_capacity=200, train_every_ticks=10,
                     min_train_samples=40)
    assert cfg.gate.passes_to_fly == 3
    pmpc = ParallelMPC(cfg, nominal_model("attitude"), OracleLearner(plant),
                       Hover(pos_ned_m=(0.0, 0.0, -1.0)))
    rng = np.random.default_rng(0)
    s = np.zeros((300, NX))
    s[:, 2] = -1.0
    s[:, :6] += rng.normal(0.0, 0.05, (300, 6))
    u = np.tile(plant.trim_input(s[0]), (300, 1)) + rng.normal(0.0, 0.03, (300, NU))
    snap = PoolSnapshot(s, u, np.asarray(plant.predict(s, u)))
    # WHEN the controller is warm-started on it and flies through the online fits after it
    gate = pmpc.warm_start(snap)
    assert gate is not None and gate.use_learned
    x = np.zeros(NX)
    x[2] = -1.0
    sources = []
    for k in range(60):
        st = pmpc.step(x, 0.02 * k)
        sources.append(st.model_source)
        x = plant.predict(x[None], st.u[None])[0]
    # THEN every online fit passed, and the learned model flew on every tick
    assert pmpc.fits >= 6 and pmpc.last_gate is not None and pmpc.last_gate.use_learned
    assert sources == [ModelSource.LEARNED] * 60
