"""The bench suite and its CLI: files written, items selectable, failures reported."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from pmpc_offboard.bench import suite
from pmpc_offboard.commands import bench as cli
from pmpc_offboard.commands.exit_codes import EXIT_FAILURE, EXIT_OK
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
    # GIVEN `bench --quick --only scaling --out DIR`
    args = _parser().parse_args(["bench", "--quick", "--only", "scaling",
                                 "--out", str(tmp_path)])
    # WHEN the handler runs THEN it succeeds and writes both files naming the machine
    assert args.func(args) == EXIT_OK
    data = json.loads((tmp_path / "bench.json").read_text())
    assert data["quick"] is True
    assert set(data["items"]) == {"scaling"}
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
    assert args.func(args) == EXIT_FAILURE
    data = json.loads((tmp_path / "bench.json").read_text())
    assert "broken item" in data["errors"]["loop"]


def test_quick_suite_runs_every_in_process_item(tmp_path: Path) -> None:
    # the CI check of the suite: the benchmark code runs (numbers are not checked); the loop item
    # flies in real time (> 20 s) and is covered by the slow test below
    only = tuple(i for i in suite.ITEMS if i != "loop")
    result = suite.run_suite(tmp_path, quick=True, only=only)
    assert not result["errors"], result["errors"]
    assert set(result["items"]) == set(only)
    md = (tmp_path / "bench.md").read_text()
    for title in ("1. MPC step time", "2. Tracking", "3. Learning", "5. Scaling"):
        assert title in md


@pytest.mark.slow
def test_full_quick_suite_runs(tmp_path: Path) -> None:
    result = suite.run_suite(tmp_path, quick=True)
    assert not result["errors"], result["errors"]
    assert set(result["items"]) == set(suite.ITEMS)
    assert (tmp_path / "bench.json").is_file()


def test_step_time_options_select_horizons_and_interface() -> None:
    assert cli.step_time_config(None, None) is None
    cfg = cli.step_time_config("20", "torque")
    assert cfg.horizons == (20,) and cfg.interface.value == "torque"
    with pytest.raises(ConfigError, match="--horizons"):
        cli.step_time_config("20,x", None)
