"""``pmpc-offboard replay``: summary.json of every mode, and clear errors through the real CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from pmpc_offboard import cli
from pmpc_offboard.checkpoint import load_checkpoint
from pmpc_offboard.errors import LogFormatError
from pmpc_offboard.replay.fit import FitConfig
from pmpc_offboard.replay.run import ERROR_KEYS, run_replay
from pmpc_offboard.replay.shadow import ShadowConfig
from tests.replay.conftest import DRONEKIT_TLOG, SAMPLE_ULG

FAST_FIT = FitConfig(fit_every=25, eval_every=4)


def test_fit_mode_writes_summary_and_a_loadable_checkpoint(tmp_path: Path) -> None:
    summary = run_replay(SAMPLE_ULG, "fit", tmp_path, fit_cfg=FAST_FIT)
    on_disk = json.loads((tmp_path / "summary.json").read_text())
    assert on_disk == summary
    for key in (*ERROR_KEYS, "segments", "frames_skipped"):
        assert on_disk[key] is not None
    assert on_disk["learned_nstep_error"] < on_disk["nominal_nstep_error"]
    learner, _ = load_checkpoint(tmp_path / "model.npz")
    assert learner.fitted
    errs = np.genfromtxt(tmp_path / "fit_errors.csv", delimiter=",", names=True)
    assert errs.shape[0] > 50


def test_report_mode_writes_figures_and_markdown(tmp_path: Path) -> None:
    summary = run_replay(SAMPLE_ULG, "report", tmp_path, fit_cfg=FAST_FIT)
    assert (tmp_path / "flight.png").stat().st_size > 10_000
    assert (tmp_path / "fit_errors.png").stat().st_size > 10_000
    md = (tmp_path / "summary.md").read_text()
    assert "| learned (Alg. 3) |" in md and "reset" in md
    assert summary["log"]["available_modes"] == ["fit", "shadow", "report"]


def test_shadow_mode_compares_commands(tmp_path: Path) -> None:
    summary = run_replay(
        SAMPLE_ULG, "shadow", tmp_path, fit_cfg=FAST_FIT, shadow_cfg=ShadowConfig(stride=10)
    )
    sh = summary["shadow"]
    assert sh["solves"] > 20 and sh["mpc_status"].get("solved", 0) >= 0.9 * sh["solves"]
    assert sh["model"].startswith("learned")
    # the MPC's thrust is in the same regime as the vehicle's (not e.g. newtons vs 0..1)
    assert sh["command_rmse"]["thrust_norm"] < 0.3
    rows = np.genfromtxt(tmp_path / "shadow_commands.csv", delimiter=",", names=True)
    assert rows.shape[0] == sh["solves"]


def test_report_on_a_log_without_input_still_works(tmp_path: Path) -> None:
    summary = run_replay(DRONEKIT_TLOG, "report", tmp_path)
    assert summary["frames_skipped"] == 1314
    assert summary["learned_nstep_error"] is None
    assert "fit" in summary["log"]["unavailable"]
    with pytest.raises(LogFormatError, match="'fit' is not possible"):
        run_replay(DRONEKIT_TLOG, "fit", tmp_path / "fit")


def test_cli_empty_file_is_a_message_and_exit_5(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    empty = tmp_path / "empty.ulg"
    empty.write_bytes(b"")
    code = cli.main(["replay", str(empty), "--mode", "fit", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == cli.EXIT_LOG
    assert "empty" in err and "Traceback" not in err


def test_cli_truncated_log_is_a_message_and_exit_5(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cut = tmp_path / "cut.tlog"
    cut.write_bytes(DRONEKIT_TLOG.read_bytes()[:5000])  # a few frames, no position yet
    code = cli.main(["replay", str(cut), "--mode", "report", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == cli.EXIT_LOG
    assert "log error" in err and "Traceback" not in err
