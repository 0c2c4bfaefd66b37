"""Campaign runs: local pool vs Ray, cell vs reproduce, failures, Ctrl-C and resume, the report.

Cells are 6 s flights (the harness itself) or stand-in cell functions where a test is about the
runner; every wait is on an event (a file count, a process exit) with a timeout.
"""

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from functools import partial
from pathlib import Path

import numpy as np
import pytest

from pmpc_offboard.campaign.cells import TIMING_KEYS, read_cells
from pmpc_offboard.campaign.engines import LocalEngine, RayEngine
from pmpc_offboard.campaign.report import build_report
from pmpc_offboard.campaign.runner import run_campaign
from pmpc_offboard.campaign.spec import load_plan, plan_from_dict
from pmpc_offboard.cli import main
from pmpc_offboard.errors import ConfigError
from pmpc_offboard.experiment.reproduce import ExperimentConfig, run_experiment
from tests.campaign import cellfns

ROOT = Path(__file__).resolve().parents[2]
FOUR_CELLS = """\
[campaign]
name = "four"
controllers = ["pmpc", "px4_cascade"]
seeds = [0, 1]
references = ["px4_cascade"]
cell_timeout_s = 300

[experiment]
duration_s = 6.0
"""


def seeded_part(record):
    """The cell record without its wall-clock fields."""
    s = {k: v for k, v in record["summary"].items() if k not in TIMING_KEYS}
    return {"summary": s, "config": record["config"], "id": record["id"],
            "status": record["status"], "events": record["events"]}


@pytest.fixture(scope="module")
def local_campaign(tmp_path_factory):
    d = tmp_path_factory.mktemp("campaign")
    (d / "four.toml").write_text(FOUR_CELLS)
    code = main(["campaign", "--config", str(d / "four.toml"), "--out", str(d / "out"),
                 "--workers", "2"])
    assert code == 0
    return d


def test_local_campaign_writes_every_cell_and_the_report(local_campaign):
    out = local_campaign / "out"
    cells = read_cells(out / "cells")
    assert len(cells) == 4 and all(r["status"] == "ok" for r in cells.values())
    rec = next(iter(cells.values()))
    assert rec["engine"] == "local" and rec["wall_s"] > 0 and rec["host"]
    assert "torch" in rec["versions"] and rec["versions"]["pmpc_offboard"]
    assert (out / "campaign.md").stat().st_size > 500
    rep = json.loads((out / "campaign.json").read_text())
    assert rep["cells"] == {"planned": 4, "ok": 4, "failed": 0, "pending": 0, "diverged": 0}
    # the statistics are those of the cells: mean max error of pmpc over its two seeds
    pm = [r["summary"]["max_err_m"] for r in cells.values() if r["controller"] == "pmpc"]
    blk = rep["conditions"][0]["controllers"]["pmpc"]["metrics"]["max_err_m"]
    assert blk["mean"] == pytest.approx(np.mean(pm)) and blk["worst"] == max(pm)
    assert blk["sd"] == pytest.approx(np.std(pm, ddof=1))
    (ratio,) = [r for r in rep["conditions"][0]["ratios"] if r["metric"] == "max_err_m"]
    assert ratio["controller"] == "pmpc" and ratio["reference"] == "px4_cascade"
    assert ratio["wins"] + ratio["losses"] + ratio["ties"] == 2


def test_a_cell_gives_what_the_same_controller_gives_inside_reproduce(local_campaign, tmp_path):
    cells = read_cells(local_campaign / "out" / "cells")
    # pmpc second: what ran before it in the same process does not change it
    cfg = ExperimentConfig(duration_s=6.0, seed=1, controllers=("px4_cascade", "pmpc"))
    summary = run_experiment(cfg, tmp_path)
    for name in cfg.controllers:
        (rec,) = [r for r in cells.values() if r["controller"] == name and r["seed"] == 1]
        full = json.loads((tmp_path / "summary.json").read_text())["controllers"][name]
        assert seeded_part(rec)["summary"] == {k: v for k, v in full.items()
                                               if k not in TIMING_KEYS}, name
    assert summary["controllers"]["pmpc"]["learned_fraction"] > 0  # the learner did run


