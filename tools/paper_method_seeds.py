"""The paper's method against the product's over seeds: ``python tools/paper_method_seeds.py``.

Runs ``reproduce`` (paper scenario, helix of eq. 27, 40 s) with ``pmpc_paper``,
``pmpc_paper_gated``, ``pmpc`` and ``nominal_mpc`` for each seed in each setting — attitude
interface on the full plant (the product), torque interface on the full plant, torque on the
paper's plant (eq. 1 only: the paper's own setting, literally) — and writes, in OUT (default
docs/results/paper_method):

- ``<setting>/seed_<k>/summary.json`` and ``results.md`` (figures for seed 0 only);
- ``summary.json`` and ``results.md``: per setting and controller, the post-change RMSE over the
  seeds, its ratio to the nominal MPC's on the same seed, how many runs diverged and when, the
  learned model's share of the ticks, and for the paper's learner how often the stop test (11)
  held, the bound (18), the conditioning of eq. (10) and its training error against predicting
  S_{k+1} = S_k.

``--seeds 0,1,2`` and ``--settings attitude,torque`` choose; ``--jobs 2`` runs two at a time
(one process each).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

SETTINGS: dict[str, dict[str, Any]] = {
    "attitude": {"interface": "attitude", "plant": "full"},
    "torque": {"interface": "torque", "plant": "full"},
    "torque_paper_plant": {"interface": "torque", "plant": "paper"},
}
CONTROLLERS = ("pmpc_paper", "pmpc_paper_gated", "pmpc", "nominal_mpc")


def run_one(setting: str, seed: int, out: str) -> dict[str, Any]:
    """Run one setting and seed; return its summary (also written under ``out``)."""
    import logging

    from pmpc_offboard.experiment.reproduce import ExperimentConfig, run_experiment

    logging.basicConfig(level=logging.WARNING)
    cfg = ExperimentConfig(controllers=CONTROLLERS, seed=seed, **SETTINGS[setting])
    path = Path(out) / setting / f"seed_{seed}"
    summary = run_experiment(cfg, path, figures=seed == 0, save_runs=False)
    print(f"{setting} seed {seed}: done", flush=True)
    return summary


def _num(v: Any) -> float | None:
    return float(v) if isinstance(v, int | float) and math.isfinite(v) else None


def aggregate(runs: dict[str, dict[int, dict[str, Any]]]) -> dict[str, Any]:
    """Return the per-setting, per-controller figures over the seeds of ``runs``.

    ``runs[setting][seed]`` is a ``reproduce`` summary.
    """
    out: dict[str, Any] = {}
    for setting, by_seed in runs.items():
        seeds = sorted(by_seed)
        block: dict[str, Any] = {"seeds": seeds}
        for c in CONTROLLERS:
            rows = [by_seed[s]["controllers"].get(c) for s in seeds]
            if any(r is None for r in rows):
                continue
            nominal = [by_seed[s]["controllers"]["nominal_mpc"]["rmse_m"].get("post_change")
                       for s in seeds]
            post = [_num(r["rmse_m"].get("post_change")) for r in rows]
            ratio = [p / n if p is not None and _num(n) else None
                     for p, n in zip(post, nominal, strict=True)]
            entry: dict[str, Any] = {
                "post_change_rmse_m": post,
                "post_change_vs_nominal": ratio,
                "post_change_vs_nominal_mean": _mean(ratio),
                "diverged": sum(bool(r.get("diverged")) for r in rows),
                "diverged_at_s": [r.get("diverged_at_s") for r in rows],
                "min_altitude_m": [_num(r.get("min_altitude_m")) for r in rows],
                "learned_fraction_mean": _mean([_num(r.get("learned_fraction")) for r in rows]),
            }
            learners = [r.get("learner") for r in rows if r.get("learner")]
            if learners:
                entry["fits"] = int(sum(lr.get("fits", 0) for lr in learners))
                entry["stop_test_held"] = int(sum(lr.get("stop_test_held", 0)
                                                  for lr in learners))
                gates = [lr.get("gate") for lr in learners if lr.get("gate")]
                if gates:
                    entry["gate_passed"] = int(sum(g["passed"] for g in gates))
                    entry["gate_evaluations"] = int(sum(g["evaluations"] for g in gates))
                for key in ("gram_condition", "train_error", "hold_train_error",
                            "optimal_train_error"):
                    first = [_num((lr.get(key) or {}).get("first")) for lr in learners]
                    if any(v is not None for v in first):
                        entry[f"{key}_first_median"] = _median(first)
                bounds = [lr.get("bound_held_fraction") for lr in learners
                          if lr.get("bound_held_fraction") is not None]
                if bounds:
                    entry["bound_held_fraction_min"] = float(min(bounds))
            block[c] = entry
        out[setting] = block
    return out


def _mean(v: list[float | None]) -> float | None:
    a = [x for x in v if x is not None]
    return float(np.mean(a)) if a else None


def _median(v: list[float | None]) -> float | None:
    a = [x for x in v if x is not None]
    return float(np.median(a)) if a else None


def _f(v: Any, digits: int = 3) -> str:
    return "—" if v is None else (f"{v:.{digits}g}" if isinstance(v, float) else str(v))


def results_md(agg: dict[str, Any], command: str) -> str:
    """Return the markdown summary of ``aggregate``'s result, produced by ``command``."""
    lines = ["# The paper's method against the product's, over seeds", "",
             f"Command: `{command}`. Paper scenario (mass +30 % and rotor 1 -15 % at 10 s, "
             "0.25 N push at 20 s), helix of eq. (27), 40 s, paper limits, product weights, "
             "no sensor noise; seeds as listed. Post-change: RMSE over 12-20 s (m). A run "
             "diverged when its position error passed 3 m, it touched the ground, or the "
             "simulation left its bounds.", ""]
    for setting, block in agg.items():
        lines += [f"## {setting} (seeds {', '.join(str(s) for s in block['seeds'])})", "",
                  "| controller | post-change RMSE per seed (m) | vs nominal, mean | diverged "
                  "(at s) | learned share | (11) held / fits | gate passed | cond(ΨᵀΨ/𝒩) "
                  "1st fit | E_m 1st fit | E_m no-change |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        for c in CONTROLLERS:
            e = block.get(c)
            if e is None:
                continue
            post = ", ".join(_f(v) for v in e["post_change_rmse_m"])
            when = ", ".join(_f(t, 3) for t in e["diverged_at_s"] if t is not None)
            div = f"{e['diverged']}" + (f" ({when})" if when else "")
            held = (f"{e['stop_test_held']} / {e['fits']}" if "fits" in e else "—")
            gate = (f"{e['gate_passed']} / {e['gate_evaluations']}" if "gate_passed" in e
                    else "—")
            lines.append(
                f"| {c} | {post} | {_f(e['post_change_vs_nominal_mean'])} | {div} | "
                f"{_f(e['learned_fraction_mean'], 2)} | {held} | {gate} | "
                f"{_f(e.get('gram_condition_first_median'))} | "
                f"{_f(e.get('train_error_first_median'))} | "
                f"{_f(e.get('hold_train_error_first_median'))} |")
        lines.append("")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    """Run the study and write its files; return 0."""
    p = argparse.ArgumentParser(prog="tools/paper_method_seeds.py",
                                description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=Path("docs/results/paper_method"))
    p.add_argument("--seeds", default="0,1,2,3,4")
    p.add_argument("--settings", default=",".join(SETTINGS))
    p.add_argument("--jobs", type=int, default=1)
    raw = sys.argv[1:] if argv is None else argv
    args = p.parse_args(raw)
    command = " ".join(["python tools/paper_method_seeds.py", *raw])
    seeds = [int(s) for s in args.seeds.split(",")]
    settings = [s for s in args.settings.split(",") if s]
    unknown = sorted(set(settings) - set(SETTINGS))
    if unknown:
        p.error(f"unknown settings {unknown}; choose from {', '.join(SETTINGS)}")
    jobs = [(st, sd) for st in settings for sd in seeds]
    runs: dict[str, dict[int, dict[str, Any]]] = {st: {} for st in settings}
    with ProcessPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        futures = {(st, sd): pool.submit(run_one, st, sd, str(args.out)) for st, sd in jobs}
        for (st, sd), fut in futures.items():
            runs[st][sd] = fut.result()
    agg = aggregate(runs)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "summary.json").write_text(json.dumps({"command": command, "settings": agg},
                                                      indent=2) + "\n")
    (args.out / "results.md").write_text(results_md(agg, command))
    print((args.out / "results.md").read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
