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

#: column header of the headline table -> the ``rmse_m`` window of reproduce's summary.json
WINDOWS = {"pre-change": "pre_change", "change 10–12 s": "change_transient",
           "post-change": "post_change", "post-disturbance": "post_disturbance", "full": "full"}


def _number(cell: str) -> str:
    return cell.replace("**", "").strip()


def check_headline_table(text: str) -> None:
    """Raise AssertionError unless every cell of the Results table is its summary.json figure."""
    body = _section(text, "Results")
    source = re.search(r"source:\s*\[[^]]*\]\((docs/results/[^)]+/summary\.json)\)", body)
    assert source, "the Results section names no summary.json source"
    controllers = _load(source.group(1))["controllers"]
    header, *rows = _table(body, "headline table")
    assert header[0] == "controller" and set(header[1:]) <= set(WINDOWS), header
    assert {r[0] for r in rows} >= {"pmpc", "nominal_mpc", "frozen_nn_mpc", "oracle_mpc",
                                    "px4_cascade", "pmpc_paper"}
    for row in rows:
        run = controllers[row[0]]
        if run["diverged"]:
            assert row[1] == f"diverged at {run['diverged_at_s']:.2f} s", row
            continue
        assert len(row) == len(header), row
        for col, cell in zip(header[1:], row[1:], strict=True):
            assert _number(cell) == f"{run['rmse_m'][WINDOWS[col]]:.3f}", (row[0], col, cell)


def check_headline_conclusions(text: str) -> None:
    """Raise AssertionError unless the three conclusions' figures follow from the result files."""
    body = _section(text, "Results")
    att = _load("docs/results/reproduce_attitude/summary.json")["controllers"]
    tor = _load("docs/results/reproduce_torque/summary.json")["controllers"]
    post = "post_change"

    def ratio(runs: dict, a: str, b: str) -> float:
        return float(runs[a]["rmse_m"][post] / runs[b]["rmse_m"][post])

    assert f"at {ratio(att, 'pmpc', 'nominal_mpc'):.2f}x the nominal MPC's error" in body
    assert f"({ratio(tor, 'pmpc', 'nominal_mpc'):.2f}x with the" in body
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
    (check_headline_table, "| pmpc | 0.004 | 0.055 | **0.030** |"),
    (check_headline_conclusions, "0.53x the nominal MPC's error"),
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
