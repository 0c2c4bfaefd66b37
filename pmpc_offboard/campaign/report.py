"""A campaign's report from its cells: ``campaign.json``, ``campaign.md`` and box/strip figures.

Built only from ``plan.json`` and ``cells/*.json``, in plan order, with no clock in it: the same
cells give the same files to the bit (``pmpc-offboard campaign report DIR``). Every planned cell
is counted: a failed cell is a failure of its controller, a pending one (not run yet) is named,
neither is dropped from a denominator. Schemas in docs/output-formats.md.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Final

import numpy as np

from pmpc_offboard.campaign.cells import METRICS, TIME_METRICS, read_cells
from pmpc_offboard.campaign.spec import check_plan_json
from pmpc_offboard.campaign.stats import (
    BOOTSTRAP_RESAMPLES,
    BOOTSTRAP_SEED,
    bootstrap_interval,
    describe,
    wilson_interval,
)
from pmpc_offboard.errors import ConfigError

log = logging.getLogger(__name__)

REPORT_SCHEMA: Final = "pmpc-offboard.campaign-report/1"
#: Metrics compared as paired ratios (controller / reference on the same seed).
RATIO_METRICS: Final = ("rmse_m.full", "rmse_m.pre_change", "rmse_m.post_change",
                        "rmse_m.post_disturbance", "max_err_m")
_LABELS: Final = {m[0]: f"{m[1]} ({m[2]})" for m in METRICS}
_MISSING: Final = object()


def _lookup(summary: Any, key: str) -> Any:
    """Return the value at dotted ``key`` (``_MISSING`` when the key is absent)."""
    v = summary
    for part in key.split("."):
        if not isinstance(v, Mapping) or part not in v:
            return _MISSING
        v = v[part]
    return v


#: The event a recovery time needs: a run that ends before it cannot recover from it.
_NEEDS_EVENT: Final = {"recovery_time_s.change": "change_t_s",
                       "recovery_time_s.disturbance": "disturbance_t_s"}


def _value(rec: Mapping[str, Any], key: str) -> Any:
    """Return a finished cell's figure at ``key`` (``_MISSING``: the run cannot have it)."""
    need = _NEEDS_EVENT.get(key)
    if need is not None:
        ev = rec.get("events") or {}
        t = ev.get(need)
        if t is None or t >= float(ev.get("duration_s", 0.0)):
            return _MISSING
    return _lookup(rec["summary"], key)


def _num(v: Any) -> float | None:
    return float(v) if isinstance(v, int | float) and not isinstance(v, bool) else None


def _controller_block(recs: Sequence[dict[str, Any] | None], seeds: Sequence[int],
                      diverged_m: float) -> dict[str, Any]:
    ok = [r for r in recs if r is not None and r.get("status") == "ok"]
    failed = [(s, r) for s, r in zip(seeds, recs, strict=True)
              if r is not None and r.get("status") != "ok"]
    pending = [s for s, r in zip(seeds, recs, strict=True) if r is None]
    diverged = [s for s, r in zip(seeds, recs, strict=True)
                if r is not None and r.get("status") == "ok"
                and (_num(_lookup(r["summary"], "max_err_m")) or 0.0) > diverged_m]
    finished = len(ok) + len(failed)
    metrics: dict[str, Any] = {}
    for key, _, _ in METRICS:
        raw = [_value(r, key) for r in ok]
        if all(v is _MISSING or v is None for v in raw) and key not in TIME_METRICS:
            continue  # the scenario has no such window
        if all(v is _MISSING for v in raw):
            continue
        values = [x for x in (_num(v) for v in raw) if x is not None]
        entry = describe(values)
        if key in TIME_METRICS:
            entry["never"] = sum(v is None for v in raw)
        metrics[key] = entry
    return {
        "cells": {"planned": len(recs), "ok": len(ok), "failed": len(failed),
                  "pending": len(pending), "diverged": len(diverged)},
        "diverged_fraction": (len(diverged) + len(failed)) / finished if finished else None,
        "diverged_seeds": diverged,
        "failed": [{"seed": s, "id": r["id"], "error": f"{r['error']['type']}: "
                    f"{r['error']['message']}"} for s, r in failed],
        "pending_seeds": pending,
        "metrics": metrics,
    }


