"""``PMPCConfig.ablate``: each name switches off exactly its layer of the parallel MPC."""

import dataclasses

import numpy as np
import pytest

from pmpc_offboard.algorithm.gate import GateConfig
from pmpc_offboard.algorithm.layout import NX
from pmpc_offboard.algorithm.model_handover import ModelSource
from pmpc_offboard.algorithm.mpc_config import MPCConfig
from pmpc_offboard.algorithm.parallel_mpc import ParallelMPC
from pmpc_offboard.algorithm.pmpc_config import ABLATIONS, PMPCConfig
from pmpc_offboard.algorithm.quadrotor import QuadrotorParams, nominal_model
from pmpc_offboard.algorithm.references import Hover
from pmpc_offboard.config import dataclass_from_dict
from pmpc_offboard.errors import ConfigError
from tests.algorithm.test_parallel_mpc import OracleLearner, _fly, _fly_with_push, _heavy_plant

#: hand-over after one passing fit (the product waits for three: ``GateConfig.passes_to_fly``)
FAST = PMPCConfig(mpc=MPCConfig(horizon=8), pool_capacity=300, train_every_ticks=10,
                  min_train_samples=40, gate=GateConfig(passes_to_fly=1))


def _wrong_model():
    truth = QuadrotorParams()
    return nominal_model("attitude",
                         dataclasses.replace(truth, thrust_max_n=1.4 * truth.thrust_max_n))


def test_names_are_validated_and_read_from_toml() -> None:
    assert PMPCConfig().ablate == frozenset()
    assert PMPCConfig(ablate=("gate", "watchdog")).ablate == frozenset({"gate", "watchdog"})
    with pytest.raises(ConfigError, match=r"unknown layer.*gatee.*known: gate"):
        PMPCConfig(ablate=frozenset({"gatee"}))
    with pytest.raises(ConfigError, match="ablate must be a set"):
        PMPCConfig(ablate="gate")  # type: ignore[arg-type]
    cfg = dataclass_from_dict(PMPCConfig, {"ablate": ["trust_region", "transient_filter"]})
    assert cfg.ablate == frozenset({"trust_region", "transient_filter"})
    assert set(ABLATIONS) == {"gate", "transient_filter", "trust_region", "watchdog",
                              "delay_compensation", "prior_band"}


def test_without_the_gate_a_worse_learned_model_is_flown() -> None:
    # GIVEN a learner whose model is 40 % off in thrust (the gate refuses it: test_parallel_mpc)
    def fly(ablate):
        cfg = dataclasses.replace(FAST, ablate=frozenset(ablate))
        pm = ParallelMPC(cfg, nominal_model("attitude"), OracleLearner(_wrong_model()), Hover())
        return pm, [s.model_source for s in _fly(pm, nominal_model("attitude"), 80)]

    _, gated = fly(())
    assert ModelSource.LEARNED not in gated
    # THEN with the gate ablated (the watchdog and trust region too, which would stop it
    # otherwise) it flies from the first fit (tick 50: 49 transitions >= 40, none held out)
    pm, open_ = fly(("gate", "watchdog", "trust_region"))
    assert open_[:50] == [ModelSource.NOMINAL] * 50
    assert open_[50:] == [ModelSource.LEARNED] * 30
    # AND with only the gate ablated the watchdog still revokes it in flight
    pm, only_gate = fly(("gate",))
    assert pm.counters()["revocations"] >= 1 and ModelSource.LEARNED in only_gate[50:]


def test_without_the_transient_filter_a_push_enters_the_pool() -> None:
    cfg = dataclasses.replace(FAST, train_every_ticks=0, min_train_samples=30)
    assert _fly_with_push(cfg, range(100, 115)).counters()["transients_dropped"] > 0
    off = _fly_with_push(dataclasses.replace(cfg, ablate=frozenset({"transient_filter"})),
                         range(100, 115))
    assert off.counters()["transients_dropped"] == 0 and len(off.pool) == 199


def test_without_the_trust_region_the_learned_model_plans_anywhere() -> None:
    plant = _heavy_plant()
    for ablate, expected in (((), ModelSource.NOMINAL), (("trust_region",), ModelSource.LEARNED)):
        cfg = dataclasses.replace(FAST, ablate=frozenset(ablate))
        pm = ParallelMPC(cfg, nominal_model("attitude"), OracleLearner(plant), Hover())
        assert _fly(pm, plant, 90)[-1].model_source is ModelSource.LEARNED
        before = pm.counters()["out_of_domain_ticks"]
        x = np.zeros(NX)
        x[2], x[3] = -1.0, 2.0  # 2 m/s north: never seen in the hover data
        assert pm.step(x, 90 * 0.02).model_source is expected
        assert pm.counters()["out_of_domain_ticks"] == before + (0 if ablate else 1)
        assert before == 0 or not ablate


def test_without_the_watchdog_a_learned_model_is_not_revoked_in_flight() -> None:
    # GIVEN the learned model of the light vehicle, then the vehicle gets 30 % heavier
    light, heavy = nominal_model("attitude"), _heavy_plant()

    def revocations(ablate):
        cfg = dataclasses.replace(FAST, pool_capacity=200, train_every_ticks=60,
                                  min_train_samples=30, ablate=frozenset(ablate))
        pm = ParallelMPC(cfg, nominal_model("attitude", QuadrotorParams().perturbed(
            np.random.default_rng(2))), OracleLearner(light), Hover())
        x = np.zeros(NX)
        x[2] = -1.0
        for k in range(110):
            st = pm.step(x, k * 0.02)
            x = (light if k < 70 else heavy).predict(x[None], st.u[None])[0]
        return pm.counters()["revocations"], st.model_source

    assert revocations(())[0] >= 1
    assert revocations(("watchdog",)) == (0, ModelSource.LEARNED)


def test_without_delay_compensation_inputs_act_at_the_samples() -> None:
    # GIVEN a 10 ms input delay: compensated, the MPC plans from the predicted state
    def first_plans(ablate):
        cfg = dataclasses.replace(FAST, train_every_ticks=0, ablate=frozenset(ablate))
        pm = ParallelMPC(cfg, nominal_model("attitude"), None, Hover())
        x = np.zeros(NX)
        x[2], x[3] = -1.0, 0.5
        pm.step(x, 0.0, input_delay_s=0.01)
        x[0] += 0.01
        return pm.step(x, 0.02, input_delay_s=0.01).mpc.x_plan[0]

    x0_on, x0_off = first_plans(()), first_plans(("delay_compensation",))
    assert x0_on[0] > 0.01 + 1e-4  # planned from where the vehicle will be in 10 ms
    assert x0_off[0] == pytest.approx(0.01)  # planned from the measured sample
