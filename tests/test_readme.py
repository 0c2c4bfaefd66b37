"""The README agrees with CI and with the committed results: commands, tables, figures."""

from __future__ import annotations

import json
import pathlib
import re
from collections.abc import Callable

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
RESULTS = ROOT / "docs" / "results"


def _readme() -> str:
    return (ROOT / "README.md").read_text()


def _section(text: str, title: str) -> str:
    """Return the body of the README's ``## title`` section."""
    return text.split(f"\n## {title}\n", 1)[1].split("\n## ", 1)[0]


def _quick_start_commands(text: str) -> list[str]:
    return re.findall(r"```\n(.+?)\n```", _section(text, "Quick start"))


def _table(body: str, after: str) -> list[list[str]]:
    """Return the rows (header first, separator dropped) of the first table after ``after``."""
    lines = body.split(after, 1)[1].splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("|"))
    rows = []
    for line in lines[start:]:
        if not line.startswith("|"):
            break
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if not all(set(c) <= set("-: ") for c in cells):
            rows.append(cells)
    return rows


def _load(rel: str) -> dict:
    return json.loads((ROOT / rel).read_text())


# -- the quick start is what CI runs ---------------------------------------------------------


def test_quick_start_has_exactly_two_commands():
    cmds = _quick_start_commands(_readme())
    assert len(cmds) == 2
    assert "pmpc-offboard demo" in cmds[0]
    assert "pytest" in cmds[1]


def test_the_main_job_installs_no_torch():
    main = _quick_start_commands(_readme())[0]
    assert "torch" not in main and "mlp" not in main
    assert "pip install -e ." in main


def test_the_test_command_installs_the_cpu_torch_first_then_lints_then_tests():
    cmd = _quick_start_commands(_readme())[1]
    steps = [s.strip() for s in cmd.split("&&")]
    install_torch = steps.index("pip install torch==2.13.0")
    install_project = steps.index("pip install -e '.[test,bench,dev,mlp]'")
    assert install_torch < install_project < steps.index("ruff check .")
    assert steps.index("ruff check .") < steps.index("mypy") < steps.index("python -m pytest")


def test_ci_runs_the_readme_test_command_verbatim():
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    assert _quick_start_commands(_readme())[1] in ci


def test_the_readme_and_the_error_message_give_the_same_mlp_install_steps():
    from pmpc_offboard.algorithm.optional_torch import MLP_NEEDS_TORCH

    text = _readme()
    for step in ("pip install torch==2.13.0", "pip install -e '.[mlp]'",
                 "https://download.pytorch.org/whl/cpu"):
        assert step in text and step in MLP_NEEDS_TORCH, step


# -- the headline table and its conclusions match docs/results -------------------------------

#: column header of the headline table -> the campaign metric of its cells
WINDOWS = {"pre-change": "rmse_m.pre_change", "change 10–12 s": "rmse_m.change_transient",
           "post-change": "rmse_m.post_change", "post-disturbance": "rmse_m.post_disturbance",
           "full": "rmse_m.full"}
HEADLINE_CONTROLLERS = ("pmpc", "nominal_mpc", "frozen_nn_mpc", "oracle_mpc", "px4_cascade")
HEADLINE_CAMPAIGN = "docs/results/campaign/paper_grid/campaign.json"


def _number(cell: str) -> str:
    return cell.replace("**", "").strip()


def _condition(report: dict, **values: str) -> dict:
    """Return the campaign report's condition whose swept values are ``values``."""
    return next(c for c in report["conditions"] if c["values"] == values)


def headline_rows(report: dict) -> list[list[str]]:
    """Return the headline table's rows (helix, attitude interface) from a campaign report."""
    cond = _condition(report, trajectory="helix", interface="attitude")
    rows = []
    for name in HEADLINE_CONTROLLERS:
        ctl = cond["controllers"][name]
        cells = [f"{ctl['metrics'][m]['mean']:.3f} ± {ctl['metrics'][m]['sd']:.3f}"
                 for m in WINDOWS.values()]
        rows.append([name, *cells, f"{ctl['cells']['diverged']} of {ctl['cells']['ok']}"])
    return rows


def post_change_ratio(report: dict, interface: str) -> float:
    """Return the median paired post-change ratio PMPC / nominal MPC on the helix."""
    cond = _condition(report, trajectory="helix", interface=interface)
    (r,) = [r for r in cond["ratios"] if r["controller"] == "pmpc"
            and r["reference"] == "nominal_mpc" and r["metric"] == "rmse_m.post_change"]
    return float(r["stats"]["median"])


def check_headline_table(text: str) -> None:
    """Raise AssertionError unless every cell of the Results table is its campaign figure."""
    body = _section(text, "Results")
    source = re.search(r"source:\s*\[[^]]*\]\((docs/results/campaign/[^)]+/campaign\.json)\)",
                       body)
    assert source and source.group(1) == HEADLINE_CAMPAIGN, "the Results section's source"
    report = _load(source.group(1))
    assert report["cells"]["pending"] == 0 and report["cells"]["failed"] == 0
    header, *rows = _table(body, "headline table")
    assert header == ["controller", *WINDOWS, "diverged"], header
    assert [[_number(c) for c in row] for row in rows] == headline_rows(report)


