"""Rate check: the highest control rate this computer flies with deadline misses under 0.5 %.

It flies the loop benchmark's real-time loopback (``loop.bench_loop``: the simulator in its own
process, the daemon over UDP, the parallel MPC in its controller process, the learner training)
at rates of a ladder (default 25, 50, 75, 100, 150, 200 Hz), each for ``duration_s`` of
tracking, under one load condition (``load.py``) held for all the flights.

The search (:func:`next_rate`) climbs the ladder from its lowest rate and stops at the first
rate that fails; with ``confirm`` the highest rate that passed is flown a second time, and a
rate passes only if every flight at it did (a confirmation that fails moves the verdict one
rung down, and that rung is confirmed in turn). A flight passes when it completed and missed
fewer than ``miss_limit`` of its tick boundaries (``deadline_miss_fraction``, the benchmark's
definition: late ticks and boundaries lost while a step ran, over every boundary of the
flight). The decision (:func:`next_rate`, :func:`choose_rate`) is pure: it only reads the
results, so it is tested without flying; the flights are one injected function.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Final

from pmpc_offboard.bench.load import LOAD_CONDITIONS, load_condition
from pmpc_offboard.bench.machine import machine_info, machine_line
from pmpc_offboard.errors import ConfigError

log = logging.getLogger(__name__)

#: [Hz] the default ladder of candidate rates
DEFAULT_LADDER_HZ: Final = (25.0, 50.0, 75.0, 100.0, 150.0, 200.0)
#: the largest fraction of missed tick boundaries a rate may have and pass
MISS_LIMIT: Final = 0.005
#: [s] default tracking time per flight
DEFAULT_DURATION_S: Final = 20.0

#: one flight: rate [Hz] -> the loop benchmark's result row (``loop.bench_loop``)
FlyRate = Callable[[float], dict[str, Any]]
#: live status: (event, data) with event "flying" ({"rate_hz", "run"}) or "flown" (the run)
Observer = Callable[[str, dict[str, Any]], None]


@dataclass(frozen=True)
class RateCheckConfig:
    """What the rate check flies: the ladder [Hz], the time per flight [s], the pass limit."""

    ladder_hz: tuple[float, ...] = DEFAULT_LADDER_HZ
    duration_s: float = DEFAULT_DURATION_S
    #: a flight passes with a deadline-miss fraction below this
    miss_limit: float = MISS_LIMIT
    #: fly the highest passing rate a second time before it is the verdict
    confirm: bool = True
    #: ``load.LOAD_CONDITIONS``: idle, busy-core, one-core
    load: str = "idle"

    def __post_init__(self) -> None:
        if not self.ladder_hz:
            raise ConfigError("rate check: give at least one rate")
        bad = [r for r in self.ladder_hz if not (math.isfinite(r) and 1.0 <= r <= 250.0)]
        if bad:
            raise ConfigError(f"rate check: rates must be in [1, 250] Hz (the daemon's "
                              f"rate_hz range), got {bad}")
        if len(set(self.ladder_hz)) != len(self.ladder_hz):
            raise ConfigError(f"rate check: rates repeat in {list(self.ladder_hz)}")
        if not (math.isfinite(self.duration_s) and self.duration_s > 0):
            raise ConfigError(f"rate check: duration must be > 0 s, got {self.duration_s}")
        if not 0.0 < self.miss_limit < 1.0:
            raise ConfigError(f"rate check: miss limit must be in (0, 1), got {self.miss_limit}")
        if self.load not in LOAD_CONDITIONS:
            raise ConfigError(f"rate check: load must be one of {', '.join(LOAD_CONDITIONS)}, "
                              f"got {self.load!r}")


# -- the decision (pure) -------------------------------------------------------------------
def run_passes(row: dict[str, Any], miss_limit: float = MISS_LIMIT) -> tuple[bool, str]:
    """Return (passed, why) of one flight's result row."""
    outcome = str(row.get("outcome"))
    if outcome != "completed":
        return False, f"outcome {outcome}: {row.get('reason') or 'the flight did not complete'}"
    frac = row.get("deadline_miss_fraction")
    if frac is None or not math.isfinite(float(frac)):
        return False, "no ticks counted"
    if float(frac) >= miss_limit:
        return False, f"misses {100 * float(frac):.2f} % >= {100 * miss_limit:g} %"
    return True, f"misses {100 * float(frac):.2f} % < {100 * miss_limit:g} %"


