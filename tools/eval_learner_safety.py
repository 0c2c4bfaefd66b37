"""Learner safety, measured: PMPC against the nominal MPC over seeds, and the transient filter.

Two studies, both in process (``pmpc_offboard.experiment``: the simulator's 1 kHz plant and
PX4-like autopilot, the controllers at 50 Hz, the paper scenario unless stated):

``matrix``
    every cell of {helix, circle 2 m/s, figure-8 2 m/s} x {paper limits, airframe limits} x
    {attitude, torque} x {no noise, estimator noise}, PMPC and the nominal MPC on each seed.
    Per run: the post-change RMSE (the metric windows of ``pmpc_offboard.metrics``), the lowest
    height above the ground, the fraction of ticks flown on the learned model, and the
    learner's counters.
``transients``
    pushes (force x duration x direction) and lasting changes (a mass step at several times, a
    rotor's efficiency loss) on the helix, PMPC only: what the transient filter made of each
    (dropped as a transient, or admitted as a dynamics change, and when).
``diagnose``
    PMPC with the gate's input-gain test and the supervisor switched off (the learner as the
    one-step gate alone lets it fly) on cells where it failed and on the helix; for every fit:
    the one-step gate errors, the 20-step open-loop prediction error of the learned and of the
    nominal model along the newest flown transitions (the states and the inputs the MPC's plans
    produced), and the learned input gains. Which of them tells the failing runs apart.

The matrix is also three campaign files (``docs/results/learner_safety/campaign/matrix_*.toml``,
one per trajectory, run by ``pmpc-offboard campaign``); ``campaign-summary ROOT`` writes the same
summary from their cells (ROOT/summary.md, ROOT/summary.json).

Every run appends one JSON line to ``OUT/runs.jsonl`` as it finishes; a study run again skips the
runs already there (resumable). ``summary`` writes ``OUT/summary.md`` and ``OUT/summary.json``
from the lines. Every run is an ``ExperimentConfig`` of ``reproduce`` (what the campaign
command runs): estimator noise is ``sensor_noise='px4'`` (white noise of 2 cm, 5 cm/s, 0.5°,
0.02 rad/s on what the controllers and the autopilot see, seeded by the seed), the airframe
limits ``limits='airframe'`` (``experiment.settings.with_limits``).

    python tools/eval_learner_safety.py matrix --seeds 0-9 --workers 2 \\
        --out docs/results/learner_safety/matrix
    python tools/eval_learner_safety.py transients --seeds 0-1 --workers 2 \\
        --out docs/results/learner_safety/transients
    python tools/eval_learner_safety.py summary docs/results/learner_safety/matrix
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import multiprocessing
import sys
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from pmpc_offboard.algorithm.experience_pool import PoolSnapshot  # noqa: E402
from pmpc_offboard.algorithm.gate import GateConfig, GateReport  # noqa: E402
from pmpc_offboard.algorithm.layout import Interface  # noqa: E402
from pmpc_offboard.algorithm.model_supervisor import SupervisorConfig  # noqa: E402
from pmpc_offboard.algorithm.prior_band import PriorBandConfig  # noqa: E402
from pmpc_offboard.experiment.closed_loop import run_closed_loop  # noqa: E402
from pmpc_offboard.experiment.reproduce import (  # noqa: E402
    ExperimentConfig,
    MPCController,
    _new_sim,
    _reference,
    _schedule,
    build_controller,
    run_metrics,
    scenario_of,
)

TRAJECTORIES: dict[str, tuple[str, dict[str, float]]] = {
    "helix": ("helix", {}),
    "circle2": ("circle", {"speed_m_s": 2.0}),
    "figure8": ("figure8", {"peak_speed_m_s": 2.0}),
}
#: ``ExperimentConfig.limits``: the paper's (24)-(25), or the simulated airframe's PX4 limits
LIMITS = ("paper", "airframe")
CONTROLLERS = ("pmpc", "nominal_mpc")
#: the diagnose study: PMPC judged by the one-step gate alone
UNGUARDED = {"gate": GateConfig(input_gain_bounds=((0.0, math.inf),) * 4, passes_to_fly=1),
             "supervisor": SupervisorConfig(enabled=False),
             "prior_band": PriorBandConfig(enabled=False)}
#: steps of the open-loop predictions compared in the diagnose study (the MPC's horizon)
ROLLOUT_STEPS = 20
MATRIX_S = 40.0
TRANSIENT_S = 30.0
#: [m] a run whose lowest height is below this touched the ground (the pool's guard height)
GROUND_M = 0.1
#: start height above the ground (the paper's: hovering 1 m up)
START_ALT_M = 1.0


@dataclass(frozen=True)
class Job:
    """One closed-loop run."""

    study: str
    trajectory: str
    limits: str
    interface: str
    noise: bool
    seed: int
    controller: str
    #: the scenario: "paper", or a transient study's event ("push:F:D:dir", "mass:T", "rotor:T")
    scenario: str = "paper"

    @property
    def key(self) -> str:
        """Return the run's unique name (the JSON line's ``key``)."""
        return "/".join([self.study, self.trajectory, self.limits, self.interface,
                         "noise" if self.noise else "exact", self.scenario, str(self.seed),
                         self.controller])


def scenario_for(spec: str) -> str | dict[str, Any]:
    """Return ``ExperimentConfig.scenario`` of a job (``Job.scenario``)."""
    if spec == "paper":
        return "paper"
    kind, *args = spec.split(":")
    if kind == "push":
        force, dur, direction = float(args[0]), float(args[1]), args[2]
        vec = {"north": [force, 0.0, 0.0], "east": [0.0, force, 0.0],
               "down": [0.0, 0.0, force], "up": [0.0, 0.0, -force]}[direction]
        event: dict[str, Any] = {"type": "impulse", "t_s": 20.0, "duration_s": dur,
                                 "force_ned_n": vec}
    elif kind == "mass":
        event = {"type": "mass", "t_s": float(args[0]), "factor": 1.3}
    elif kind == "rotor":
        event = {"type": "rotor_efficiency", "t_s": float(args[0]), "rotor": 1,
                 "efficiency": 0.85}
    else:
        raise ValueError(f"unknown scenario spec {spec!r}")
    return {"name": spec, "events": [event]}


def rollout_error_m(model: Any, snap: PoolSnapshot, steps: int, window: int) -> float:
    """Return the mean position error [m] of ``steps``-step open-loop predictions.

    From every start among the newest ``window`` transitions whose next ``steps`` transitions
    are contiguous (each ends where the next starts), the model is rolled out under the inputs
    flown; the error is averaged over the steps and the starts (NaN: no start).
    """
    n = len(snap)
    chained = np.all(snap.s_next[:-1] == snap.s[1:], axis=1)
    starts = [i for i in range(max(0, n - window), n - steps + 1)
              if bool(np.all(chained[i:i + steps - 1]))]
    if not starts:
        return math.nan
    idx = np.array(starts)
    x = snap.s[idx].copy()
    err = 0.0
    for k in range(steps):
        x = np.asarray(model.predict(x, snap.u[idx + k]), dtype=float)
        err += float(np.mean(np.linalg.norm(x[:, :3] - snap.s_next[idx + k, :3], axis=1)))
    return err / steps


class FitLog:
    """The diagnose study's fit observer: gate figures and open-loop errors of every fit."""

    def __init__(self, nominal: Any) -> None:
        self.nominal = nominal
        self.fits: list[dict[str, Any]] = []

    def __call__(self, t_s: float, snap: PoolSnapshot, model: Any,
                 gate: GateReport | None) -> None:
        """Record one fit (``ParallelMPC.gate_observer``)."""
        if gate is None:
            return
        self.fits.append({
            "t_s": t_s, "use": gate.use_learned, "gate_learned": gate.learned_error,
            "gate_nominal": gate.nominal_error, "gains": list(gate.input_gains),
            "rollout_learned_m": rollout_error_m(model, snap, ROLLOUT_STEPS, 100),
            "rollout_nominal_m": rollout_error_m(self.nominal, snap, ROLLOUT_STEPS, 100)})


