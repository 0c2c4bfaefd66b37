"""The reproduction's targets for ``pmpc`` and the text of ``results.md``.

Every target can fail. A target is not measurable (``ok`` None) only when a controller it
compares with was not run, or its window lies beyond the end of the run; a figure that exists
but never came (no convergence, no recovery back to the pre-event level) fails it, and so does
every target of a ``pmpc`` run that diverged (``metrics.divergence``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from pmpc_offboard.experiment.report import fmt_number, results_table

#: (name, pmpc's figure, the baseline's, its figure, largest ratio) of the ratio targets
_RATIOS: tuple[tuple[str, tuple[str, ...], str, float], ...] = (
    ("post_change_vs_nominal", ("rmse_m", "post_change"), "nominal_mpc", 0.5),
    ("post_change_no_worse_than_nominal", ("rmse_m", "post_change"), "nominal_mpc", 1.05),
    ("change_transient_vs_nominal", ("rmse_m", "change_transient"), "nominal_mpc", 1.0),
    ("full_vs_oracle", ("rmse_m", "full"), "oracle_mpc", 1.3),
    ("post_disturbance_vs_oracle", ("rmse_m", "post_disturbance"), "oracle_mpc", 1.5),
    ("disturbance_transient_vs_oracle", ("rmse_m", "disturbance_transient"), "oracle_mpc", 1.5),
)
#: [m] pmpc may come this much closer to the ground than the nominal MPC on the same seed
ALTITUDE_MARGIN_M = 0.1


def _get(per: Mapping[str, Any], c: str, *keys: str) -> float | None:
    v: Any = per.get(c)
    for k in keys:
        if not isinstance(v, Mapping):
            return None
        v = v.get(k)
    return float(v) if isinstance(v, int | float) and math.isfinite(v) else None


def _has(per: Mapping[str, Any], c: str, *keys: str) -> bool:
    """Return True if the key path exists (its value may be None: measured as never)."""
    v: Any = per.get(c)
    for k in keys:
        if not isinstance(v, Mapping) or k not in v:
            return False
        v = v[k]
    return True


def evaluate_targets(per: Mapping[str, Mapping[str, Any]]) -> dict[str, Any]:
    """Return the targets with what was measured and pass/fail (module docstring).

    Each entry: ``ratio`` or ``value``, ``target`` (the goal), ``ok`` (True, False, None =
    not measurable) and, when it failed without a number, ``note`` (why).
    """
    t: dict[str, Any] = {}
    pm = per.get("pmpc")
    diverged = bool(pm.get("diverged")) if isinstance(pm, Mapping) else False
    why_diverged = (f"pmpc diverged at {_get(per, 'pmpc', 'diverged_at_s')} s "
                    f"({pm.get('divergence_reason')})" if diverged and pm else None)

    def verdict(ok: bool | None) -> bool | None:
        return False if diverged and pm is not None else ok

    for name, keys, base, goal in _RATIOS:
        a, b = _get(per, "pmpc", *keys), _get(per, base, *keys)
        r = a / b if a is not None and b not in (None, 0.0) else None
        t[name] = {"ratio": r, "target": goal, "ok": verdict(None if r is None else r <= goal)}
    pc = _get(per, "pmpc", "rmse_m", "post_change")
    fz = _get(per, "frozen_nn_mpc", "rmse_m", "post_change")
    t["post_change_below_frozen"] = {"pmpc": pc, "frozen": fz, "target": "< frozen",
                                     "ok": verdict(None if pc is None or fz is None else pc < fz)}
    for name, keys, goal in (("convergence_s", ("convergence_time_s",), 15.0),
                             ("recovery_change_s", ("recovery_time_s", "change"), 3.0),
                             ("recovery_disturbance_s", ("recovery_time_s", "disturbance"), 3.0)):
        v = _get(per, "pmpc", *keys)
        entry: dict[str, Any] = {"value": v, "target": goal}
        if v is not None:
            entry["ok"] = verdict(v <= goal)
        elif _has(per, "pmpc", *keys):  # measured, and it never came
            entry["ok"] = False
            entry["note"] = "never" if keys[0] == "convergence_time_s" else (
                "never back to the pre-event level")
        else:
            entry["ok"] = None
        t[name] = entry
    p99 = _get(per, "pmpc", "step_time_ms", "p99")
    t["step_p99_ms"] = {"value": p99, "target": 10.0,
                        "ok": verdict(None if p99 is None else p99 <= 10.0)}
    lo, lo_nom = _get(per, "pmpc", "min_altitude_m"), _get(per, "nominal_mpc", "min_altitude_m")
    t["min_altitude_vs_nominal_m"] = {
        "value": None if lo is None or lo_nom is None else lo - lo_nom,
        "target": -ALTITUDE_MARGIN_M,
        "ok": None if lo is None or lo_nom is None else lo >= lo_nom - ALTITUDE_MARGIN_M,
    }
    t["no_divergence"] = {"value": _get(per, "pmpc", "diverged_at_s"), "target": "none",
                          "ok": None if pm is None else not diverged}
    if why_diverged:
        t["no_divergence"]["note"] = why_diverged
    return t


def results_md(header: str, settings: str, per: Mapping[str, Mapping[str, Any]],
               targets: Mapping[str, Any]) -> str:
    """Return ``results.md``: the settings, the table, divergences, the learners, the targets."""
    lines = [header, "", settings, "", results_table(per)]
    lost = [(n, m) for n, m in per.items() if m.get("diverged")]
    if lost:
        lines += ["## Diverged runs", "",
                  "Diverged: 3-D position error above the bound, ground contact, or a "
                  "simulation that left its physical bounds (`metrics.divergence`).", "",
                  "| controller | diverged at (s) | reason | lowest altitude (m) |",
                  "|---|---|---|---|"]
        for n, m in lost:
            lines.append(f"| {n} | {_fmt(m.get('diverged_at_s'), 2)} | "
                         f"{m.get('divergence_reason')} | {_fmt(m.get('min_altitude_m'), 2)} |")
        lines.append("")
    learners = [(n, m["learner"]) for n, m in per.items() if m.get("learner")]
    if learners:
        lines += ["## Learners", "",
                  "Fits; how many ended by their criterion (the stop test (11) for the paper's "
                  "gradient rule, an exact solve for least squares); the gate's verdicts; the "
                  "learned model's share of the ticks; for the gradient rule the bound (18), "
                  "the condition number of ΨᵀΨ/𝒩 and the training error E_m (eq. 9) against "
                  "its exact minimum and against predicting S_{k+1} = S_k (first fit / "
                  "median).", "",
                  "| controller | learner | fits | criterion held | gate passed | learned "
                  "share | l_m vs bound (18) | cond(ΨᵀΨ/𝒩) | E_m | E_m min | E_m no-change |",
                  "|---|---|---|---|---|---|---|---|---|---|---|"]
        for n, lr in learners:
            gate = lr.get("gate") or {}
            share = per[n].get("learned_fraction")
            bound = (lr.get("learning_rate_bound") or {}).get("min")
            lm = lr.get("learning_rate")
            bnd = "—" if bound is None or lm is None else f"{lm:g} vs {bound:.3g}"
            lines.append(
                f"| {n} | {lr.get('method')}/{lr.get('target')} | {lr.get('fits')} | "
                f"{lr.get('stop_test_held', 0)} | "
                f"{_fmt(gate.get('passed'))} / {_fmt(gate.get('evaluations'))} | "
                f"{_fmt(share, 2)} | {bnd} | {_pair(lr.get('gram_condition'))} | "
                f"{_pair(lr.get('train_error'))} | {_pair(lr.get('optimal_train_error'))} | "
                f"{_pair(lr.get('hold_train_error'))} |")
        lines.append("")
    lines += ["## Targets (pmpc)", "", "| target | measured | goal | met |", "|---|---|---|---|"]
    for name, tg in targets.items():
        measured = tg.get("ratio", tg.get("value", tg.get("pmpc")))
        ok = {True: "yes", False: "**no**", None: "—"}[tg.get("ok")]
        shown = tg.get("note") if measured is None and tg.get("note") else _fmt(measured)
        lines.append(f"| {name} | {shown} | {tg.get('target')} | {ok} |")
    return "\n".join(lines) + "\n"


def _fmt(v: Any, digits: int = 3) -> str:
    return fmt_number(v, digits, "g")


def _pair(spread: Any) -> str:
    if not isinstance(spread, Mapping):
        return "—"
    return f"{_fmt(spread.get('first'))} / {_fmt(spread.get('p50'))}"
