"""Suite item 1 (step_time): MPC step time per solver and horizon, over a real closed-loop flight.

One flight per horizon N: the product (LTV-MPC, one persistent Clarabel solver updated in place)
flies the simulator (``sim_bridge``: plant at 1 kHz, PX4-like autopilot, the chosen scenario)
along the reference through the lead's harness (``experiment.closed_loop.run_closed_loop``).
At every control tick the *same* problem (measured state, targets, previous applied input) is
also solved, in shadow, by

- ``clarabel_exact``: the same LTV-MPC with Clarabel far below the product's tolerance (1e-12,
  iterative refinement on): the QP's solution, against which every solver's first input is
  compared (``u0_diff_to_exact``),
- ``condensed_daqp``: the same LTV-MPC with the condensed active-set backend,
- ``piqp``: the same LTV-MPC with the persistent PIQP backend (``MPCConfig.solver='piqp'``),
- ``clarabel_qpsolvers``: the same LTV-MPC with a fresh Clarabel solve through qpsolvers per step
  (``MPCConfig.persistent_solver=False``),
- ``osqp``, ``proxqp``, ``highs``, ``daqp``: the same LTV-MPC with that solver through qpsolvers
  (``MPCConfig.solver=...``; OSQP, ProxQP and DAQP warm-started from the shifted plan), and
- ``casadi_ipopt``: the CasADi + IPOPT multiple-shooting NMPC (``nmpc_casadi``) on the same
  nominal model equations, horizon, weights and constraints,

each linearised about (or warm-started from) its own previous solution. The order of the solvers
rotates every tick (interleaved), so the machine's load affects them alike and the *ratios* are
measured in one run.
A step is the whole ``solve`` call (linearise + build + solve for the LTV-MPC; guess + IPOPT for
the NMPC), timed with the injected clock.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Final

import numpy as np
from numpy.typing import NDArray

from pmpc_offboard.algorithm.layout import Interface
from pmpc_offboard.algorithm.ltv_mpc import LinearTimeVaryingMPC
from pmpc_offboard.algorithm.mpc_config import MPCConfig
from pmpc_offboard.algorithm.mpc_result import MPCResult, MPCStatus
from pmpc_offboard.algorithm.qp_backends.clarabel import ClarabelBackend, clarabel_settings
from pmpc_offboard.algorithm.quadrotor import nominal_model
from pmpc_offboard.algorithm.references import Reference, reference_from_name
from pmpc_offboard.errors import ConfigError
from pmpc_offboard.experiment.closed_loop import (
    Command,
    run_closed_loop,
    start_in_offboard,
)
from pmpc_offboard.sim_airframe import nominal_params_of
from sim_bridge.core.scenario import named_scenario
from sim_bridge.core.simulation import Simulation

FloatArray = NDArray[np.float64]
_LOG = logging.getLogger(__name__)

#: The product's solver interface (the one every ratio is taken against).
PRODUCT: Final = "clarabel"
SOLVERS: Final = ("clarabel", "clarabel_exact", "condensed_daqp", "piqp", "clarabel_qpsolvers",
                  "osqp", "proxqp", "highs", "daqp", "casadi_ipopt")
#: The reference of the exactness check: Clarabel solved far below the product's tolerance.
EXACT: Final = "clarabel_exact"
#: [s] step-time targets of the LTV-MPC at N = 20 (cold step: linearise + build + solve)
STEP_P50_TARGET_MS: Final = 1.0
STEP_P99_TARGET_MS: Final = 2.0


@dataclass(frozen=True)
class StepTimeConfig:
    """What item 1 measures."""

    #: horizons N
    horizons: tuple[int, ...] = (10, 20, 40)
    #: solver interfaces; the first must be the product ('clarabel'), which flies
    solvers: tuple[str, ...] = SOLVERS
    #: [s] flight length per horizon
    duration_s: float = 10.0
    #: control interface
    interface: Interface = Interface.ATTITUDE
    #: simulator scenario (``named_scenario``)
    scenario: str = "paper"
    #: reference name (``reference_from_name``)
    trajectory: str = "helix"
    #: [Hz] control rate
    control_rate_hz: float = 50.0
    #: [m] start altitude
    start_altitude_m: float = 1.0
    seed: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "interface", Interface(self.interface))
        if not self.horizons or any(not (isinstance(n, int) and 1 <= n <= 200)
                                    for n in self.horizons):
            raise ConfigError(f"horizons must be integers in [1, 200], got {self.horizons!r}")
        unknown = [s for s in self.solvers if s not in SOLVERS]
        if unknown or not self.solvers or self.solvers[0] != PRODUCT:
            raise ConfigError(f"solvers must start with {PRODUCT!r} and be among {SOLVERS}, "
                              f"got {self.solvers!r}")
        for name in ("duration_s", "control_rate_hz"):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v > 0):
                raise ConfigError(f"{name} must be > 0, got {v!r}")


def available_solvers() -> tuple[str, ...]:
    """Return the solver interfaces whose packages are installed (the product always is)."""
    import importlib.util

    needs = {"clarabel": "clarabel", "clarabel_exact": "clarabel", "condensed_daqp": "daqp",
             "piqp": "piqp",
             "clarabel_qpsolvers": "clarabel", "osqp": "osqp", "proxqp": "proxsuite",
             "highs": "highspy", "daqp": "daqp", "casadi_ipopt": "casadi"}
    return tuple(s for s in SOLVERS if importlib.util.find_spec(needs[s]) is not None)


def percentiles(samples_s: Sequence[float] | FloatArray) -> dict[str, float]:
    """Return p50 / p99 / max / mean in ms of time samples in s."""
    a = np.asarray(samples_s, dtype=float) * 1e3
    if a.size == 0:
        return {"p50_ms": math.nan, "p99_ms": math.nan, "max_ms": math.nan, "mean_ms": math.nan}
    return {
        "p50_ms": float(np.percentile(a, 50)),
        "p99_ms": float(np.percentile(a, 99)),
        "max_ms": float(np.max(a)),
        "mean_ms": float(np.mean(a)),
    }


class _Solver:
    """One solver interface behind a common ``solve(x, targets, u_prev) -> MPCResult``."""

    def __init__(self, name: str, cfg: MPCConfig, model: Any, clock: Callable[[], float]) -> None:
        self.name = name
        self._model = model
        self._ltv: LinearTimeVaryingMPC | None = None
        self._nmpc: Any = None
        if name == "casadi_ipopt":
            from pmpc_offboard.bench.nmpc_casadi import CasadiNMPC

            self._nmpc = CasadiNMPC(cfg, model, time_fn=clock)
        else:
            over: dict[str, Any] = {"solver": name}
            if name == "clarabel_qpsolvers":
                over = {"solver": "clarabel", "persistent_solver": False}
            elif name == EXACT:
                over = {"solver": "clarabel", "solver_tol": 1e-12, "solver_max_iter": 300}
            solver_cfg = MPCConfig(**{**_cfg_dict(cfg), **over})
            backend = None
            if name == EXACT:  # with iterative refinement of the KKT solves (off in the product)
                settings = clarabel_settings(solver_cfg)
                settings["iterative_refinement_enable"] = True
                backend = ClarabelBackend(settings)
            self._ltv = LinearTimeVaryingMPC(solver_cfg, time_fn=clock, backend=backend)

    def solve(self, x: FloatArray, targets: FloatArray, u_prev: FloatArray | None) -> MPCResult:
        if self._ltv is not None:
            return self._ltv.solve(x, targets, self._model, u_prev)
        result: MPCResult = self._nmpc.solve(x, targets, u_prev)
        return result


def _cfg_dict(cfg: MPCConfig) -> dict[str, Any]:
    from dataclasses import fields

    return {f.name: getattr(cfg, f.name) for f in fields(cfg)}


class ShadowController:
    """The product MPC flying, the other solver interfaces solving the same problem in shadow."""

    name = "clarabel+shadows"

    def __init__(
        self,
        solvers: Sequence[_Solver],
        reference: Reference,
        horizon: int,
        dt_s: float,
    ) -> None:
        """Fly ``solvers[0]``; time all of them on each tick, in rotating order."""
        self._solvers = list(solvers)
        self._ref = reference
        self._n = horizon
        self._dt = dt_s
        self._u_prev: FloatArray | None = None
        self._tick = 0
        self.times_s: dict[str, list[float]] = {s.name: [] for s in solvers}
        self.solved: dict[str, int] = {s.name: 0 for s in solvers}
        self.iterations: dict[str, list[int]] = {s.name: [] for s in solvers}
        #: largest |u0 − u0_product| per tick, per shadow solver (agreement check)
        self.u0_diff: dict[str, list[float]] = {s.name: [] for s in solvers[1:]}
        #: largest |u0 − u0_exact| per tick, per solver (exactness check; with ``EXACT`` run)
        self.u0_diff_exact: dict[str, list[float]] = {s.name: [] for s in solvers
                                                      if s.name != EXACT}

    def step(self, t_s: float, state: FloatArray, sim: Simulation) -> Command:
        """Return the product's first input; record every solver's step time."""
        targets = np.asarray(self._ref.target_states(t_s + self._dt * np.arange(1, self._n + 1)))
        k = self._tick % len(self._solvers)
        order = self._solvers[k:] + self._solvers[:k]
        results: dict[str, MPCResult] = {}
        for s in order:
            res = s.solve(state, targets, self._u_prev)
            results[s.name] = res
            self.times_s[s.name].append(res.total_time_s)
            self.solved[s.name] += int(res.status is MPCStatus.SOLVED)
            self.iterations[s.name].append(res.solver_iterations)
        product = results[self._solvers[0].name]
        for s in self._solvers[1:]:
            self.u0_diff[s.name].append(float(np.max(np.abs(results[s.name].u0 - product.u0))))
        exact = results.get(EXACT)
        if exact is not None and exact.status is MPCStatus.SOLVED:
            for name in self.u0_diff_exact:
                self.u0_diff_exact[name].append(float(np.max(np.abs(results[name].u0
                                                                    - exact.u0))))
        self._u_prev = product.u0.copy()
        self._tick += 1
        return Command(u=product.u0, fallback=product.status is not MPCStatus.SOLVED,
                       mpc_time_s=product.total_time_s)


def run_step_time_benchmark(
    config: StepTimeConfig | None = None,
    *,
    progress: Callable[[str, float], None] | None = None,
    clock: Callable[[], float] = time.perf_counter,
) -> dict[str, Any]:
    """Return item 1's figures: per horizon and solver p50/p99/max (ms) and ratios to Clarabel.

    ``result['horizons'][str(N)][solver]`` holds the percentiles, ``solved_fraction``,
    ``ratio_p50`` / ``ratio_p99`` (solver time / product time) and ``paired_ratio_median`` (median
    over ticks of the per-tick ratio, robust to load changes); ``result['targets']`` the
    targets (product ≥ 10× faster than the NMPC at N = 20, product p99 ≤ 10 ms).
    """
    cfg = config if config is not None else StepTimeConfig()
    dt = 1.0 / cfg.control_rate_hz
    center = (0.0, 0.0, -cfg.start_altitude_m)
    reference = reference_from_name(cfg.trajectory, center_ned_m=center)
    out: dict[str, Any] = {"config": {
        "horizons": list(cfg.horizons), "solvers": list(cfg.solvers),
        "duration_s": cfg.duration_s, "interface": cfg.interface.value,
        "scenario": cfg.scenario, "trajectory": cfg.trajectory,
        "control_rate_hz": cfg.control_rate_hz, "seed": cfg.seed,
    }, "horizons": {}}
    for n in cfg.horizons:
        sim = Simulation(scenario=named_scenario(cfg.scenario, seed=cfg.seed), seed=cfg.seed)
        start_in_offboard(sim, center)
        model = nominal_model(cfg.interface, nominal_params_of(sim), dt)
        mpc_cfg = MPCConfig(interface=cfg.interface, horizon=n)
        solvers = [_Solver(name, mpc_cfg, model, clock) for name in cfg.solvers]
        ctl = ShadowController(solvers, reference, n, dt)

        def tick(t: float, n_: int = n) -> None:
            if progress is not None:
                progress(f"step time N={n_}", t / cfg.duration_s)

        rec = run_closed_loop(sim, ctl, reference, cfg.interface, cfg.duration_s,
                              cfg.control_rate_hz, progress=tick, clock=clock)
        pos_err = np.linalg.norm(rec.state[:, :3] - rec.reference[:, :3], axis=1)
        per: dict[str, Any] = {"flight_rmse_m": float(np.sqrt(np.mean(pos_err**2)))}
        base = np.asarray(ctl.times_s[PRODUCT])
        base_pct = percentiles(base)
        for name in cfg.solvers:
            t = np.asarray(ctl.times_s[name])
            pct: dict[str, Any] = dict(percentiles(t))
            pct["steps"] = int(t.size)
            pct["solved_fraction"] = ctl.solved[name] / max(t.size, 1)
            pct["solver_iterations_mean"] = float(np.mean(ctl.iterations[name])) if t.size else 0.0
            pct["ratio_p50"] = pct["p50_ms"] / base_pct["p50_ms"]
            pct["ratio_p99"] = pct["p99_ms"] / base_pct["p99_ms"]
            pct["paired_ratio_median"] = float(np.median(t / base)) if t.size else math.nan
            if name in ctl.u0_diff:
                d = np.asarray(ctl.u0_diff[name])
                pct["u0_diff_to_product_max"] = float(d.max()) if d.size else math.nan
                pct["u0_diff_to_product_p50"] = float(np.median(d)) if d.size else math.nan
            if EXACT in cfg.solvers and name in ctl.u0_diff_exact:
                d = np.asarray(ctl.u0_diff_exact[name])
                pct["u0_diff_to_exact_max"] = float(d.max()) if d.size else math.nan
            per[name] = pct
        out["horizons"][str(n)] = per
        _LOG.info("item 1 N=%d: %s", n, {k: round(v["p50_ms"], 2) for k, v in per.items()
                                         if isinstance(v, dict)})
    out["targets"] = _targets(out)
    return out


def _targets(out: dict[str, Any]) -> dict[str, Any]:
    n20 = out["horizons"].get("20")
    if n20 is None:
        return {"note": "N = 20 not measured"}
    prod = n20[PRODUCT]
    t: dict[str, Any] = {
        "product_p99_le_10ms": {"measured_ms": prod["p99_ms"], "target_ms": 10.0,
                                "ok": bool(prod["p99_ms"] <= 10.0)},
    }
    if "casadi_ipopt" in n20:
        r = n20["casadi_ipopt"]["paired_ratio_median"]
        t["product_10x_faster_than_nmpc_n20"] = {"measured_ratio": r, "target_ratio": 10.0,
                                                 "ok": bool(r >= 10.0)}
    # the millisecond step: per LTV-MPC backend, p50 / p99 at N = 20 and the speed-up over the
    # NMPC in this run (absolute figures depend on the machine and its load: see bench.json)
    for name, m in n20.items():
        if not isinstance(m, dict) or name in ("casadi_ipopt", "flight_rmse_m"):
            continue
        entry: dict[str, Any] = {
            "p50_ms": m["p50_ms"], "p99_ms": m["p99_ms"],
            "p50_le_1ms": bool(m["p50_ms"] <= STEP_P50_TARGET_MS),
            "p99_le_2ms": bool(m["p99_ms"] <= STEP_P99_TARGET_MS),
        }
        if "casadi_ipopt" in n20:
            entry["nmpc_over_this_p50"] = n20["casadi_ipopt"]["p50_ms"] / m["p50_ms"]
        if "u0_diff_to_exact_max" in m:
            entry["u0_within_1e-6_of_exact"] = bool(m["u0_diff_to_exact_max"] <= 1e-6)
        t.setdefault("millisecond_step_n20", {})[name] = entry
    return t


def markdown(result: dict[str, Any]) -> str:
    """Return item 1 as a markdown table (ms; ratios are solver / product)."""
    lines = [
        "| N | solver | p50 (ms) | p99 (ms) | max (ms) | ratio p50 | ratio p99 | paired ratio "
        "| solved | max |Δu0| to product | max |Δu0| to exact |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for n, per in result["horizons"].items():
        for name in result["config"]["solvers"]:
            m = per[name]
            diff = m.get("u0_diff_to_product_max")
            dex = m.get("u0_diff_to_exact_max")
            lines.append(
                f"| {n} | {name} | {m['p50_ms']:.2f} | {m['p99_ms']:.2f} | {m['max_ms']:.2f} | "
                f"{m['ratio_p50']:.2f} | {m['ratio_p99']:.2f} | {m['paired_ratio_median']:.2f} | "
                f"{m['solved_fraction']:.3f} | {'—' if diff is None else f'{diff:.3g}'} | "
                f"{'—' if dex is None else f'{dex:.3g}'} |"
            )
    return "\n".join(lines) + "\n"
