"""Every committed campaign's report is what `campaign report` makes of its committed cells."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from pmpc_offboard.campaign.report import build_report

ROOT = Path(__file__).resolve().parents[2]
COMMITTED = sorted(p.parent for p in (ROOT / "docs" / "results").rglob("plan.json")
                   if (p.parent / "campaign.md").is_file())


def _without_figures(report: dict) -> dict:
    return {**report, "conditions": [{k: v for k, v in c.items() if k != "figures"}
                                      for c in report["conditions"]]}


def test_the_committed_campaigns_are_found():
    names = {p.relative_to(ROOT).as_posix() for p in COMMITTED}
    assert {"docs/results/campaign/paper_grid", "docs/results/campaign/helix_10seeds",
            "docs/results/ablations/campaign"} <= names


@pytest.mark.parametrize("campaign", COMMITTED, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_the_committed_report_is_rebuilt_from_the_committed_cells(campaign, tmp_path):
    # GIVEN only the committed plan and cells
    out = tmp_path / "c"
    out.mkdir()
    shutil.copy(campaign / "plan.json", out)
    shutil.copytree(campaign / "cells", out / "cells")
    # WHEN the report is rebuilt (without the figures, which only add their links)
    build_report(out, figures=False)
    # THEN the markdown and the JSON are the committed ones, figure links aside
    def text(path: Path) -> list[str]:
        return [ln for ln in path.read_text().splitlines()
                if ln and not ln.startswith("Figures: ")]

    assert text(out / "campaign.md") == text(campaign / "campaign.md")
    assert _without_figures(json.loads((out / "campaign.json").read_text())) == \
        _without_figures(json.loads((campaign / "campaign.json").read_text()))
