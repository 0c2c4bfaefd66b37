"""The paper's own method in the reproduction: its controllers, their learner, divergence."""

import math

import numpy as np
import pytest

from pmpc_offboard.algorithm.gate import GateReport
from pmpc_offboard.algorithm.learner_conditioning import Conditioning
from pmpc_offboard.algorithm.learner_config import FitReport, LearnerConfig
from pmpc_offboard.algorithm.pmpc_config import ABLATIONS, ModelSelection, PMPCConfig
from pmpc_offboard.experiment.paper_method import (
    ITERATIONS_PER_TICK,
    FitLog,
    paper_pmpc_config,
)
from pmpc_offboard.experiment.reproduce import (
    CONTROLLERS,
    ExperimentConfig,
    _new_sim,
    _reference,
    build_controllers,
    run_experiment,
)
from pmpc_offboard.experiment.targets import evaluate_targets
from sim_bridge.core.scenario import named_scenario


def test_pmpc_paper_is_alg_3_without_any_product_layer():
    cfg = paper_pmpc_config(PMPCConfig(), gated=False)
    # THEN it trains every tick (Alg. 3 step 13) with the stated budget, first on a full pool
    # (Alg. 1 step 1), flies the learned model as soon as it exists, and has no layer on
    assert (cfg.train_every_ticks, cfg.train_budget) == (1, ITERATIONS_PER_TICK)
    assert cfg.min_train_samples == cfg.pool_capacity == 250
    assert cfg.model_selection is ModelSelection.LEARNED
    assert cfg.ablate == frozenset(ABLATIONS)
    gated = paper_pmpc_config(PMPCConfig(), gated=True)
    assert gated.model_selection is ModelSelection.GATE and gated.ablate == frozenset()
    assert gated.min_train_samples == 250 - 25  # the gate holds the newest 10 % out
    assert {"pmpc_paper", "pmpc_paper_gated"} <= set(CONTROLLERS)


def test_both_controllers_fly_the_papers_learner():
    cfg = ExperimentConfig(controllers=("pmpc_paper", "pmpc_paper_gated"), ablate=("watchdog",))
    paper, gated = build_controllers(cfg, _reference(cfg), _new_sim(cfg, named_scenario("paper")))
    for ctl in (paper, gated):
        assert ctl.pmpc.learner.config == LearnerConfig.paper()
        assert ctl.fit_log is not None and ctl.pmpc.fit_observer is ctl.fit_log
    # the campaign's ablations act on the product's layers of the gated one only
    assert paper.pmpc.config.ablate == frozenset(ABLATIONS)
    assert gated.pmpc.config.ablate == frozenset({"watchdog"})
    # AND a field of the paper's learner can be changed, to find out what makes it fail
    cfg = ExperimentConfig(controllers=("pmpc_paper",), paper_learner={"target": "delta"})
    (ctl,) = build_controllers(cfg, _reference(cfg), _new_sim(cfg, named_scenario("paper")))
    assert ctl.pmpc.learner.config == LearnerConfig.paper(target="delta")


def _report(converged: bool, stop: float, bound: float, cond: float) -> FitReport:
    diag = Conditioning(gram_condition=cond, excited_directions=9, gram_eigen_max=20.0,
                        optimal_train_error=1e-6, hold_train_error=1e-4)
    return FitReport("paper_gd", 250, 200, 0.01, stop, converged, 1,
                     learning_rate_bound=bound, conditioning=diag)


def test_fit_log_counts_the_stop_test_and_the_bound():
    log = FitLog(LearnerConfig.paper())
    for k in range(4):
        log(_report(k == 3, stop=1.0 / (k + 1), bound=0.02 if k else 0.005, cond=10.0 ** (k + 3)))
    log("not a report")
    log.note_gate(GateReport(1, 5.0, 1.0, 25, False))
    log.note_gate(GateReport(2, 0.5, 1.0, 25, True))
    s = log.summary()
    assert (s["fits"], s["stop_test_held"], s["stop_test_held_fraction"]) == (4, 1, 0.25)
    assert s["stop_test_value"]["min"] == pytest.approx(0.25)
    assert s["bound_held_fraction"] == 0.75 and s["learning_rate_bound"]["min"] == 0.005
    assert s["gram_condition"]["first"] == 1e3 and s["gram_condition"]["max"] == 1e6
    assert s["gate"] == {"evaluations": 2, "passed": 1, "learned_error": 2.75,
                         "nominal_error": 1.0}


def test_a_diverged_pmpc_fails_every_target_and_says_when():
    per = {"pmpc": {"rmse_m": {"post_change": 0.01, "full": 0.01}, "convergence_time_s": 2.0,
                    "diverged": True, "diverged_at_s": 7.3,
                    "divergence_reason": "position_error"},
           "nominal_mpc": {"rmse_m": {"post_change": 0.05}}}
    t = evaluate_targets(per)
    assert t["post_change_vs_nominal"]["ok"] is False and t["convergence_s"]["ok"] is False
    assert t["no_divergence"]["ok"] is False and "7.3" in t["no_divergence"]["note"]


def test_never_converging_or_recovering_fails_and_unmeasured_is_unknown():
    per = {"pmpc": {"rmse_m": {}, "convergence_time_s": None,
                    "recovery_time_s": {"change": None}, "diverged": False},
           "nominal_mpc": {}}
    t = evaluate_targets(per)
    assert t["convergence_s"]["ok"] is False and t["convergence_s"]["note"] == "never"
    assert t["recovery_change_s"]["ok"] is False
    assert t["recovery_disturbance_s"]["ok"] is None  # no disturbance within the run
    assert t["no_divergence"]["ok"] is True


@pytest.mark.slow
def test_the_papers_method_is_shown_as_it_flies(tmp_path):
    # GIVEN the paper scenario, seed 0, the paper's method and the nominal MPC, 12 s
    cfg = ExperimentConfig(controllers=("pmpc_paper", "pmpc_paper_gated", "nominal_mpc"),
                           duration_s=12.0)
    s = run_experiment(cfg, tmp_path)
    paper, gated = s["controllers"]["pmpc_paper"], s["controllers"]["pmpc_paper_gated"]
    # THEN the ungated paper method loses the helix soon after its first fit (at 5 s, on the
    # full pool), and the run says when; measured: diverged at 7.3 s
    assert paper["diverged"] and 5.0 < paper["diverged_at_s"] < 12.0
    assert paper["learner"]["fits"] > 100 and paper["learner"]["stop_test_held"] == 0
    assert paper["learner"]["bound_held_fraction"] == 1.0
    # AND behind the gate the same learner is never flown: the nominal MPC's run exactly
    assert gated["learned_fraction"] == 0.0 and not gated["diverged"]
    assert gated["learner"]["gate"]["passed"] == 0
    assert gated["rmse_m"] == s["controllers"]["nominal_mpc"]["rmse_m"]
    md = (tmp_path / "results.md").read_text()
    assert "## Diverged runs" in md and "pmpc_paper" in md
    assert math.isfinite(paper["min_altitude_m"]) and np.isfinite(paper["max_err_m"])