def test_the_same_cells_give_the_same_results_on_ray(local_campaign, tmp_path):
    pytest.importorskip("ray", reason="ray is an optional extra: pip install 'pmpc-offboard[ray]'")
    plan = load_plan(local_campaign / "four.toml")
    out = run_campaign(plan, tmp_path, RayEngine(workers=2))
    assert out.ok == 4 and not out.interrupted
    ray_cells = read_cells(tmp_path / "cells")
    local_cells = read_cells(local_campaign / "out" / "cells")
    assert sorted(ray_cells) == sorted(local_cells)
    for cid, rec in ray_cells.items():
        assert rec["engine"] == "ray"
        assert seeded_part(rec) == seeded_part(local_cells[cid])


def test_report_rebuild_is_bit_identical(local_campaign):
    out = local_campaign / "out"
    files = sorted([out / "campaign.json", out / "campaign.md", *(out / "figures").glob("*.png")])
    assert len(files) > 4
    before = {p: p.read_bytes() for p in files}
    assert main(["campaign", "report", str(out)]) == 0
    after = {p: p.read_bytes() for p in sorted([out / "campaign.json", out / "campaign.md",
                                                *(out / "figures").glob("*.png")])}
    assert after == before


def test_a_failing_and_a_hanging_cell_are_recorded_and_the_campaign_goes_on(tmp_path):
    executions = tmp_path / "executions"
    fn = partial(cellfns.fails_on_seed_1_hangs_on_seed_2, executions)
    plan = plan_from_dict({"campaign": {"controllers": ["px4_cascade"], "seeds": [0, 1, 2, 3],
                                        "cell_timeout_s": 1.0}}, tmp_path, "robust")
    out = run_campaign(plan, tmp_path / "out", LocalEngine(2, fn))
    assert (out.ok, out.failed) == (2, 2)
    by_seed = {r["seed"]: r for r in read_cells(tmp_path / "out" / "cells").values()}
    assert sorted(by_seed) == [0, 1, 2, 3]
    assert by_seed[1]["status"] == "failed" and by_seed[1]["error"]["type"] == "RuntimeError"
    assert "exploded on purpose" in by_seed[1]["error"]["message"]
    assert "Traceback" in by_seed[1]["error"]["traceback"]
    assert by_seed[2]["error"]["timed_out"] is True
    assert by_seed[0]["status"] == by_seed[3]["status"] == "ok"
    # the report counts the failures in every denominator
    rep = build_report(tmp_path / "out", figures=False)
    blk = rep["conditions"][0]["controllers"]["px4_cascade"]
    assert blk["cells"] == {"planned": 4, "ok": 2, "failed": 2, "pending": 0, "diverged": 0}
    assert blk["diverged_fraction"] == 0.5
    assert [f["seed"] for f in blk["failed"]] == [1, 2]
    assert blk["metrics"]["rmse_m.post_change"]["n"] == 2
    md = (tmp_path / "out" / "campaign.md").read_text()
    assert "seed 1" in md and "exploded on purpose" in md

    # the same directory again: refused without --resume; with it, failed cells are finished
    # cells (nothing runs); --retry-failed runs exactly the failed ones again
    with pytest.raises(ConfigError, match="pass --resume"):
        run_campaign(plan, tmp_path / "out", LocalEngine(2, fn))
    again = run_campaign(plan, tmp_path / "out", LocalEngine(2, fn), resume=True)
    assert (again.skipped, again.ok, again.failed) == (4, 0, 0)
    retried = run_campaign(plan, tmp_path / "out", LocalEngine(2, fn), resume=True,
                           retry_failed=True)
    assert (retried.skipped, retried.failed) == (2, 2)
    runs = sorted(executions.read_text().splitlines())
    assert runs == sorted([f"px4_cascade {s}" for s in (0, 1, 2, 3, 1, 2)])


#: Resumes a campaign with every cell execution counted (the CLI has no cell-function seam).
RESUME = textwrap.dedent("""
    import json, sys
    from functools import partial
    from pathlib import Path
    from pmpc_offboard.campaign.engines import LocalEngine
    from pmpc_offboard.campaign.runner import run_campaign
    from pmpc_offboard.campaign.spec import load_plan
    from tests.campaign.cellfns import counted_run_cell
    if __name__ == "__main__":
        out = run_campaign(load_plan(Path(sys.argv[1])), Path(sys.argv[2]),
                           LocalEngine(1, partial(counted_run_cell, sys.argv[3])), resume=True)
        print(json.dumps({"interrupted": out.interrupted, "ok": out.ok, "skipped": out.skipped}))
""")


def _wait_for(predicate, timeout_s, what):
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.05)


