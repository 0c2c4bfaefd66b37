"""tools/paper_method_seeds.py: the aggregation over seeds of reproduce summaries."""

import importlib.util
from pathlib import Path

import pytest


def _tool():
    path = Path(__file__).resolve().parents[2] / "tools" / "paper_method_seeds.py"
    spec = importlib.util.spec_from_file_location("paper_method_seeds", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _summary(post: dict[str, float], diverged_at: float | None) -> dict:
    def ctl(name):
        c = {"rmse_m": {"post_change": post[name]}, "diverged": False, "diverged_at_s": None,
             "min_altitude_m": 1.0, "learned_fraction": 0.5}
        if name.startswith("pmpc"):
            c["learner"] = {"fits": 10, "stop_test_held": 0, "bound_held_fraction": 1.0,
                            "gate": {"passed": 1, "evaluations": 10},
                            "gram_condition": {"first": 1e9}}
        return c

    out = {"controllers": {n: ctl(n) for n in post}}
    if diverged_at is not None:
        out["controllers"]["pmpc_paper"].update(diverged=True, diverged_at_s=diverged_at)
    return out


def test_aggregate_counts_divergences_and_ratios_per_seed():
    tool = _tool()
    post = {"pmpc_paper": 8.0, "pmpc_paper_gated": 0.05, "pmpc": 0.025, "nominal_mpc": 0.05}
    runs = {"attitude": {0: _summary(post, 7.3), 1: _summary({**post, "pmpc": 0.075}, None)}}
    agg = tool.aggregate(runs)["attitude"]
    assert agg["seeds"] == [0, 1]
    assert agg["pmpc"]["post_change_vs_nominal"] == [pytest.approx(0.5), pytest.approx(1.5)]
    assert agg["pmpc"]["post_change_vs_nominal_mean"] == pytest.approx(1.0)
    assert agg["pmpc_paper"]["diverged"] == 1 and agg["pmpc_paper"]["diverged_at_s"][0] == 7.3
    assert agg["pmpc_paper"]["fits"] == 20 and agg["pmpc_paper"]["gate_passed"] == 2
    assert agg["pmpc_paper"]["gram_condition_first_median"] == 1e9
    md = tool.results_md({"attitude": agg}, "python tools/paper_method_seeds.py --seeds 0,1")
    assert "| pmpc_paper | 8, 8 |" in md and "1 (7.3)" in md and "--seeds 0,1" in md