def _ratio_block(a: Sequence[dict[str, Any] | None], b: Sequence[dict[str, Any] | None],
                 seeds: Sequence[int], key: str) -> dict[str, Any] | None:
    per_seed = []
    ratios = []
    wins = losses = ties = undecided = 0
    any_value = False
    for s, ra, rb in zip(seeds, a, b, strict=True):
        ratio = None
        if ra is None or rb is None:
            outcome = "pending"
        elif ra["status"] != "ok" and rb["status"] != "ok":
            outcome = "both failed"
        elif ra["status"] != "ok":
            outcome = "failed"
        elif rb["status"] != "ok":
            outcome = "reference failed"
        else:
            va, vb = _num(_value(ra, key)), _num(_value(rb, key))
            if va is None or vb is None or vb == 0.0:
                outcome = "n/a"
            else:
                any_value = True
                ratio = va / vb
                ratios.append(ratio)
                outcome = "win" if ratio < 1.0 else "loss" if ratio > 1.0 else "tie"
        wins += outcome in ("win", "reference failed")
        losses += outcome in ("loss", "failed")
        ties += outcome == "tie"
        undecided += outcome in ("pending", "both failed", "n/a")
        per_seed.append({"seed": s, "ratio": ratio, "outcome": outcome})
    if not any_value:
        return None
    decided = wins + losses + ties
    ci = bootstrap_interval(ratios)
    wci = wilson_interval(wins, decided)
    return {
        "metric": key,
        "per_seed": per_seed,
        "stats": describe(ratios),
        "ci95_median_bootstrap": None if ci is None else [ci[0], ci[1]],
        "wins": wins, "losses": losses, "ties": ties, "undecided": undecided,
        "win_rate": wins / decided if decided else None,
        "ci95_win_rate_wilson": None if wci is None else [wci[0], wci[1]],
    }


def aggregate(plan: Mapping[str, Any], on_disk: Mapping[str, dict[str, Any]]) -> dict[str, Any]:
    """Return ``campaign.json`` (without figures) from the plan and the cell records."""
    controllers = plan["controllers"]
    seeds = plan["seeds"]
    div = float(plan["diverged_max_err_m"])
    planned_ids = {c["id"] for c in plan["cells"]}
    conditions = []
    totals = {"planned": 0, "ok": 0, "failed": 0, "pending": 0, "diverged": 0}
    wall = 0.0
    for cond in plan["conditions"]:
        index = {(c["controller"], c["seed"]): c["id"] for c in plan["cells"]
                 if c["condition"] == cond["id"]}
        recs = {ctl: [on_disk.get(index[(ctl, s)]) for s in seeds] for ctl in controllers}
        per = {ctl: _controller_block(recs[ctl], seeds, div) for ctl in controllers}
        for blk in per.values():
            for k in totals:
                totals[k] += blk["cells"][k]
        wall += sum(float(r.get("wall_s") or 0.0) for rs in recs.values() for r in rs if r)
        ratios = []
        for ref in plan["references"]:
            for ctl in controllers:
                if ctl == ref:
                    continue
                for key in RATIO_METRICS:
                    pair = _ratio_block(recs[ctl], recs[ref], seeds, key)
                    if pair is not None:
                        ratios.append({"controller": ctl, "reference": ref, **pair})
        conditions.append({"id": cond["id"], "label": cond["label"], "values": cond["values"],
                           "controllers": per, "ratios": ratios})
    return {
        "schema": REPORT_SCHEMA,
        "name": plan["name"],
        "controllers": controllers,
        "seeds": seeds,
        "references": plan["references"],
        "axes": plan["axes"],
        "experiment": plan["experiment"],
        "diverged_max_err_m": div,
        "intervals": {
            "mean": "95 % Student-t interval of the mean",
            "median_ratio": f"95 % percentile bootstrap of the median ratio "
                            f"({BOOTSTRAP_RESAMPLES} resamples, seed {BOOTSTRAP_SEED})",
            "win_rate": "95 % Wilson score interval",
        },
        "cells": totals,
        "cells_not_in_plan": len(set(on_disk) - planned_ids),
        "cell_wall_s_total": wall,
        "conditions": conditions,
    }


# -- markdown ---------------------------------------------------------------------------------
def _g(v: Any) -> str:
    return "—" if v is None else f"{v:.4g}"


def _ci(v: Any) -> str:
    return "—" if v is None else f"[{v[0]:.4g}, {v[1]:.4g}]"


def _pct(v: Any) -> str:
    return "—" if v is None else f"{100.0 * v:.0f} %"


