"""The rate check: its pure search and verdict, and `bench --check-rate` on injected flights.

No test here flies in real time except the one marked slow, which checks only structure.
"""

from __future__ import annotations

import json
from typing import Any

import pytest

from pmpc_offboard.bench.rate_check import (
    RateCheckConfig,
    choose_rate,
    next_rate,
    run_passes,
    run_rate_check,
)
from pmpc_offboard.cli import build_parser, main
from pmpc_offboard.commands import rate_check as rate_cmd
from pmpc_offboard.commands.bench import load_of
from pmpc_offboard.commands.exit_codes import EXIT_FAILURE, EXIT_OK, EXIT_USAGE
from pmpc_offboard.errors import ConfigError

LADDER = (25.0, 50.0, 75.0, 100.0)


def row(rate: float, frac: float | None, outcome: str = "completed") -> dict[str, Any]:
    """A loop-benchmark result row with the fields the rate check reads."""
    ticks = int(rate * 30)
    return {"rate_hz": rate, "outcome": outcome, "ticks": ticks,
            "deadline_miss_fraction": frac,
            "deadline_misses": None if frac is None else round(frac * ticks),
            "tick_latency_ms": {"p50": 4.0, "p99": 9.0, "max": 12.0},
            "step_time_ms": {"p50": 5.0, "p99": 7.5, "max": 9.0},
            "step_margin": {"checked": True, "margin": 2.5, "high_percentile": 90.0,
                            "step_high_ms": 8.0}}


class FakeMachine:
    """Flights whose miss fraction is a function of the rate and of the run at that rate."""

    def __init__(self, fractions: dict[tuple[float, int], float]) -> None:
        self.fractions = fractions
        self.flown: list[float] = []

    def __call__(self, rate: float) -> dict[str, Any]:
        self.flown.append(rate)
        n = self.flown.count(rate)
        return row(rate, self.fractions.get((rate, n), self.fractions.get((rate, 1), 0.0)))


def search(ladder, fractions, confirm=True):
    runs: list[dict[str, Any]] = []
    while (r := next_rate(ladder, runs, confirm=confirm)) is not None:
        assert len(runs) < 2 * len(ladder), "the search must end"
        n = 1 + sum(x["rate_hz"] == r for x in runs)
        runs.append(row(r, fractions.get((r, n), fractions.get((r, 1), 0.0))))
    return runs


# -- the decision --------------------------------------------------------------------------
def test_a_flight_passes_only_if_it_completed_below_the_miss_limit():
    assert run_passes(row(50, 0.0049))[0]
    assert not run_passes(row(50, 0.005))[0]  # "under 0.5 %": the limit itself fails
    assert not run_passes(row(50, None))[0]
    ok, why = run_passes(row(50, 0.0, outcome="aborted"))
    assert not ok and "aborted" in why


def test_the_search_climbs_until_a_rate_fails_then_confirms_the_highest_passing_rate():
    runs = search(LADDER, {(75.0, 1): 0.02})
    assert [r["rate_hz"] for r in runs] == [25, 50, 75, 50]  # 100 Hz is never flown
    v = choose_rate(LADDER, runs)
    assert v["max_rate_hz"] == 50 and not v["lowest_fails"] and not v["top_of_ladder"]


def test_a_confirmation_that_fails_moves_the_verdict_one_rung_down_and_confirms_that():
    runs = search(LADDER, {(75.0, 1): 0.02, (50.0, 2): 0.01})
    assert [r["rate_hz"] for r in runs] == [25, 50, 75, 50, 25]
    assert choose_rate(LADDER, runs)["max_rate_hz"] == 25


def test_when_even_the_lowest_rate_fails_there_is_no_rate_and_the_verdict_says_so():
    runs = search(LADDER, {(25.0, 1): 0.05})
    assert [r["rate_hz"] for r in runs] == [25]
    v = choose_rate(LADDER, runs)
    assert v["max_rate_hz"] is None and v["lowest_fails"] and "even 25 Hz" in v["text"]


def test_the_top_of_the_ladder_passing_is_flagged_and_without_confirm_each_rate_flies_once():
    runs = search((100.0, 50.0), {}, confirm=False)  # an unsorted ladder is climbed in order
    assert [r["rate_hz"] for r in runs] == [50, 100]
    v = choose_rate((100.0, 50.0), runs)
    assert v["max_rate_hz"] == 100 and v["top_of_ladder"] and "not tried" in v["text"]


