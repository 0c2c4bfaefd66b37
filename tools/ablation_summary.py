"""The learner's layers, one switched off at a time, over seeds: a table from an ablation campaign.

Reads ``DIR/campaign.json`` (the report of ``pmpc-offboard campaign`` over a ``[grid] ablate``
axis, e.g. ``docs/results/ablations/campaign.toml``) and writes ``DIR/ablations.md`` and
``DIR/ablations.json``: per condition, PMPC's RMSE windows (mean ± sd, worst), its diverged
runs, its recovery after the push, and its post-change RMSE paired with the nominal MPC's on the
same seed. A seed only draws the sign of each parameter's 5 % model error, so several seeds can
be the same experiment: the table says how many distinct nominal-MPC runs the seeds gave.

    python tools/ablation_summary.py docs/results/ablations/campaign
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

CONTROLLER = "pmpc"
REFERENCE = "nominal_mpc"
_LAYERS_ALL = 5


def _label(values: dict[str, Any]) -> str:
    """Return the row name of a condition's ``ablate`` value."""
    off = list(values.get("ablate", []))
    if not off:
        return "every layer"
    if len(off) >= _LAYERS_ALL:
        return f"none of the {len(off)}"
    return "no " + ", no ".join(name.replace("_", " ") for name in off)


def _ms(m: dict[str, Any] | None) -> str:
    """Return 'mean ± sd (worst)' of a metric's statistics, or '—'."""
    if not m or not m.get("n"):
        return "—"
    return f"{m['mean']:.3f} ± {m['sd']:.3f} ({m['worst']:.3f})"


def rows(report: dict[str, Any]) -> list[dict[str, Any]]:
    """Return one row per condition of the campaign report (dicts of the table's figures)."""
    out = []
    for cond in report["conditions"]:
        ctl = cond["controllers"].get(CONTROLLER)
        ref = cond["controllers"].get(REFERENCE)
        if ctl is None:
            continue
        met = ctl["metrics"]
        rec = met.get("recovery_time_s.disturbance") or {}
        ratio = next((r for r in cond.get("ratios", [])
                      if r["controller"] == CONTROLLER and r["reference"] == REFERENCE
                      and r["metric"] == "rmse_m.post_change"), None)
        per_seed = [] if ratio is None else [p for p in ratio["per_seed"]
                                             if p.get("ratio") is not None]
        out.append({
            "condition": _label(cond["values"]),
            "ablate": list(cond["values"].get("ablate", [])),
            "runs": ctl["cells"]["ok"],
            "diverged": ctl["cells"]["diverged"],
            "diverged_seeds": ctl["diverged_seeds"],
            "post_change": met.get("rmse_m.post_change"),
            "post_disturbance": met.get("rmse_m.post_disturbance"),
            "full": met.get("rmse_m.full"),
            "recovery_push_median_s": rec.get("median") if rec.get("n") else None,
            "recovery_push_never": rec.get("never", 0),
            "ratio_post_change_median": None if ratio is None else ratio["stats"]["median"],
            "ratio_post_change_worst": None if ratio is None else ratio["stats"]["worst"],
            "ratio_within_1_05": sum(p["ratio"] <= 1.05 for p in per_seed),
            "ratio_pairs": len(per_seed),
            "nominal_post_change_mean": (
                (ref["metrics"].get("rmse_m.post_change") or {}).get("mean")
                if ref is not None else None),
            "distinct_seeds": (None if ratio is None else
                               len({round(p["ratio"], 12) for p in per_seed})),
        })
    return out


def markdown(report: dict[str, Any], table: list[dict[str, Any]], cmd: str) -> str:
    """Return the ablation table as markdown."""
    exp = report.get("experiment", {})
    lines = [
        f"# The learner's layers switched off one at a time ({report['name']})", "",
        f"PMPC, {len(report['seeds'])} seeds, {', '.join(f'{k} = {v}' for k, v in exp.items())}."
        " RMSE of the 3-D position error in m, mean ± sd over the seeds (worst); recovery after "
        "the push: median over the seeds that recovered (within 1.2x the pre-push error), and "
        "how many never did; paired: PMPC's post-change RMSE over the nominal MPC's on the same "
        "seed.", "",
        "| pmpc with | post-change | post-disturbance | full | diverged | recovery after the "
        "push (s) | paired post-change ratio: median, worst, seeds ≤ 1.05 |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in table:
        rec = ("never" if r["recovery_push_median_s"] is None
               else f"{r['recovery_push_median_s']:.1f}")
        if r["recovery_push_never"] and r["recovery_push_median_s"] is not None:
            rec += f" (never on {r['recovery_push_never']})"
        div = f"{r['diverged']} of {r['runs']}"
        if r["diverged_seeds"]:
            div += f" (seeds {', '.join(map(str, r['diverged_seeds']))})"
        ratio = ("—" if r["ratio_post_change_median"] is None else
                 f"{r['ratio_post_change_median']:.2f}, {r['ratio_post_change_worst']:.2f}, "
                 f"{r['ratio_within_1_05']} of {r['ratio_pairs']}")
        lines.append(f"| {r['condition']} | {_ms(r['post_change'])} | "
                     f"{_ms(r['post_disturbance'])} | {_ms(r['full'])} | {div} | {rec} | "
                     f"{ratio} |")
    distinct = {r["distinct_seeds"] for r in table if r["distinct_seeds"] is not None}
    nominal = table[0]["nominal_post_change_mean"] if table else None
    lines += ["", "The nominal MPC's post-change RMSE over the same seeds: "
              + ("—" if nominal is None else f"{nominal:.3f} m (mean)") + ". Distinct "
              f"paired ratios per condition (seeds that gave the same experiment share one): "
              f"{', '.join(map(str, sorted(distinct))) or '—'}.", "",
              f"Produced by `{cmd}`."]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    """Write DIR/ablations.md and DIR/ablations.json from DIR/campaign.json."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("dir", type=Path, help="an ablation campaign's output directory")
    args = p.parse_args(argv)
    path = args.dir / "campaign.json"
    if not path.is_file():
        print(f"error: {path} not found: run the campaign (or `pmpc-offboard campaign report "
              f"{args.dir}`) first", file=sys.stderr)
        return 2
    report = json.loads(path.read_text())
    table = rows(report)
    if not table:
        print(f"error: {path} has no '{CONTROLLER}' runs", file=sys.stderr)
        return 2
    cmd = f"python tools/ablation_summary.py {args.dir}"
    text = markdown(report, table, cmd)
    (args.dir / "ablations.md").write_text(text)
    (args.dir / "ablations.json").write_text(json.dumps(table, indent=1, sort_keys=True) + "\n")
    sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