def render_markdown(rep: Mapping[str, Any]) -> str:
    """Return ``campaign.md`` for a report (no clock, fixed order: reproducible)."""
    c = rep["cells"]
    lines = [
        f"# Campaign `{rep['name']}`",
        "",
        f"{c['planned']} cells planned: {c['ok']} finished, {c['failed']} failed, "
        f"{c['pending']} not run yet; {c['diverged']} of the finished runs diverged "
        f"(max error > {rep['diverged_max_err_m']:g} m). Controllers: "
        f"{', '.join(rep['controllers'])}; seeds: {', '.join(map(str, rep['seeds']))}; "
        f"swept: {', '.join(rep['axes']) or 'nothing'}. Cell run time, summed: "
        f"{rep['cell_wall_s_total']:.0f} s.",
        "",
        "Fixed experiment settings: "
        + (", ".join(f"`{k} = {json.dumps(v)}`" for k, v in rep["experiment"].items())
           or "the `reproduce` defaults") + ".",
        "",
        f"Intervals: mean — {rep['intervals']['mean']}; median ratio — "
        f"{rep['intervals']['median_ratio']}; win rate — {rep['intervals']['win_rate']}. "
        "Statistics of a metric are over the finished runs that have it (diverged runs "
        "included); a time that never came (no convergence or recovery) is counted as "
        "'never' and left out of its statistics. The t-interval assumes a roughly normal mean: "
        "where runs diverged (a skewed sample) read the median, the worst case and the "
        "ratios' bootstrap interval instead. Diverged fraction = (diverged + failed) / "
        "finished. A paired ratio divides a controller's figure by the reference's on the same "
        "seed (below 1: better than the reference); a failed run loses its pair.",
        "",
    ]
    if rep["cells_not_in_plan"]:
        lines += [f"{rep['cells_not_in_plan']} cell file(s) in `cells/` are not in this plan "
                  "and were not used.", ""]
    for cond in rep["conditions"]:
        lines += [f"## {cond['label']}", ""]
        lines += ["| controller | finished | failed | not run | diverged | diverged fraction |",
                  "|---|---|---|---|---|---|"]
        for ctl, blk in cond["controllers"].items():
            k = blk["cells"]
            lines.append(f"| {ctl} | {k['ok'] + k['failed']}/{k['planned']} | {k['failed']} | "
                         f"{k['pending']} | {k['diverged']} | {_pct(blk['diverged_fraction'])} |")
        failures = [(ctl, f) for ctl, blk in cond["controllers"].items() for f in blk["failed"]]
        if failures:
            lines += ["", "Failed cells:", ""]
            lines += [f"- {ctl}, seed {f['seed']} (`{f['id']}`): {f['error']}"
                      for ctl, f in failures]
        lines += ["", "| metric | controller | n | mean ± sd | median | worst | 95 % CI of the "
                  "mean | never |", "|---|---|---|---|---|---|---|---|"]
        for key, _, _ in METRICS:
            for ctl, blk in cond["controllers"].items():
                m = blk["metrics"].get(key)
                if m is None:
                    continue
                sd = "" if m["sd"] is None else f" ± {m['sd']:.2g}"
                lines.append(
                    f"| {_LABELS[key]} | {ctl} | {m['n']} | {_g(m['mean'])}{sd} | "
                    f"{_g(m['median'])} | {_g(m['worst'])} | {_ci(m['ci95_mean'])} | "
                    f"{m.get('never', '')} |")
        if cond["ratios"]:
            lines += ["", "Paired ratios (controller / reference, same seed):", "",
                      "| controller / reference | metric | n | median | 95 % CI of the median | "
                      "mean ± sd | range | wins | win rate (95 % CI) |",
                      "|---|---|---|---|---|---|---|---|---|"]
            for r in cond["ratios"]:
                s = r["stats"]
                sd = "" if s["sd"] is None else f" ± {s['sd']:.2g}"
                und = f" ({r['undecided']} undecided)" if r["undecided"] else ""
                lines.append(
                    f"| {r['controller']} / {r['reference']} | {_LABELS[r['metric']]} | "
                    f"{s['n']} | {_g(s['median'])} | {_ci(r['ci95_median_bootstrap'])} | "
                    f"{_g(s['mean'])}{sd} | {_g(s['min'])}–{_g(s['worst'])} | "
                    f"{r['wins']}/{r['wins'] + r['losses'] + r['ties']}{und} | "
                    f"{_pct(r['win_rate'])} {_ci(r['ci95_win_rate_wilson'])} |")
        figs = cond.get("figures", [])
        if figs:
            lines += ["", "Figures: " + ", ".join(f"[{Path(f).stem}]({f})" for f in figs)]
        lines.append("")
    return "\n".join(lines)


