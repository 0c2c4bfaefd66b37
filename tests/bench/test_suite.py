"""The bench suite and its CLI: files written, items selectable, failures reported."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from pmpc_offboard.bench import cli, suite
from pmpc_offboard.errors import ConfigError


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser()
    cli.register(p.add_subparsers(dest="command"))
    return p


def test_parse_only() -> None:
    assert suite.parse_only(None) == suite.ITEMS
    assert suite.parse_only("scaling, loop") == ("scaling", "loop")
    with pytest.raises(ConfigError, match="--only"):
        suite.parse_only("step_time,nope")


def test_cli_quick_subset_writes_json_and_markdown(tmp_path: Path) -> None:
    # GIVEN `bench --quick --only scaling,loop --out DIR`
    args = _parser().parse_args(["bench", "--quick", "--only", "scaling,loop",
                                 "--out", str(tmp_path)])
    # WHEN the handler runs THEN it succeeds and writes both files naming the machine
    assert args.func(args) == cli.EXIT_OK
    data = json.loads((tmp_path / "bench.json").read_text())
    assert data["quick"] is True
    assert set(data["items"]) == {"scaling", "loop"}
    assert data["machine"]["cpu"] and data["machine"]["cores"] >= 1
    assert data["machine"]["versions"]["numpy"]
    md = (tmp_path / "bench.md").read_text()
    assert "Machine:" in md and "5. Scaling" in md


def test_a_failing_item_is_recorded_and_gives_exit_1(tmp_path: Path,
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    def boom(quick: bool, progress: object) -> tuple[dict[str, object], str]:
        raise RuntimeError("broken item")

    monkeypatch.setitem(suite._RUNNERS, "loop", boom)
    args = _parser().parse_args(["bench", "--quick", "--only", "loop", "--out", str(tmp_path)])
    assert args.func(args) == cli.EXIT_ITEM_FAILED
    data = json.loads((tmp_path / "bench.json").read_text())
    assert "broken item" in data["errors"]["loop"]


def test_full_quick_suite_runs(tmp_path: Path) -> None:
    # the CI check of issue #8: every item's code runs (numbers are not checked)
    result = suite.run_suite(tmp_path, quick=True)
    assert not result["errors"], result["errors"]
    assert set(result["items"]) == set(suite.ITEMS)
    assert (tmp_path / "bench.json").is_file()