def rate_passes(runs: Sequence[dict[str, Any]], miss_limit: float = MISS_LIMIT
                ) -> dict[float, bool]:
    """Return {rate: every flight at it passed} over the rates flown."""
    out: dict[float, bool] = {}
    for r in runs:
        rate = float(r["rate_hz"])
        out[rate] = out.get(rate, True) and run_passes(r, miss_limit)[0]
    return out


def _best(passes: dict[float, bool]) -> float | None:
    """Return the highest passing rate below every failing one (None: none passes)."""
    ceiling = min((r for r, ok in passes.items() if not ok), default=math.inf)
    below = [r for r, ok in passes.items() if ok and r < ceiling]
    return max(below) if below else None


def next_rate(
    ladder_hz: Sequence[float], runs: Sequence[dict[str, Any]],
    miss_limit: float = MISS_LIMIT, confirm: bool = True,
) -> float | None:
    """Return the rate to fly next given the flights so far, or None when the check is done.

    Climb: the lowest rate of the ladder not flown yet, while no rate has failed. Then, with
    ``confirm``, the highest passing rate (below every failing one) once more if it was
    flown only once.
    """
    passes = rate_passes(runs, miss_limit)
    if all(passes.values()):
        for rate in sorted(float(r) for r in ladder_hz):
            if rate not in passes:
                return rate
    if not confirm:
        return None
    best = _best(passes)
    if best is not None and sum(float(r["rate_hz"]) == best for r in runs) < 2:
        return best
    return None


def choose_rate(
    ladder_hz: Sequence[float], runs: Sequence[dict[str, Any]], miss_limit: float = MISS_LIMIT
) -> dict[str, Any]:
    """Return the verdict: the highest rate whose flights all passed, and how it was reached.

    ``max_rate_hz`` None: no rate passed (``lowest_fails``: the lowest rate of the ladder was
    flown and failed). ``top_of_ladder``: the highest rate of the ladder passed, so the
    computer may hold more than the ladder asked.
    """
    passes = rate_passes(runs, miss_limit)
    best = _best(passes)
    lowest = min(float(r) for r in ladder_hz)
    per_rate = []
    for rate in sorted(passes):
        rows = [r for r in runs if float(r["rate_hz"]) == rate]
        fracs = [r.get("deadline_miss_fraction") for r in rows]
        per_rate.append({
            "rate_hz": rate, "flights": len(rows), "passed": passes[rate],
            "worst_miss_fraction": max((f for f in fracs if f is not None), default=None),
            "why": [run_passes(r, miss_limit)[1] for r in rows],
        })
    lowest_fails = passes.get(lowest) is False
    top = best is not None and best == max(float(r) for r in ladder_hz)
    if best is None:
        text = (f"no rate passed: even {lowest:g} Hz missed >= {100 * miss_limit:g} % of its "
                "ticks" if lowest_fails else "no rate passed")
    else:
        text = f"highest rate with misses < {100 * miss_limit:g} %: {best:g} Hz"
        if top:
            text += " (the top of the ladder: higher rates were not tried)"
    return {"max_rate_hz": best, "lowest_fails": lowest_fails, "top_of_ladder": top,
            "miss_limit": miss_limit, "per_rate": per_rate, "text": text}


# -- the measuring ---------------------------------------------------------------------------
def loopback_flight(duration_s: float, keep_dir: Path | None = None) -> FlyRate:
    """Return the real flight of one rate: ``loop.bench_loop`` for ``duration_s`` of tracking.

    ``keep_dir``: keep every flight's directory under it (``<rate>hz_run<n>``); None: temporary.
    """
    from pmpc_offboard.bench.loop import bench_loop  # imports the daemon: only when flown

    count: dict[float, int] = {}

    def fly(rate_hz: float) -> dict[str, Any]:
        count[rate_hz] = count.get(rate_hz, 0) + 1
        out = (None if keep_dir is None
               else Path(keep_dir) / f"{rate_hz:g}hz_run{count[rate_hz]}")
        return asyncio.run(bench_loop(rate_hz, duration_s, out_dir=out))

    return fly


def _load_avg() -> list[float] | None:
    try:
        return [round(v, 2) for v in os.getloadavg()]
    except OSError:
        return None