# -- figures ----------------------------------------------------------------------------------
def _plot_condition(out_dir: Path, index: int, cond: Mapping[str, Any],
                    cells: Mapping[str, Sequence[dict[str, Any] | None]],
                    headline: str) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig_dir = out_dir / "figures"
    fig_dir.mkdir(exist_ok=True)
    names: list[str] = []
    rng = np.random.default_rng(0)
    for key, _, unit in METRICS:
        if not any(key in blk["metrics"] for blk in cond["controllers"].values()):
            continue
        data, ticks = [], []
        for ctl, recs in cells.items():
            vals = [_num(_value(r, key)) for r in recs
                    if r is not None and r.get("status") == "ok"]
            data.append([v for v in vals if v is not None])
            n_fail = cond["controllers"][ctl]["cells"]["failed"]
            ticks.append(ctl + (f"\n({n_fail} failed)" if n_fail else ""))
        fig, ax = plt.subplots(figsize=(1.6 + 1.3 * len(data), 4))
        ax.boxplot([d if d else [np.nan] for d in data], widths=0.5, showfliers=False)
        for i, d in enumerate(data, start=1):
            ax.plot(i + rng.uniform(-0.12, 0.12, len(d)), d, "o", ms=4, alpha=0.7)
        ax.set_xticks(range(1, len(ticks) + 1), ticks, fontsize=8)
        if unit == "m" and any(data) and all(v > 0 for d in data for v in d):
            ax.set_yscale("log")  # errors span decades when a run diverges
        ax.set_ylabel(_LABELS[key])
        ax.set_title(f"{_LABELS[key]}\n{cond['label']}", fontsize=9)
        ax.grid(alpha=0.3, axis="y")
        name = f"figures/c{index:02d}_{key.replace('.', '_')}.png"
        _save(fig, out_dir / name)
        names.append(name)
    pairs = [r for r in cond["ratios"] if r["metric"] == headline]
    if pairs:
        fig, ax = plt.subplots(figsize=(1.6 + 1.3 * len(pairs), 4))
        for i, r in enumerate(pairs, start=1):
            v = [p["ratio"] for p in r["per_seed"] if p["ratio"] is not None]
            ax.plot(i + rng.uniform(-0.12, 0.12, len(v)), v, "o", ms=4, alpha=0.7)
            ax.plot([i - 0.25, i + 0.25], [r["stats"]["median"]] * 2, "k-", lw=2)
        ax.axhline(1.0, color="grey", lw=0.8, ls="--")
        ax.set_yscale("log")
        ax.set_xticks(range(1, len(pairs) + 1),
                      [f"{r['controller']}\n/ {r['reference']}" for r in pairs], fontsize=7)
        ax.set_ylabel(f"paired ratio of {_LABELS[headline]}")
        ax.set_title(f"paired ratios (per seed; bar: median)\n{cond['label']}", fontsize=9)
        ax.grid(alpha=0.3, axis="y", which="both")
        name = f"figures/c{index:02d}_ratio_{headline.replace('.', '_')}.png"
        _save(fig, out_dir / name)
        names.append(name)
    return names


def _save(fig: Any, path: Path) -> None:
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(path, dpi=100, metadata={"Software": None})
    plt.close(fig)


def build_report(out_dir: Path, figures: bool = True) -> dict[str, Any]:
    """Write ``campaign.json``, ``campaign.md`` and the figures of ``out_dir``; return it."""
    plan_path = out_dir / "plan.json"
    try:
        plan = check_plan_json(json.loads(plan_path.read_text()))
    except FileNotFoundError as err:
        raise ConfigError(f"{out_dir} is not a campaign directory (no plan.json)") from err
    except json.JSONDecodeError as err:
        raise ConfigError(f"{plan_path} is not valid JSON: {err}") from err
    on_disk = read_cells(out_dir / "cells")
    rep = aggregate(plan, on_disk)
    if figures:
        for i, cond in enumerate(rep["conditions"]):
            index = {(c["controller"], c["seed"]): c["id"] for c in plan["cells"]
                     if c["condition"] == cond["id"]}
            cells = {ctl: [on_disk.get(index[(ctl, s)]) for s in plan["seeds"]]
                     for ctl in plan["controllers"]}
            cond["figures"] = _plot_condition(out_dir, i, cond, cells, plan["headline"])
    (out_dir / "campaign.json").write_text(json.dumps(rep, indent=1, allow_nan=False) + "\n")
    (out_dir / "campaign.md").write_text(render_markdown(rep))
    return rep
