"""Campaign statistics: intervals against known values, seeded bootstrap, honest counting."""

import pytest
from scipy import stats as st

from pmpc_offboard.campaign.report import aggregate
from pmpc_offboard.campaign.stats import bootstrap_interval, describe, t_interval, wilson_interval


def test_t_interval_is_the_student_t_interval_of_the_mean():
    v = [0.021, 0.025, 0.019, 0.030, 0.024]
    lo, hi = t_interval(v)
    ref = st.t.interval(0.95, len(v) - 1, loc=sum(v) / len(v), scale=st.sem(v))
    assert (lo, hi) == pytest.approx(ref, rel=1e-12)
    assert t_interval([1.0]) is None


def test_bootstrap_is_seeded_and_brackets_the_median():
    v = [0.8, 0.9, 1.1, 0.7, 0.95, 0.6, 1.3, 0.85]
    a, b = bootstrap_interval(v), bootstrap_interval(v)
    assert a == b
    assert a[0] <= 0.875 <= a[1]


def test_wilson_interval_known_value():
    lo, hi = wilson_interval(7, 10)
    assert lo == pytest.approx(0.3968, abs=1e-4) and hi == pytest.approx(0.8922, abs=1e-4)
    assert wilson_interval(0, 0) is None


def test_describe():
    d = describe([3.0, 1.0, 2.0])
    assert d["n"] == 3 and d["mean"] == 2.0 and d["median"] == 2.0 and d["worst"] == 3.0
    assert d["sd"] == pytest.approx(1.0)
    assert describe([])["mean"] is None


def _rec(cid, ctl, seed, status="ok", rmse=None, max_err=0.5):
    return {"id": cid, "controller": ctl, "seed": seed, "status": status,
            "events": {"duration_s": 40.0, "change_t_s": 10.0, "disturbance_t_s": 20.0},
            "error": None if status == "ok" else {"type": "E", "message": "boom"},
            "summary": None if status != "ok" else {
                "rmse_m": {"full": rmse, "post_change": rmse}, "max_err_m": max_err,
                "convergence_time_s": None, "recovery_time_s": {"change": 1.0,
                                                                "disturbance": None}},
            "wall_s": 1.0}


def test_failed_diverged_and_pending_cells_stay_in_the_denominators():
    seeds = [0, 1, 2, 3]
    cells = [{"id": f"{c}{s}", "condition": "k", "controller": c, "seed": s}
             for c in ("a", "r") for s in seeds]
    plan = {"name": "t", "controllers": ["a", "r"], "seeds": seeds, "references": ["r"],
            "axes": [], "experiment": {}, "diverged_max_err_m": 2.0, "headline": "rmse_m.full",
            "conditions": [{"id": "k", "label": "all", "values": {}}], "cells": cells}
    on_disk = {
        "a0": _rec("a0", "a", 0, rmse=1.0), "a1": _rec("a1", "a", 1, status="failed"),
        "a2": _rec("a2", "a", 2, rmse=3.0, max_err=5.0),  # diverged, still a run
        # a3 not run yet
        "r0": _rec("r0", "r", 0, rmse=2.0), "r1": _rec("r1", "r", 1, rmse=2.0),
        "r2": _rec("r2", "r", 2, status="failed"), "r3": _rec("r3", "r", 3, rmse=2.0),
    }
    rep = aggregate(plan, on_disk)
    a = rep["conditions"][0]["controllers"]["a"]
    assert a["cells"] == {"planned": 4, "ok": 2, "failed": 1, "pending": 1, "diverged": 1}
    assert a["diverged_fraction"] == pytest.approx(2 / 3)
    assert a["metrics"]["rmse_m.full"]["n"] == 2 and a["metrics"]["rmse_m.full"]["worst"] == 3.0
    assert a["metrics"]["convergence_time_s"]["never"] == 2
    assert a["pending_seeds"] == [3]
    (ratio,) = [r for r in rep["conditions"][0]["ratios"] if r["metric"] == "rmse_m.full"]
    assert [p["outcome"] for p in ratio["per_seed"]] == ["win", "failed", "reference failed",
                                                          "pending"]
    assert (ratio["wins"], ratio["losses"], ratio["undecided"]) == (2, 1, 1)
    assert ratio["win_rate"] == pytest.approx(2 / 3)
    assert rep["cells"]["planned"] == 8 and rep["cells"]["pending"] == 1
