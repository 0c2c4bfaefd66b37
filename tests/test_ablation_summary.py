"""The ablation table: regenerated from the committed campaign, and quoted as it is in the docs."""

from __future__ import annotations

import importlib.util
import json
import pathlib
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
CAMPAIGN = ROOT / "docs" / "results" / "ablations" / "campaign"


def _tool():
    spec = importlib.util.spec_from_file_location("ablation_summary",
                                                  ROOT / "tools" / "ablation_summary.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules["ablation_summary"] = mod
    spec.loader.exec_module(mod)
    return mod


def _stats(mean, sd=0.0, worst=None, n=2, never=None):
    s = {"n": n, "mean": mean, "sd": sd, "median": mean, "min": mean,
         "worst": mean if worst is None else worst}
    if never is not None:
        s["never"] = never
    return s


def _condition(ablate, post_change, ratios, diverged_seeds=(), recovery=None):
    pm = {"cells": {"ok": 2, "diverged": len(diverged_seeds)},
          "diverged_seeds": list(diverged_seeds),
          "metrics": {"rmse_m.post_change": _stats(post_change),
                      "rmse_m.post_disturbance": _stats(0.05),
                      "rmse_m.full": _stats(0.12),
                      "recovery_time_s.disturbance": recovery or _stats(0.0, n=0, never=2)}}
    nom = {"cells": {"ok": 2, "diverged": 0}, "diverged_seeds": [],
           "metrics": {"rmse_m.post_change": _stats(0.08)}}
    return {"values": {"ablate": list(ablate)},
            "controllers": {"pmpc": pm, "nominal_mpc": nom},
            "ratios": [{"controller": "pmpc", "reference": "nominal_mpc",
                        "metric": "rmse_m.post_change",
                        "per_seed": [{"seed": i, "ratio": r} for i, r in enumerate(ratios)],
                        "stats": {"median": sorted(ratios)[len(ratios) // 2],
                                  "worst": max(ratios)}}]}


def test_rows_name_the_layers_count_the_pairs_within_1_05_and_the_distinct_seeds():
    tool = _tool()
    report = {"name": "t", "seeds": [0, 1], "experiment": {"trajectory": "helix"},
              "conditions": [
                  _condition([], 0.04, [0.5, 0.5]),
                  _condition(["gate"], 0.09, [1.0, 1.2], diverged_seeds=[1],
                             recovery=_stats(6.1, n=1, never=1)),
                  _condition(["gate", "transient_filter", "trust_region", "watchdog",
                              "prior_band"], 5.0, [60.0, 61.0], diverged_seeds=[0, 1])]}
    table = tool.rows(report)
    assert [r["condition"] for r in table] == ["every layer", "no gate", "none of the 5"]
    assert [r["ratio_within_1_05"] for r in table] == [2, 1, 0]
    assert [r["distinct_seeds"] for r in table] == [1, 2, 2]
    md = tool.markdown(report, table, "cmd")
    assert "| no gate | 0.090 ± 0.000 (0.090) |" in md
    assert "| 1 of 2 (seeds 1) | 6.1 (never on 1) |" in md
    assert "| every layer |" in md and "| never |" in md


def test_the_committed_table_is_what_the_tool_makes_of_the_committed_campaign(tmp_path):
    tool = _tool()
    report = json.loads((CAMPAIGN / "campaign.json").read_text())
    table = tool.rows(report)
    cmd = f"python tools/ablation_summary.py {CAMPAIGN.relative_to(ROOT)}"
    assert tool.markdown(report, table, cmd) == (CAMPAIGN / "ablations.md").read_text()


def test_the_design_doc_quotes_the_committed_table_row_for_row():
    rows = [ln for ln in (CAMPAIGN / "ablations.md").read_text().splitlines()
            if ln.startswith("| ")]
    design = (ROOT / "docs" / "design.md").read_text()
    assert len(rows) >= 8  # header + one row per condition
    for row in rows:
        assert row in design, row
