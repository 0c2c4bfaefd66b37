"""The benchmark suite: run the items, write ``bench.json`` and ``bench.md``.

Items (``--only`` names): ``step_time`` (1), ``tracking`` (2), ``learning`` (3), ``loop`` (4),
``scaling`` (5). ``quick=True`` runs each item on a tiny problem (seconds, for CI: it checks that
the benchmark code runs, not its numbers). Every result carries the machine and versions
(``machine.machine_info``) and the wall time each item took.
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from functools import partial
from pathlib import Path
from typing import Any, Final

import numpy as np

from pmpc_offboard.bench import learning, mpc_timing, scaling, tracking
from pmpc_offboard.bench.machine import machine_info, machine_line
from pmpc_offboard.errors import ConfigError

_LOG = logging.getLogger(__name__)

ITEMS: Final = ("step_time", "tracking", "learning", "loop", "scaling")

Progress = Callable[[str, float], None]


def parse_only(text: str | None) -> tuple[str, ...]:
    """Return the item names of a comma-separated ``--only`` value (None or '' = all)."""
    if not text:
        return ITEMS
    names = tuple(s.strip() for s in text.split(",") if s.strip())
    unknown = [n for n in names if n not in ITEMS]
    if unknown or not names:
        raise ConfigError(f"--only: unknown item(s) {unknown}; choose from {', '.join(ITEMS)}")
    return names


#: The quick (CI) scenario: the paper's dynamics change, but at 2 s instead of 10 s.
QUICK_SCENARIO: Final = {
    "name": "quick_change",
    "events": [
        {"type": "mass", "t_s": 2.0, "factor": 1.3},
        {"type": "rotor_efficiency", "t_s": 2.0, "rotor": 1, "efficiency": 0.85},
    ],
}

_MISSING_NOTE: Final = "not installed: pip install -e '.[bench]'"


def _step_time(quick: bool, progress: Progress | None,
               config: mpc_timing.StepTimeConfig | None = None) -> tuple[dict[str, Any], str]:
    solvers = mpc_timing.available_solvers()
    if config is not None:
        cfg = replace(config, solvers=tuple(s for s in config.solvers if s in solvers))
    elif quick:
        cfg = mpc_timing.StepTimeConfig(horizons=(10,), duration_s=0.6, solvers=solvers)
    else:
        cfg = mpc_timing.StepTimeConfig(solvers=solvers)
    r = mpc_timing.run_step_time_benchmark(cfg, progress=progress)
    missing = [s for s in mpc_timing.SOLVERS if s not in solvers]
    text = mpc_timing.markdown(r)
    if missing:
        r["skipped_solvers"] = {s: _MISSING_NOTE for s in missing}
        text += f"\nSkipped ({_MISSING_NOTE}): {', '.join(missing)}\n"
    return r, text


def _tracking(quick: bool, progress: Progress | None) -> tuple[dict[str, Any], str]:
    quick_set = ("pmpc", "px4_cascade", tracking.NMPC_NAME)
    controllers: tuple[str, ...] = (
        quick_set if quick else (*tracking.HARNESS_CONTROLLERS, tracking.NMPC_NAME))
    has_casadi = "casadi_ipopt" in mpc_timing.available_solvers()
    if not has_casadi:
        controllers = tuple(c for c in controllers if c != tracking.NMPC_NAME)
    cfg = (tracking.TrackingConfig(references=("helix",), duration_s=2.0, horizon=10,
                                   controllers=controllers)
           if quick else tracking.TrackingConfig(duration_s=16.0, controllers=controllers))
    r = tracking.run_tracking_benchmark(cfg, progress=progress)
    text = tracking.markdown(r)
    if not has_casadi:
        r["skipped_controllers"] = {tracking.NMPC_NAME: _MISSING_NOTE}
        text += f"\nSkipped ({_MISSING_NOTE}): {tracking.NMPC_NAME}\n"
    return r, text


def _learning(quick: bool, progress: Progress | None) -> tuple[dict[str, Any], str]:
    if quick:
        variants = learning.default_variants()
        cfg = learning.LearningBenchConfig(
            variants={k: variants[k] for k in ("lstsq_delta", "rls_delta")},
            scenario=QUICK_SCENARIO, duration_s=4.0, change_t_s=2.0, holdout_s=0.6,
            update_every=25, horizon=10, flight_horizon=5)
    else:
        cfg = learning.LearningBenchConfig(duration_s=30.0)
    r = learning.run_learning_benchmark(cfg, progress=progress)
    return r, learning.markdown(r)


def _scaling(quick: bool, progress: Progress | None) -> tuple[dict[str, Any], str]:
    cfg = (scaling.ScalingConfig(horizons=(5, 10), mpc_steps=8, pool_sizes=(100, 200),
                                 widths=(16,), methods=("lstsq", "rls"), repeats=1,
                                 width_pool_size=200, width_horizon=5)
           if quick else scaling.ScalingConfig())
    r = scaling.run_scaling_benchmark(cfg, progress=progress)
    return r, scaling.markdown(r)


def loop_markdown(rows: Sequence[dict[str, Any]]) -> str:
    """Return item 4 (``bench.loop`` results, one per rate) as a markdown table."""
    lines = ["| rate (Hz) | ticks | tick latency p50 / p99 / max (ms) | MPC step p50 / p99 (ms) "
             "| deadline misses | steps over budget | learner updates "
             "| RMSE full / post-change / post-disturbance (m) | outcome |",
             "|---|---|---|---|---|---|---|---|---|"]

    def f(v: Any) -> str:
        return "—" if v is None else f"{v:.2f}"

    for r in rows:
        lat = r.get("tick_latency_ms") or {}
        st = r.get("step_time_ms") or {}
        frac = r.get("deadline_miss_fraction")
        rmse = r.get("rmse_m") or {}
        lines.append(
            f"| {r.get('rate_hz'):g} | {r.get('ticks')} | {f(lat.get('p50'))} / "
            f"{f(lat.get('p99'))} / {f(lat.get('max'))} | {f(st.get('p50'))} / "
            f"{f(st.get('p99'))} | {r.get('deadline_misses')} "
            f"({'—' if frac is None else f'{100 * frac:.1f} %'}) | {r.get('step_overruns')} "
            f"| {r.get('learner_updates')} | {f(rmse.get('full'))} / "
            f"{f(rmse.get('post_change'))} / {f(rmse.get('post_disturbance'))} "
            f"| {r.get('outcome')} |")
    return "\n".join(lines) + "\n"


def _loop(quick: bool, progress: Progress | None, load: str = "idle"
          ) -> tuple[dict[str, Any], str]:
    from pmpc_offboard.bench.loop import run as run_loop  # imports the daemon: only when run

    rates = [50.0] if quick else [50.0, 100.0]
    duration_s = 1.0 if quick else 15.0
    if progress is not None:
        progress("loop (real time)", 0.0)
    rows = list(run_loop(rates, duration_s, True, load=load))
    if progress is not None:
        progress("loop (real time)", 1.0)
    text = ("Real-time loopback: the simulator in its own process (paper scenario, its clock "
            "started with the tracking), the daemon over UDP with the parallel MPC in its "
            "controller process and the learner training in its worker thread; "
            f"{duration_s:g} s tracking per rate; load condition: {load}.\n\n"
            + loop_markdown(rows))
    return {"rates_hz": rates, "duration_s": duration_s, "load": load, "results": rows}, text


_RUNNERS: Final[dict[str, Callable[[bool, Progress | None], tuple[dict[str, Any], str]]]] = {
    "step_time": _step_time,
    "tracking": _tracking,
    "learning": _learning,
    "loop": _loop,
    "scaling": _scaling,
}

_TITLES: Final = {
    "step_time": "1. MPC step time per solver interface (closed-loop flight, interleaved)",
    "tracking": "2. Tracking on the same plant",
    "learning": "3. Learning after a dynamics change",
    "loop": "4. Loop latency and deadline misses (loopback)",
    "scaling": "5. Scaling with horizon, pool size and network width",
}


def json_ready(o: Any) -> Any:
    """Return ``o`` JSON-ready (NaN/inf -> None, numpy scalars -> Python)."""
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, dict):
        return {str(k): json_ready(v) for k, v in o.items()}
    if isinstance(o, list | tuple):
        return [json_ready(v) for v in o]
    if isinstance(o, np.generic):
        return json_ready(o.item())
    return o


def run_suite(
    out_dir: Path,
    *,
    quick: bool = False,
    only: Sequence[str] = ITEMS,
    progress: Progress | None = None,
    clock: Callable[[], float] = time.perf_counter,
    step_time: mpc_timing.StepTimeConfig | None = None,
    loop_load: str = "idle",
) -> dict[str, Any]:
    """Run the chosen items, write ``out_dir/bench.json`` and ``out_dir/bench.md``; return the data.

    ``step_time``: item 1's configuration (horizons, interface, ...) instead of the default
    (its solvers are reduced to the installed ones). ``loop_load``: the loop item's load
    condition (``load.LOAD_CONDITIONS``: idle, busy-core, one-core).

    An item that raises is recorded as ``{"error": ...}`` and the others still run; the caller
    decides the exit code from ``result['errors']``.
    """
    unknown = [n for n in only if n not in ITEMS]
    if unknown:
        raise ConfigError(f"only: unknown item(s) {unknown}; choose from {', '.join(ITEMS)}")
    out_dir.mkdir(parents=True, exist_ok=True)
    info = machine_info()
    result: dict[str, Any] = {"quick": quick, "machine": info, "items": {}, "errors": {},
                              "wall_time_s": {}}
    sections: list[str] = []
    t_all = clock()
    for name in ITEMS:
        if name not in only:
            continue
        t0 = clock()
        try:
            runner = _RUNNERS[name]
            if name == "step_time" and step_time is not None:
                runner = partial(_step_time, config=step_time)
            elif name == "loop" and loop_load != "idle":
                runner = partial(_loop, load=loop_load)
            data, text = runner(quick, progress)
        except Exception as exc:  # one broken item must not hide the others' numbers
            _LOG.exception("bench item %s failed", name)
            data, text = {"error": f"{type(exc).__name__}: {exc}"}, f"failed: {exc}\n"
            result["errors"][name] = data["error"]
        result["wall_time_s"][name] = clock() - t0
        result["items"][name] = data
        sections.append(f"## {_TITLES[name]}\n\n{text}\n_wall time {clock() - t0:.1f} s_\n")
    result["wall_time_s"]["total"] = clock() - t_all
    md = [
        "# pmpc-offboard benchmarks",
        "",
        f"Machine: {machine_line(info)}",
        f"Mode: {'quick (CI: checks the code runs; numbers not meaningful)' if quick else 'full'};"
        f" total wall time {result['wall_time_s']['total']:.1f} s.",
        "Ratios are solver time / product (Clarabel LTV-MPC) time measured in the same run.",
        "",
        *sections,
    ]
    (out_dir / "bench.md").write_text("\n".join(md))
    (out_dir / "bench.json").write_text(json.dumps(json_ready(result), indent=2) + "\n")
    return result