def check_headline_conclusions(text: str) -> None:
    """Raise AssertionError unless the three conclusions' figures follow from the result files."""
    body = _section(text, "Results")
    report = _load(HEADLINE_CAMPAIGN)
    assert f"a median {post_change_ratio(report, 'attitude'):.2f}x the nominal MPC's" in body
    assert f"({post_change_ratio(report, 'torque'):.2f}x with the" in body
    verdict = _load("docs/results/learner_safety/campaign/summary.json")["verdict"]
    cells = _load("docs/results/learner_safety/campaign/summary.json")["cells"].values()
    assert f"{verdict['runs_within_1_05']} of {verdict['runs']} paired runs" in body
    worst = max(c["worst_ratio"] for c in cells)
    assert f"(worst {worst:.2f}x)" in body
    assert f"within {round((worst - 1.0) * 100)} %" in body
    assert not verdict["cells_with_pmpc_lower_than_nominal_minus_0_1_m"]
    assert "none comes more than 0.1 m closer to the ground" in body
    settings = _load("docs/results/paper_method/summary.json")["settings"].values()
    runs = [s["pmpc_paper"] for s in settings]
    n_runs = sum(len(r["diverged_at_s"]) for r in runs)
    assert sum(r["diverged"] for r in runs) == n_runs  # every run diverged: "all N runs"
    first_fit_s = 5.0  # the pool of 250 transitions at 50 Hz is full, Alg. 1 trains
    after = [t - first_fit_s for r in runs for t in r["diverged_at_s"]]
    assert f"{min(after):.1f}–{max(after):.1f} s after its" in body
    assert f"in all {n_runs} runs" in body


def _bench_mpc(d: dict) -> list[str]:
    return [f"{d['total_ms_p50']:.2f} ms", f"{d['total_ms_p99']:.2f} ms"]


def _bench_loop(d: dict) -> list[str]:
    r = next(r for r in d["results"] if r["rate_hz"] == 50 and r["controller_process"])
    lat = r["tick_latency_ms"]
    return [f"{lat['p50']:.2f} ms", f"{lat['p99']:.2f} ms", str(r["deadline_misses"])]


def _regex(pattern: str) -> Callable[[str], list[str]]:
    def read(text: str) -> list[str]:
        m = re.search(pattern, text)
        assert m, pattern
        return [g for g in m.groups()]
    return read


#: source file -> the bold figures its README row must show, in order
PERF_SOURCES: dict[str, Callable[[str], list[str]]] = {
    "bench_sim.txt": lambda t: [f"{x}x" if i == 0 else f"{x} s" for i, x in enumerate(
        _regex(r"wall ([\d.]+) s \(([\d.]+)x real time")(t)[::-1])],
    "bench_mpc_wall.txt": lambda t: _bench_mpc(json.loads(t)),
    "bench_vehicle.txt": lambda t: [f"{x} %" if i == 0 else x for i, x in enumerate(
        _regex(r"speed 1 +cpu +([\d.]+) % of a core.*telemetry +(\d+) msg/s")(t))],
    "bench_loop.txt": lambda t: _bench_loop(json.loads(t)),
    "bench_replay.txt": lambda t: [str(min(xs)), str(max(xs))] if (xs := [
        int(m) for m in re.findall(r"^\S+\s+(?:ulog|tlog|csv)\s.*\s(\d+)\s*$", t, re.M)]) else [],
}


def check_performance_table(text: str) -> None:
    """Raise AssertionError unless every bold figure of the Performance table is its source's."""
    header, *rows = _table(_section(text, "Performance"), "performance table")
    assert header[-1] == "source" and header[1] == "figure", header
    assert len(rows) == 5
    for row in rows:
        link = re.search(r"\((docs/results/perf/([^)]+))\)", row[-1])
        assert link, row
        expected = PERF_SOURCES[link.group(2)]((ROOT / link.group(1)).read_text())
        shown = re.findall(r"\*\*([^*]+)\*\*", row[1])
        assert shown == expected, (row[0], shown, expected)
        assert row[3].startswith("`") and row[3].endswith("`"), row  # the command


@pytest.mark.parametrize("check", [check_headline_table, check_headline_conclusions,
                                   check_performance_table])
def test_the_readme_figures_are_the_committed_results(check):
    check(_readme())


@pytest.mark.parametrize(("check", "figure"), [
    (check_headline_table, "| pmpc | 0.013 ± 0.006 | 0.074 ± 0.011 | **0.040 ± 0.006** |"),
    (check_headline_conclusions, "a median 0.51x the nominal MPC's"),
    (check_headline_conclusions, "234 of 240 paired runs"),
    (check_performance_table, "p99 **9.14 ms**"),
])
def test_a_changed_figure_fails_the_check(check, figure):
    text = _readme()
    assert figure in text
    changed = re.sub(r"(\d)(?=[^\d]*$)", lambda m: str((int(m.group(1)) + 1) % 10), figure)
    with pytest.raises(AssertionError):
        check(text.replace(figure, changed))


def test_the_readme_toml_is_a_valid_flight_config():
    import tomllib

    from pmpc_offboard.service.controller_setup import (
        build_nominal,
        build_pmpc_config,
        build_reference,
    )
    from pmpc_offboard.service.flight_config import FlightConfig

    body = _section(_readme(), "Flying PX4 SITL or a real vehicle")
    table = tomllib.loads(re.search(r"```toml\n(.+?)\n```", body, re.S).group(1))
    cfg = FlightConfig.from_dict(table["fly"])  # a bad key or value is a ConfigError
    assert cfg.trajectory == "circle" and cfg.duration_s == 30.0
    assert build_pmpc_config(cfg, is_simulator=False).pool_capacity == 250
    build_nominal(cfg, is_simulator=False)  # [fly.vehicle] holds QuadrotorParams fields
    build_reference(cfg)