def run_rate_check(
    cfg: RateCheckConfig,
    *,
    fly_rate: FlyRate | None = None,
    observer: Observer | None = None,
    keep_dir: Path | None = None,
    clock: Callable[[], float] = time.monotonic,
) -> dict[str, Any]:
    """Fly the search under ``cfg.load``; return every flight, the verdict and the machine.

    ``fly_rate``: the flight of one rate (default :func:`loopback_flight`); ``observer``: live
    status (see ``Observer``). The load average is read before and after the flights.
    """
    fly = fly_rate or loopback_flight(cfg.duration_s, keep_dir)
    runs: list[dict[str, Any]] = []
    t0 = clock()
    load_before = _load_avg()
    with load_condition(cfg.load) as load_info:
        while (rate := next_rate(cfg.ladder_hz, runs, cfg.miss_limit, cfg.confirm)) is not None:
            n = 1 + sum(float(r["rate_hz"]) == rate for r in runs)
            if observer is not None:
                observer("flying", {"rate_hz": rate, "run": n})
            row = {**fly(rate), "rate_hz": rate, "run": n}
            row["passed"], row["why"] = run_passes(row, cfg.miss_limit)
            runs.append(row)
            log.info("rate check: %g Hz run %d: %s", rate, n, row["why"])
            if observer is not None:
                observer("flown", row)
    return {
        "config": asdict(cfg),
        "load": load_info,
        "machine": machine_info(),
        "load_avg_before": load_before,
        "load_avg_after": _load_avg(),
        "runs": runs,
        "verdict": choose_rate(cfg.ladder_hz, runs, cfg.miss_limit),
        "wall_time_s": clock() - t0,
    }


def _f(v: Any, digits: int = 2) -> str:
    return "—" if v is None else f"{float(v):.{digits}f}"


def markdown(result: dict[str, Any]) -> str:
    """Return the rate check as markdown: the command, machine, load, one row per flight."""
    cfg = result["config"]
    lines = [
        "# Rate check",
        "",
        f"Command: `{result.get('command', 'run_rate_check')}`",
        "",
        f"Machine: {machine_line(result['machine'])}",
        f"Load condition: {result['load'].get('condition')}; load average (1, 5, 15 min) "
        f"before {result['load_avg_before']}, after {result['load_avg_after']}.",
        f"Ladder {', '.join(f'{r:g}' for r in cfg['ladder_hz'])} Hz, {cfg['duration_s']:g} s "
        f"tracking per flight (real-time loopback, paper scenario, learner training), "
        f"pass: misses < {100 * cfg['miss_limit']:g} %"
        f"{', the best rate confirmed by a second flight' if cfg['confirm'] else ''}; "
        f"wall time {result['wall_time_s']:.0f} s.",
        "",
        f"**Verdict: {result['verdict']['text']}.**",
        "",
        "| rate (Hz) | run | ticks | misses | tick latency p50 / p99 (ms) "
        "| MPC step p50 / p99 (ms) | start-up margin | outcome | verdict |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in result["runs"]:
        lat = r.get("tick_latency_ms") or {}
        st = r.get("step_time_ms") or {}
        frac = r.get("deadline_miss_fraction")
        sm = r.get("step_margin") or {}
        cpu = ("" if sm.get("step_cpu_p50_ms") is None
               else f", CPU p50 {_f(sm.get('step_cpu_p50_ms'))} ms")
        margin = (f"{_f(sm.get('margin'))}x (p{sm.get('high_percentile'):g} "
                  f"{_f(sm.get('step_high_ms'))} ms{cpu})" if sm.get("checked") else "—")
        lines.append(
            f"| {r['rate_hz']:g} | {r['run']} | {r.get('ticks')} | {r.get('deadline_misses')} "
            f"({'—' if frac is None else f'{100 * frac:.2f} %'}) | {_f(lat.get('p50'))} / "
            f"{_f(lat.get('p99'))} | {_f(st.get('p50'))} / {_f(st.get('p99'))} | {margin} "
            f"| {r.get('outcome')} | {'pass' if r['passed'] else 'fail'} |")
    return "\n".join(lines) + "\n"


def write_outputs(result: dict[str, Any], out_dir: Path) -> None:
    """Write ``out_dir/rate_check.json`` (every figure) and ``out_dir/rate_check.md``."""
    from pmpc_offboard.bench.suite import json_ready

    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "rate_check.json").write_text(json.dumps(json_ready(result), indent=2) + "\n")
    (out_dir / "rate_check.md").write_text(markdown(result))


__all__ = ["DEFAULT_DURATION_S", "DEFAULT_LADDER_HZ", "MISS_LIMIT", "RateCheckConfig",
           "choose_rate", "loopback_flight", "markdown", "next_rate", "rate_passes",
           "run_passes", "run_rate_check", "write_outputs"]