def test_a_rate_passes_only_if_every_flight_at_it_passed():
    runs = [row(25, 0.0), row(50, 0.0), row(50, 0.02)]
    v = choose_rate(LADDER, runs)
    assert v["max_rate_hz"] == 25
    per = {p["rate_hz"]: p for p in v["per_rate"]}
    assert per[50]["flights"] == 2 and not per[50]["passed"]
    assert per[50]["worst_miss_fraction"] == 0.02


@pytest.mark.parametrize("kw, word", [({"ladder_hz": ()}, "at least one"),
                                      ({"ladder_hz": (0.5,)}, "[1, 250]"),
                                      ({"ladder_hz": (50.0, 50.0)}, "repeat"),
                                      ({"duration_s": 0.0}, "duration"),
                                      ({"miss_limit": 1.5}, "miss limit"),
                                      ({"load": "heavy"}, "load")])
def test_a_bad_configuration_is_a_config_error_naming_it(kw, word):
    with pytest.raises(ConfigError, match=word.replace("[", r"\[").replace("]", r"\]")):
        RateCheckConfig(**kw)


def test_run_rate_check_flies_the_search_and_reports_every_flight_and_the_machine():
    fake = FakeMachine({(75.0, 1): 0.03})
    seen: list[tuple[str, float]] = []
    res = run_rate_check(RateCheckConfig(ladder_hz=LADDER, duration_s=1.0), fly_rate=fake,
                         observer=lambda ev, d: seen.append((ev, d["rate_hz"])))
    assert fake.flown == [25, 50, 75, 50]
    assert [(r["rate_hz"], r["run"], r["passed"]) for r in res["runs"]] == [
        (25, 1, True), (50, 1, True), (75, 1, False), (50, 2, True)]
    assert seen[:2] == [("flying", 25), ("flown", 25)] and len(seen) == 8
    assert res["verdict"]["max_rate_hz"] == 50 and res["load"] == {"condition": "idle"}
    assert "cores" in res["machine"] and "load_avg_before" in res


# -- the command line ------------------------------------------------------------------------
def parse(*argv: str):
    return build_parser().parse_args(["bench", "--check-rate", *argv])


def test_check_rate_options_parse_into_the_search_configuration():
    args = parse("--rates", "30,60", "--duration", "5", "--max-misses", "1", "--no-confirm",
                 "--one-core")
    cfg = rate_cmd.config_from_args(args, load_of(args))
    assert cfg == RateCheckConfig(ladder_hz=(30.0, 60.0), duration_s=5.0, miss_limit=0.01,
                                  confirm=False, load="one-core")
    with pytest.raises(ConfigError, match="--rates"):
        rate_cmd.parse_rates("50,fast")


@pytest.mark.parametrize("fractions, extra, code, best", [
    ({(75.0, 1): 0.02}, [], EXIT_OK, 50),
    ({(75.0, 1): 0.02}, ["--require-rate", "75"], EXIT_FAILURE, 50),
    ({(25.0, 1): 0.02}, [], EXIT_FAILURE, None),
])
def test_the_exit_code_says_whether_a_rate_passed(tmp_path, fractions, extra, code, best):
    args = parse("--rates", "25,50,75,100", "--out", str(tmp_path), *extra)
    assert rate_cmd.run(args, "idle", fly_rate=FakeMachine(fractions)) == code
    data = json.loads((tmp_path / "rate_check.json").read_text())
    assert data["verdict"]["max_rate_hz"] == best
    assert data["command"].startswith("pmpc-offboard")
    md = (tmp_path / "rate_check.md").read_text()
    assert "Verdict" in md and "load average" in md and md.count("| 25 |") == 1


def test_check_rate_with_suite_options_or_two_load_conditions_is_a_usage_error(capsys):
    assert main(["bench", "--check-rate", "--only", "loop"]) == EXIT_USAGE
    assert "--check-rate runs alone" in capsys.readouterr().err
    assert main(["bench", "--check-rate", "--load", "busy-core", "--one-core"]) == EXIT_USAGE
    assert main(["bench", "--check-rate", "--rates", "500"]) == EXIT_USAGE


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_the_real_rate_check_flies_the_loopback_and_writes_its_figures(tmp_path):
    # one rung, a short flight, no confirmation: only the structure is checked (the verdict
    # is this machine's, under whatever load it has)
    res = run_rate_check(RateCheckConfig(ladder_hz=(25.0,), duration_s=3.0, confirm=False))
    (r,) = res["runs"]
    assert r["outcome"] == "completed" and r["ticks"] > 0
    assert set(r["tick_latency_ms"]) == {"p50", "p99", "max"}
    assert r["step_margin"]["checked"] and r["step_margin"]["rate_hz"] == 25.0
    assert res["verdict"]["max_rate_hz"] in (None, 25.0)