def run_job(job: Job) -> dict[str, Any]:
    """Fly one job and return its JSON line."""
    logging.disable(logging.WARNING)
    duration = MATRIX_S if job.study in ("matrix", "diagnose") else TRANSIENT_S
    kind, params = TRAJECTORIES[job.trajectory]
    cfg = ExperimentConfig(trajectory=kind, trajectory_params=params,
                           interface=Interface(job.interface), controllers=(job.controller,),
                           seed=job.seed, duration_s=duration, start_altitude_m=START_ALT_M,
                           limits=job.limits, sensor_noise="px4" if job.noise else "off",
                           scenario=scenario_for(job.scenario),
                           pmpc_overrides=UNGUARDED if job.study == "diagnose" else {})
    reference = _reference(cfg)
    scenario = scenario_of(cfg)
    ctl = build_controller(cfg, job.controller, reference, _new_sim(cfg, scenario))
    assert isinstance(ctl, MPCController)
    fit_log = FitLog(ctl.pmpc.nominal)
    if job.study == "diagnose":
        ctl.pmpc.gate_observer = fit_log
    t0 = time.process_time()
    rec = run_closed_loop(_new_sim(cfg, scenario_of(cfg)), ctl, reference, cfg.interface,
                          cfg.duration_s, cfg.control_rate_hz)
    cpu_s = time.process_time() - t0
    ctl.pmpc.close()
    m = run_metrics(rec, _schedule(scenario), cfg)
    heights = -rec.state[:, 2]
    return {
        "key": job.key,
        "job": job.__dict__,
        "rmse_m": m["rmse_m"],
        "max_err_m": m["max_err_m"],
        "min_height_m": float(np.min(heights)),
        "t_min_height_s": float(rec.t_s[int(np.argmin(heights))]),
        "learned_fraction": m["learned_fraction"],
        "fallbacks": m["fallbacks"],
        "counters": ctl.pmpc.counters(),
        "filter_events": [list(e) for e in ctl.pmpc.feeder.transient_filter.events],
        "fits": fit_log.fits,
        "cpu_s": cpu_s,
    }