def _default_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _six_cell_cli(tmp_path: Path) -> tuple[list[str], dict[str, str], Path]:
    """Write a six-cell campaign file; return the CLI that runs it (one worker), env, out dir."""
    (tmp_path / "c.toml").write_text(textwrap.dedent("""
        [campaign]
        controllers = ["px4_cascade"]
        seeds = {start = 0, stop = 6}
        [experiment]
        duration_s = 2.0
    """))
    out_dir = tmp_path / "out"
    cli = [sys.executable, "-m", "pmpc_offboard.cli", "campaign", "--config",
           str(tmp_path / "c.toml"), "--out", str(out_dir), "--workers", "1"]
    return cli, {**os.environ, "PYTHONPATH": str(ROOT)}, out_dir


def test_ctrl_c_loses_at_most_the_cells_in_flight_and_resume_reruns_nothing_finished(tmp_path):
    cli, env, out_dir = _six_cell_cli(tmp_path)
    (tmp_path / "resume.py").write_text(RESUME)
    # a new session: the signal goes to the CLI and its pool, as Ctrl-C in a terminal does
    # with Ctrl-C's default action even when this test runs in a background job (a shell starts
    # those with SIGINT ignored, and a child inherits that)
    proc = subprocess.Popen(cli, env=env, stderr=subprocess.PIPE, start_new_session=True,
                            preexec_fn=_default_sigint)
    try:
        _wait_for(lambda: len(list((out_dir / "cells").glob("*.json"))) >= 2, 120,
                  "two finished cells")
        os.killpg(proc.pid, signal.SIGINT)
        _, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 1, stderr.decode()  # interrupted
    assert b"continue with --resume" in stderr
    done_before = {p.name: p.read_bytes() for p in (out_dir / "cells").glob("*.json")}
    assert 2 <= len(done_before) < 6
    assert not (out_dir / "campaign.md").exists()  # no report of an interrupted run
    journal = [json.loads(line) for line in (out_dir / "journal.jsonl").read_text().splitlines()]
    (stop,) = [e for e in journal if e["event"] == "interrupted"]
    assert len(stop["in_flight"]) <= 1  # one worker: at most one cell in flight is lost

    resumed = subprocess.run([sys.executable, str(tmp_path / "resume.py"),
                              str(tmp_path / "c.toml"), str(out_dir), str(tmp_path / "ex")],
                             env=env, capture_output=True, timeout=120, check=True)
    second = json.loads(resumed.stdout)
    assert second == {"interrupted": False, "ok": 6 - len(done_before),
                      "skipped": len(done_before)}
    # nothing lost: all six cells; nothing finished re-run: their files are untouched and the
    # resumed run executed exactly the missing seeds, once each
    after = {p.name: p.read_bytes() for p in (out_dir / "cells").glob("*.json")}
    assert len(after) == 6
    assert all(after[name] == data for name, data in done_before.items())
    seeds_run = sorted(int(line.split()[1])
                       for line in (tmp_path / "ex").read_text().splitlines())
    seeds_done_before = {json.loads(d)["seed"] for d in done_before.values()}
    assert seeds_run == sorted(set(range(6)) - seeds_done_before)


def test_sigterm_to_the_command_stops_it_like_ctrl_c_and_leaves_no_worker_running(tmp_path):
    # GIVEN a campaign running from the CLI in its own process group
    cli, env, out_dir = _six_cell_cli(tmp_path)
    proc = subprocess.Popen(cli, env=env, stderr=subprocess.PIPE, start_new_session=True)
    try:
        _wait_for(lambda: len(list((out_dir / "cells").glob("*.json"))) >= 1, 120,
                  "a finished cell")
        # WHEN only the command's own process gets SIGTERM (kill PID, a service manager)
        proc.send_signal(signal.SIGTERM)
        _, stderr = proc.communicate(timeout=60)

        # THEN it ends as an interrupted campaign, resumable, and its worker pool is gone too
        def group_gone() -> bool:
            try:
                os.killpg(proc.pid, 0)
            except ProcessLookupError:
                return True
            return False

        _wait_for(group_gone, 30, "the campaign's workers to exit")
    finally:
        if proc.poll() is None or not group_gone():
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 1, stderr.decode()
    assert b"continue with --resume" in stderr
    journal = [json.loads(line) for line in (out_dir / "journal.jsonl").read_text().splitlines()]
    assert [e for e in journal if e["event"] == "interrupted"]
