"""The paper's own method in the reproduction, and what its learner did in flight.

Two controllers of ``reproduce`` (and so of campaigns) fly the paper's artificial system
(``ExperimentConfig.paper_learner``, by default ``LearnerConfig.paper()``: eq. (6) on
T_k = [S_k, U_k], state target, Φ and Ψ sigmoid, output weights by the gradient rule (10) with
l_m = 0.01, the stop test (11), the bound (18) checked):

- ``pmpc_paper``: Alg. 1–3 as written. Every control tick (Alg. 3 step 13) the learner runs
  eq. (10) on the experience pool until (11) holds or ``ITERATIONS_PER_TICK`` gradient steps
  are spent, warm-started from the previous weights; the MPC plans with the artificial system
  as soon as it exists (no gate, trust region, transient filter, watchdog or delay
  compensation: ``PMPCConfig.ablate`` = every layer). Alg. 1 collects a full data set Ω_k of
  𝒩 transitions before its first training, so the first fit comes when the pool is full
  (𝒩 = 250, 5 s); until then there is no artificial system and the MPC plans with the
  nominal model, as every baseline does.
- ``pmpc_paper_gated``: the same learner and schedule behind the product's layers (held-out
  gate, watchdog, trust region, transient filter), as ``pmpc`` flies its own learner.

``FitLog`` collects the learner's ``FitReport`` of every fit (the ``ParallelMPC`` fit observer)
and summarises them for ``summary.json``: how often (11) held, the bound (18), the iterations
and the conditioning of eq. (10) (``learner_conditioning``).
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any, Final

import numpy as np

from pmpc_offboard.algorithm.gate import GateReport
from pmpc_offboard.algorithm.learner_config import FitReport, LearnerConfig
from pmpc_offboard.algorithm.pmpc_config import ABLATIONS, ModelSelection, PMPCConfig

#: The controllers of this module.
PAPER_CONTROLLERS: Final = ("pmpc_paper", "pmpc_paper_gated")
#: Gradient steps of eq. (10) per control tick, when the stop test (11) does not end them
#: first: 200 at 50 Hz is 10,000 steps per second of flight (≈ 13 ms per tick here).
ITERATIONS_PER_TICK: Final = 200


def paper_pmpc_config(base: PMPCConfig, gated: bool) -> PMPCConfig:
    """Return ``base`` with the paper's training schedule; without the product's layers.

    ``gated`` False: ``pmpc_paper`` (no layer); True: ``pmpc_paper_gated`` (every layer).
    """
    schedule = replace(base, train_every_ticks=1, train_budget=ITERATIONS_PER_TICK,
                       min_train_samples=base.pool_capacity)
    if gated:
        # the gate holds the newest transitions out of each fit: the first fit, on a full
        # pool, trains on the rest
        g = base.gate
        held = max(g.min_holdout, round(g.holdout_fraction * base.pool_capacity))
        return replace(schedule, model_selection=ModelSelection.GATE, ablate=frozenset(),
                       min_train_samples=base.pool_capacity - held)
    # Alg. 3 stores every transition: no ground guard of the pool either (the MPC, and with it
    # its altitude floor, is the run's, as for every controller)
    return replace(schedule, model_selection=ModelSelection.LEARNED,
                   ablate=frozenset(ABLATIONS), pool_ground_guard=False)


class FitLog:
    """The reports of every fit of one run (pass it as ``ParallelMPC.fit_observer``)."""

    def __init__(self, learner: LearnerConfig) -> None:
        """Collect the fits of a learner configured by ``learner``."""
        self.learner = learner
        self.reports: list[FitReport] = []
        #: the gate's evaluation of each model version: (learned error, nominal error, passed)
        self.gates: dict[int, tuple[float, float, bool]] = {}

    def __call__(self, report: object) -> None:
        """Record one fit's report (anything else is ignored)."""
        if isinstance(report, FitReport):
            self.reports.append(report)

    def note_gate(self, gate: GateReport) -> None:
        """Record the gate's evaluation of a model version (seen in a ``ControlStep``)."""
        self.gates[gate.version] = (gate.learned_error, gate.nominal_error, gate.use_learned)

    def summary(self) -> dict[str, Any]:
        """Return what the learner did, for ``summary.json`` (``learner`` of a controller).

        ``fits``; ``stop_test_held`` (fits ended by their criterion: (11) ≤ ζ for the paper's
        rule, an exact solve for lstsq) and its ``stop_test_held_fraction``;
        ``stop_test_value`` {p50, min, max} (left side of (11)); ``iterations`` {p50, max};
        ``learning_rate`` and ``learning_rate_bound`` {min, p50} of (18) with
        ``bound_held_fraction`` (fits where l_m < bound); ``train_error`` {first, p50, last}
        (E_m of eq. 9 after the fit); with the paper's rule also ``optimal_train_error`` and
        ``hold_train_error`` {first, p50, last} (E_m at the exact minimiser, and of predicting
        S_{k+1} = S_k) and ``gram_condition`` {first, p50, max}, ``excited_directions`` p50.
        ``first`` is the first fit's (before any flight on the learned model). Under the
        gate: ``gate`` {``evaluations``, ``passed``, ``learned_error``, ``nominal_error``
        (p50 of the gate errors, ``gate.gate_error``)}.
        """
        r = self.reports
        cfg = self.learner
        gate: dict[str, Any] | None = None
        if self.gates:
            g = list(self.gates.values())
            gate = {"evaluations": len(g), "passed": sum(p for _, _, p in g),
                    "learned_error": _spread([a for a, _, _ in g], ("p50",))["p50"],
                    "nominal_error": _spread([b for _, b, _ in g], ("p50",))["p50"]}
        out: dict[str, Any] = {
            "method": cfg.method,
            "target": cfg.target,
            "zeta": cfg.zeta,
            "learning_rate": cfg.learning_rate if cfg.method == "paper_gd" else None,
            "fits": len(r),
            "gate": gate,
        }
        if not r:
            return out
        held = sum(bool(x.converged) for x in r)
        out["stop_test_held"] = held
        out["stop_test_held_fraction"] = held / len(r)
        out["stop_test_value"] = _spread([x.stop_test_value for x in r], ("p50", "min", "max"))
        out["iterations"] = _spread([float(x.iterations) for x in r], ("p50", "max"))
        out["train_error"] = _spread([x.train_error for x in r], ("first", "p50", "last"))
        bounds = [x.learning_rate_bound for x in r if x.learning_rate_bound is not None]
        if bounds:
            out["learning_rate_bound"] = _spread(bounds, ("min", "p50"))
            out["bound_held_fraction"] = float(np.mean(np.array(bounds) > cfg.learning_rate))
        diags = [x.conditioning for x in r if x.conditioning is not None]
        if diags:
            out["gram_condition"] = _spread([d.gram_condition for d in diags],
                                            ("first", "p50", "max"))
            out["excited_directions"] = float(np.median([d.excited_directions for d in diags]))
            out["optimal_train_error"] = _spread([d.optimal_train_error for d in diags],
                                                 ("first", "p50", "last"))
            out["hold_train_error"] = _spread([d.hold_train_error for d in diags],
                                              ("first", "p50", "last"))
        return out


def _spread(values: list[float], keys: tuple[str, ...]) -> dict[str, float | None]:
    a = np.asarray([v for v in values if math.isfinite(v)], dtype=float)
    if a.size == 0:
        return {k: None for k in keys}
    pick = {"p50": lambda: np.median(a), "min": lambda: np.min(a), "max": lambda: np.max(a),
            "first": lambda: a[0], "last": lambda: a[-1]}
    return {k: float(pick[k]()) for k in keys}