def seeds_from(text: str) -> list[int]:
    """Return the seeds of '0-9' or '0,3,5'."""
    out: list[int] = []
    for part in text.split(","):
        if "-" in part:
            lo, hi = part.split("-")
            out += list(range(int(lo), int(hi) + 1))
        elif part:
            out.append(int(part))
    return out


def matrix_jobs(seeds: Iterable[int], noise: Iterable[bool]) -> list[Job]:
    """Return every run of the target matrix."""
    return [Job("matrix", t, lim, iface, nz, s, c)
            for nz in noise for t in TRAJECTORIES for lim in LIMITS
            for iface in ("attitude", "torque") for s in seeds for c in CONTROLLERS]


def transient_jobs(seeds: Iterable[int]) -> list[Job]:
    """Return the pushes and lasting changes of the transient study (helix, PMPC)."""
    specs = [f"push:{f}:{d}:{direction}" for f in (0.1, 0.25, 0.5)
             for d in (0.2, 0.5, 1.0, 2.0) for direction in ("north", "down")]
    specs += [f"mass:{t}" for t in (5.0, 10.0, 15.0, 25.0)] + ["rotor:10.0"]
    return [Job("transients", "helix", "paper", "attitude", False, s, "pmpc", spec)
            for spec in specs for s in seeds]


def diagnose_jobs(seeds: Iterable[int]) -> list[Job]:
    """Return the diagnose study's runs: unguarded PMPC (and the nominal MPC to compare)."""
    cells = [("figure8", "paper", "attitude"), ("circle2", "airframe", "attitude"),
             ("helix", "paper", "attitude"), ("circle2", "airframe", "torque"),
             ("helix", "paper", "torque")]
    return [Job("diagnose", t, lim, iface, False, s, c)
            for t, lim, iface in cells for s in seeds for c in CONTROLLERS]


def _done(path: Path) -> set[str]:
    if not path.exists():
        return set()
    return {json.loads(line)["key"] for line in path.read_text().splitlines() if line.strip()}


def run_jobs(jobs: list[Job], out: Path, workers: int) -> None:
    """Run the jobs not yet in ``out/runs.jsonl``, ``workers`` processes, appending lines."""
    out.mkdir(parents=True, exist_ok=True)
    path = out / "runs.jsonl"
    todo = [j for j in jobs if j.key not in _done(path)]
    print(f"{len(todo)} of {len(jobs)} runs to go, {workers} workers", flush=True)
    ctx = multiprocessing.get_context("spawn")
    with ctx.Pool(workers, maxtasksperchild=20) as pool, path.open("a") as fh:
        for i, line in enumerate(pool.imap_unordered(run_job, todo), 1):
            fh.write(json.dumps(line) + "\n")
            fh.flush()
            rm = line["rmse_m"].get("post_change")
            print(f"[{i}/{len(todo)}] {line['key']}: post-change "
                  f"{'-' if rm is None else f'{rm:.3f}'} m, lowest "
                  f"{line['min_height_m']:.2f} m, learned {line['learned_fraction']:.2f}",
                  flush=True)


def _lines(out: Path) -> Iterator[dict[str, Any]]:
    for line in (out / "runs.jsonl").read_text().splitlines():
        if line.strip():
            yield json.loads(line)


def summarize_matrix(lines: list[dict[str, Any]]) -> tuple[dict[str, Any], list[str]]:
    """Return the matrix figures per cell and their markdown table."""
    runs: dict[tuple[Any, ...], dict[str, dict[str, Any]]] = {}
    for ln in lines:
        j = ln["job"]
        cell = (j["trajectory"], j["limits"], j["interface"], j["noise"])
        runs.setdefault(cell, {}).setdefault(str(j["seed"]), {})[j["controller"]] = ln
    cells: dict[str, Any] = {}
    md = ["| trajectory | limits | interface | noise | seeds | PMPC ≤ 1.05 x nominal | "
          "worst ratio (seed) | mean ratio | lowest PMPC − nominal height (m, seed) | "
          "PMPC lowest (m) | nominal lowest (m) | runs on the ground PMPC / nominal | "
          "learned fraction |",
          "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for cell in sorted(runs):
        per = runs[cell]
        ratios: dict[str, float] = {}
        height_gap: dict[str, float] = {}
        lowest = {"pmpc": math.inf, "nominal_mpc": math.inf}
        grounded = {"pmpc": 0, "nominal_mpc": 0}
        learned = []
        for seed, both in sorted(per.items(), key=lambda kv: int(kv[0])):
            if set(both) != set(CONTROLLERS):
                continue
            p, n = both["pmpc"], both["nominal_mpc"]
            rp, rn = p["rmse_m"].get("post_change"), n["rmse_m"].get("post_change")
            if rp is not None and rn:
                ratios[seed] = rp / rn
            height_gap[seed] = p["min_height_m"] - n["min_height_m"]
            lowest["pmpc"] = min(lowest["pmpc"], p["min_height_m"])
            lowest["nominal_mpc"] = min(lowest["nominal_mpc"], n["min_height_m"])
            for name, run in (("pmpc", p), ("nominal_mpc", n)):
                grounded[name] += int(run["min_height_m"] < GROUND_M)
            learned.append(p["learned_fraction"])
        if not ratios:
            continue
        worst = max(ratios, key=lambda s: ratios[s])
        gap = min(height_gap, key=lambda s: height_gap[s])
        ok = sum(r <= 1.05 for r in ratios.values())
        name = f"{cell[0]}/{cell[1]}/{cell[2]}/{'noise' if cell[3] else 'exact'}"
        cells[name] = {
            "seeds": len(ratios),
            "ratios": ratios,
            "seeds_within_1_05": ok,
            "worst_ratio": ratios[worst],
            "worst_seed": int(worst),
            "mean_ratio": float(np.mean(list(ratios.values()))),
            "min_height_gap_m": height_gap[gap],
            "min_height_gap_seed": int(gap),
            "height_ok": all(g >= -0.1 for g in height_gap.values()),
            "lowest_pmpc_m": lowest["pmpc"],
            "lowest_nominal_m": lowest["nominal_mpc"],
            "grounded_pmpc": grounded["pmpc"],
            "grounded_nominal": grounded["nominal_mpc"],
            "learned_fraction_mean": float(np.mean(learned)),
        }
        c = cells[name]
        md.append(f"| {cell[0]} | {cell[1]} | {cell[2]} | {'yes' if cell[3] else 'no'} | "
                  f"{c['seeds']} | {ok}/{c['seeds']} | {c['worst_ratio']:.2f} ({worst}) | "
                  f"{c['mean_ratio']:.2f} | {c['min_height_gap_m']:+.2f} ({gap}) | "
                  f"{c['lowest_pmpc_m']:.2f} | {c['lowest_nominal_m']:.2f} | "
                  f"{c['grounded_pmpc']} / {c['grounded_nominal']} | "
                  f"{c['learned_fraction_mean']:.2f} |")
    return cells, md


def summarize_transients(lines: list[dict[str, Any]]) -> tuple[dict[str, Any], list[str]]:
    """Return what the transient filter made of each event, and the markdown table."""
    per: dict[str, list[dict[str, Any]]] = {}
    for ln in lines:
        per.setdefault(ln["job"]["scenario"], []).append(ln)
    out: dict[str, Any] = {}
    md = ["| event | runs | taken as a dynamics change | latency after the event (s) | "
          "transitions dropped as transients (mean) | post-event RMSE (m, mean) |",
          "|---|---|---|---|---|---|"]
    for spec in sorted(per, key=lambda s: (s.split(":")[0], [float(v) if v[0].isdigit() else 0
                                                           for v in s.split(":")[1:]], s)):
        runs = per[spec]
        kind, *args = spec.split(":")
        t_event = 20.0 if kind == "push" else float(args[0])
        changes, latency = 0, []
        for ln in runs:
            admitted = [e for e in ln["filter_events"] if e[1] == "change" and e[0] >= t_event]
            if admitted:
                changes += 1
                latency.append(admitted[0][0] - t_event)
        post = [ln["rmse_m"].get("post_disturbance") if kind == "push"
                else ln["rmse_m"].get("post_change") for ln in runs]
        post = [p for p in post if p is not None]
        out[spec] = {"runs": len(runs), "changes": changes,
                     "latency_s": latency,
                     "transients_dropped": [ln["counters"]["transients_dropped"] for ln in runs]}
        shown = f"{np.mean(post):.3f}" if post else "—"
        md.append(f"| {spec} | {len(runs)} | {changes}/{len(runs)} | "
                  f"{', '.join(f'{v:.2f}' for v in latency) or '—'} | "
                  f"{np.mean(out[spec]['transients_dropped']):.0f} | {shown} |")
    return out, md


def summarize_diagnose(lines: list[dict[str, Any]]) -> tuple[dict[str, Any], list[str]]:
    """Return, per unguarded PMPC run, its outcome and what its fits' figures said."""
    nominal = {(ln["job"]["trajectory"], ln["job"]["seed"]): ln for ln in lines
               if ln["job"]["controller"] == "nominal_mpc"}
    out: dict[str, Any] = {}
    md = ["| run | post-change RMSE PMPC / nominal (m) | lowest height PMPC / nominal (m) | "
          "fits passing the one-step gate | fits whose 20-step error beats the nominal's | "
          "20-step error learned / nominal (median, m) | learned input gains, median "
          "(thrust, roll, pitch, yaw) |", "|---|---|---|---|---|---|---|"]
    for ln in sorted(lines, key=lambda v: v["key"]):
        j = ln["job"]
        if j["controller"] != "pmpc" or not ln["fits"]:
            continue
        nom = nominal.get((j["trajectory"], j["seed"]))
        fits = ln["fits"]
        rl = np.array([f["rollout_learned_m"] for f in fits], dtype=float)
        rn = np.array([f["rollout_nominal_m"] for f in fits], dtype=float)
        ok = np.isfinite(rl) & np.isfinite(rn)
        gains = np.nanmedian(np.array([f["gains"] for f in fits], dtype=float), axis=0)
        name = f"{j['trajectory']}/{j['limits']}/{j['interface']}/{j['seed']}"
        row = {"post_change_m": ln["rmse_m"].get("post_change"),
               "nominal_post_change_m": nom["rmse_m"].get("post_change") if nom else None,
               "min_height_m": ln["min_height_m"],
               "nominal_min_height_m": nom["min_height_m"] if nom else None,
               "gate_pass_fraction": float(np.mean([f["use"] for f in fits])),
               "rollout_beats_nominal_fraction": float(np.mean(rl[ok] < rn[ok])),
               "rollout_learned_median_m": float(np.median(rl[ok])),
               "rollout_nominal_median_m": float(np.median(rn[ok])),
               "gains_median": gains.tolist()}
        out[name] = row

        def f3(v: Any) -> str:
            return "—" if v is None else f"{v:.3f}"

        md.append(f"| {name} | {f3(row['post_change_m'])} / {f3(row['nominal_post_change_m'])} "
                  f"| {row['min_height_m']:.2f} / {f3(row['nominal_min_height_m'])} | "
                  f"{row['gate_pass_fraction']:.2f} | {row['rollout_beats_nominal_fraction']:.2f}"
                  f" | {row['rollout_learned_median_m']:.3f} / "
                  f"{row['rollout_nominal_median_m']:.3f} | "
                  f"{', '.join(f'{g:.2f}' for g in gains)} |")
    return out, md


def campaign_lines(root: Path) -> list[dict[str, Any]]:
    """Return the matrix study's lines from the campaign cells under ``root``.

    ``root`` holds one campaign directory per trajectory (``matrix_<name>/cells/*.json``,
    the campaign files next to them); a finished cell becomes a line of the study's format.
    """
    names = {("helix", ()): "helix", ("circle", (("speed_m_s", 2.0),)): "circle2",
             ("figure8", (("peak_speed_m_s", 2.0),)): "figure8"}
    lines = []
    for path in sorted(root.glob("matrix_*/cells/*.json")):
        cell = json.loads(path.read_text())
        if cell.get("status") != "ok":
            continue
        cfg, summ = cell["config"], cell["summary"]
        params = tuple(sorted((cfg.get("trajectory_params") or {}).items()))
        traj = names.get((cfg["trajectory"], params), cfg["trajectory"])
        job = {"study": "matrix", "trajectory": traj, "limits": cfg["limits"],
               "interface": cfg["interface"], "noise": cfg["sensor_noise"] != "off",
               "seed": int(cfg["seed"]), "controller": cell["controller"]}
        lines.append({"key": path.stem, "job": job, "rmse_m": summ["rmse_m"],
                      "min_height_m": summ["min_altitude_m"],
                      "learned_fraction": summ["learned_fraction"],
                      "diverged": summ.get("diverged", False)})
    return lines


def summarize(out: Path, lines: list[dict[str, Any]] | None = None,
              cmd: str | None = None) -> None:
    """Write ``summary.md`` and ``summary.json`` from ``out/runs.jsonl`` (or ``lines``)."""
    lines = list(_lines(out)) if lines is None else lines
    study = lines[0]["job"]["study"] if lines else "matrix"
    if study == "matrix":
        figures, md = summarize_matrix(lines)
        helix = [c for name, c in figures.items() if name.startswith("helix/")]
        head = [f"# Learner safety: PMPC against the nominal MPC ({len(lines)} runs)", "",
                "Post-change RMSE ratio PMPC / nominal MPC per seed (target ≤ 1.05 on every "
                "seed; helix mean ≤ 0.5); lowest height of PMPC minus the nominal MPC's on the "
                "same seed (target ≥ −0.1 m); runs that touched the ground (lowest height below "
                f"{GROUND_M} m; the in-process harness has no safety filter: in the daemon the "
                "ground watch would have landed them).", ""]
        runs_ok = sum(c["seeds_within_1_05"] for c in figures.values())
        runs_all = sum(c["seeds"] for c in figures.values())
        height_bad = [name for name, c in figures.items() if not c["height_ok"]]
        ratio_bad = [name for name, c in figures.items()
                     if c["seeds_within_1_05"] < c["seeds"]]
        helix_bad = [name for name, c in figures.items()
                     if name.startswith("helix/") and c["mean_ratio"] > 0.5]
        figures = {"cells": figures, "verdict": {
            "runs_within_1_05": runs_ok, "runs": runs_all,
            "cells_with_a_seed_above_1_05": ratio_bad,
            "cells_with_pmpc_lower_than_nominal_minus_0_1_m": height_bad,
            "helix_cells_with_mean_ratio_above_0_5": helix_bad}}
        head += [f"Verdict: {runs_ok} of {runs_all} paired runs within 1.05 x the nominal "
                 f"MPC's post-change RMSE; cells with a seed above: "
                 f"{', '.join(ratio_bad) or 'none'}; cells where PMPC came more than 0.1 m "
                 f"closer to the ground than the nominal MPC: {', '.join(height_bad) or 'none'}; "
                 f"helix cells whose mean ratio is above 0.5: {', '.join(helix_bad) or 'none'}.",
                 ""]
        tail = ["", "Helix mean ratio per cell: "
                + ", ".join(f"{c['mean_ratio']:.2f}" for c in helix)]
    elif study == "diagnose":
        figures, md = summarize_diagnose(lines)
        head = ["# What tells a learned model that flies badly apart (PMPC, one-step gate only)",
                "", "PMPC with the gate's input-gain test and the closed-loop supervisor off; "
                "per run, over its fits: how often the one-step gate passed, how often the "
                "learned model's 20-step open-loop prediction error along the flown "
                "transitions was below the nominal model's, and its input gains (1 = the "
                "nominal model's).", ""]
        tail = []
    else:
        figures, md = summarize_transients(lines)
        head = [f"# Transient filter: pushes and lasting changes ({len(lines)} runs)", "",
                "Helix, attitude interface, paper limits; pushes at t = 20 s (force N, "
                "duration s, direction), a mass step x1.3 or rotor 1 at 85 % at the time given. "
                "A push must not be taken as a dynamics change; a lasting change must.", ""]
        tail = []
    seeds = sorted({int(ln["job"]["seed"]) for ln in lines})
    cmd = cmd or (f"python tools/eval_learner_safety.py {study} --seeds "
                  f"{','.join(map(str, seeds))} --out {out}")
    text = "\n".join([*head, *md, *tail, "", f"Produced by `{cmd}`."]) + "\n"
    (out / "summary.md").write_text(text)
    (out / "summary.json").write_text(json.dumps(figures, indent=1, sort_keys=True))
    print(text)


def main(argv: list[str] | None = None) -> int:
    """Run a study or summarize one (see the module docstring)."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    for name in ("matrix", "transients", "diagnose"):
        s = sub.add_parser(name)
        s.add_argument("--seeds", default={"matrix": "0-9", "transients": "0-2",
                                           "diagnose": "1-2"}[name])
        s.add_argument("--workers", type=int, default=2)
        s.add_argument("--out", type=Path, required=True)
        s.add_argument("--only", default="",
                       help="run only the jobs whose key contains each of these "
                            "comma-separated words (e.g. 'figure8,attitude')")
        if name == "matrix":
            s.add_argument("--noise", choices=("both", "off", "on"), default="both")
    s = sub.add_parser("summary")
    s.add_argument("out", type=Path)
    s = sub.add_parser("campaign-summary",
                       help="the matrix study's summary from campaign cells (ROOT/matrix_*)")
    s.add_argument("root", type=Path)
    args = p.parse_args(argv)
    if args.cmd == "summary":
        summarize(args.out)
        return 0
    if args.cmd == "campaign-summary":
        summarize(args.root, campaign_lines(args.root),
                  cmd="pmpc-offboard campaign --config ROOT/matrix_T.toml --out ROOT/matrix_T "
                      "--workers 2` for T in helix, circle2, figure8, then `python "
                      f"tools/eval_learner_safety.py campaign-summary {args.root}")
        return 0
    seeds = seeds_from(args.seeds)
    if args.cmd == "matrix":
        noise = {"both": (False, True), "off": (False,), "on": (True,)}[args.noise]
        jobs = matrix_jobs(seeds, noise)
    elif args.cmd == "diagnose":
        jobs = diagnose_jobs(seeds)
    else:
        jobs = transient_jobs(seeds)
    words = [w for w in args.only.split(",") if w]
    jobs = [j for j in jobs if all(w in j.key for w in words)]
    run_jobs(jobs, args.out, max(1, min(args.workers, 2)))
    summarize(args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
