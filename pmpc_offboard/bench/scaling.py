"""Suite item 5 (scaling): how MPC step time and learner cost grow with N, pool size 𝒩, width.

- MPC step time (linearise + build + solve, Clarabel, the product) against the horizon N, on the
  nominal model and on a learned model (lstsq, delta target) of each hidden width, flying the
  helix (eq. 27) in closed loop on that same model (``mpc_closed_loop.benchmark_closed_loop``);
- learner cost: one ``ArtificialSystem.fit`` (the update of Alg. 3 step 13, eq. 8–11 or the
  alternatives) against 𝒩 and the hidden width, per method, with the same work budget.

Budgets: a control tick must fit the control period (20 ms at 50 Hz, 10 ms at 100 Hz); the
learner runs beside it, so an update must fit between two updates (``train_every_ticks``
periods) on the other core. ``breaks`` names the smallest size whose p99 (MPC) or median (fit)
exceeds each budget.

Training data are generated from the nominal model under random excitation around hover
(seeded), so the benchmark needs no flight.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any, Final

import numpy as np
from numpy.typing import NDArray

from pmpc_offboard.algorithm.artificial_system import ArtificialSystem
from pmpc_offboard.algorithm.experience_pool import PoolSnapshot
from pmpc_offboard.algorithm.layout import NU, NX, Interface
from pmpc_offboard.algorithm.learner_config import LearnerConfig
from pmpc_offboard.algorithm.mpc_config import MPCConfig
from pmpc_offboard.algorithm.optional_torch import MLP_NEEDS_TORCH, torch_available
from pmpc_offboard.algorithm.quadrotor import DiscreteModel, input_bounds, nominal_model
from pmpc_offboard.bench.mpc_closed_loop import benchmark_closed_loop
from pmpc_offboard.errors import ConfigError

FloatArray = NDArray[np.float64]
_LOG = logging.getLogger(__name__)

#: [Hz] the control rates whose budgets are checked.
RATES_HZ: Final = (50.0, 100.0)


def default_methods() -> tuple[str, ...]:
    """Return the learner methods swept: all four, the MLP only when torch is installed."""
    base = ("paper_gd", "lstsq", "rls")
    return (*base, "mlp_adam") if torch_available() else base


@dataclass(frozen=True)
class ScalingConfig:
    """What item 5 measures."""

    interface: Interface = Interface.ATTITUDE
    #: horizons N of the MPC step-time sweep
    horizons: tuple[int, ...] = (5, 10, 20, 40, 80)
    #: closed-loop MPC steps per horizon
    mpc_steps: int = 150
    #: pool sizes 𝒩 of the learner sweep
    pool_sizes: tuple[int, ...] = (100, 250, 500, 1000, 2000)
    #: hidden widths of the learner sweep (and of the learned-model MPC sweep at N = 20)
    widths: tuple[int, ...] = (16, 32, 64, 128, 256)
    #: learner methods swept
    methods: tuple[str, ...] = field(default_factory=default_methods)
    #: work budget per fit (PMPCConfig.train_budget)
    budget: int = 200
    #: fits timed per point (median reported)
    repeats: int = 3
    #: pool size of the width sweep
    width_pool_size: int = 500
    #: MPC horizon of the learned-model width sweep
    width_horizon: int = 20
    #: control ticks between learner updates (PMPCConfig.train_every_ticks)
    train_every_ticks: int = 25
    seed: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "interface", Interface(self.interface))
        for name in ("horizons", "pool_sizes", "widths"):
            v = getattr(self, name)
            if not v or any(not (isinstance(i, int) and i >= 1) for i in v):
                raise ConfigError(f"{name} must be positive integers, got {v!r}")
        for name in ("mpc_steps", "budget", "repeats", "width_pool_size", "width_horizon",
                     "train_every_ticks"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 1):
                raise ConfigError(f"{name} must be an integer >= 1, got {v!r}")
        if self.mpc_steps < 2:
            raise ConfigError(f"mpc_steps must be >= 2, got {self.mpc_steps}")


def excitation_data(
    model: DiscreteModel, n: int, rng: np.random.Generator
) -> PoolSnapshot:
    """Return ``n`` transitions of ``model`` from random near-hover states under random inputs."""
    x = np.zeros((n, NX))
    x[:, 0:3] = rng.uniform(-2.0, 2.0, (n, 3))
    x[:, 3:6] = rng.uniform(-1.0, 1.0, (n, 3))
    x[:, 6:8] = rng.uniform(-0.3, 0.3, (n, 2))
    x[:, 8] = rng.uniform(-math.pi, math.pi, n)
    x[:, 9:12] = rng.uniform(-0.2, 0.2, (n, 3))
    lo, hi = input_bounds(model.interface)
    u0 = np.asarray(model.trim_input(np.zeros(NX)), dtype=float)
    span = np.where(np.isfinite(hi - lo), (hi - lo) / 2.0, 1.0)
    u = u0 + rng.uniform(-0.3, 0.3, (n, NU)) * span
    u = np.clip(u, lo, hi)
    if model.interface is Interface.ATTITUDE:
        u[:, 3] = x[:, 8] + rng.uniform(-0.3, 0.3, n)
    return PoolSnapshot.from_arrays(x, u, np.asarray(model.predict(x, u), dtype=float))


def _learner_config(method: str, width: int) -> LearnerConfig:
    if method == "paper_gd":
        return LearnerConfig.paper(hidden_units=width)
    if method == "mlp_adam":
        return LearnerConfig(method="mlp_adam", mlp_hidden=(width, width))
    return LearnerConfig(method=method, hidden_units=width)


def _time_fit(
    method: str, width: int, snap: PoolSnapshot, cfg: ScalingConfig, dt: float,
    nominal: DiscreteModel, clock: Callable[[], float],
) -> float:
    times = []
    for r in range(cfg.repeats):
        learner = ArtificialSystem(_learner_config(method, width), interface=cfg.interface,
                                   dt_s=dt, nominal=nominal)
        if method == "rls" and r == 0:
            learner.fit(snap)  # rls absorbs rows incrementally: time a steady-state update
        t0 = clock()
        learner.fit(snap, budget=cfg.budget)
        times.append(clock() - t0)
    return float(np.median(times)) * 1e3


def run_scaling_benchmark(
    config: ScalingConfig | None = None,
    *,
    progress: Callable[[str, float], None] | None = None,
    clock: Callable[[], float] = time.perf_counter,
) -> dict[str, Any]:
    """Return item 5's sweeps and where the 50 / 100 Hz budgets break (module docstring)."""
    cfg = config if config is not None else ScalingConfig()
    rng = np.random.default_rng(cfg.seed)
    nominal = nominal_model(cfg.interface)
    dt = nominal.dt_s
    total = len(cfg.horizons) + len(cfg.widths) * (1 + len(cfg.methods)) + \
        len(cfg.pool_sizes) * len(cfg.methods)
    done = 0

    def tick(label: str) -> None:
        nonlocal done
        done += 1
        if progress is not None:
            progress(label, done / total)

    mpc_n: dict[str, Any] = {}
    for n in cfg.horizons:
        rep = benchmark_closed_loop(MPCConfig(interface=cfg.interface, horizon=n),
                                    steps=cfg.mpc_steps, model=nominal, time_fn=clock)
        mpc_n[str(n)] = {"p50_ms": rep.total_ms_p50, "p99_ms": rep.total_ms_p99,
                         "linearize_p50_ms": rep.linearize_ms_p50,
                         "solve_p50_ms": rep.solve_ms_p50, "solved_fraction": rep.solved_fraction}
        tick(f"MPC N={n}")

    big = excitation_data(nominal, max(max(cfg.pool_sizes), cfg.width_pool_size), rng)

    def head(k: int) -> PoolSnapshot:
        return PoolSnapshot(big.s[:k], big.u[:k], big.s_next[:k])

    mpc_w: dict[str, Any] = {}
    for w in cfg.widths:
        learner = ArtificialSystem(LearnerConfig(method="lstsq", hidden_units=w),
                                   interface=cfg.interface, dt_s=dt, nominal=nominal)
        learner.fit(head(cfg.width_pool_size))
        rep = benchmark_closed_loop(MPCConfig(interface=cfg.interface, horizon=cfg.width_horizon),
                                    steps=cfg.mpc_steps, model=learner.model(), time_fn=clock)
        mpc_w[str(w)] = {"p50_ms": rep.total_ms_p50, "p99_ms": rep.total_ms_p99,
                         "linearize_p50_ms": rep.linearize_ms_p50,
                         "solve_p50_ms": rep.solve_ms_p50, "solved_fraction": rep.solved_fraction}
        tick(f"learned-model MPC width={w}")

    fit_pool: dict[str, dict[str, float]] = {m: {} for m in cfg.methods}
    default_width = LearnerConfig().hidden_units
    for m in cfg.methods:  # warm-up (first torch / BLAS call pays one-off set-up), discarded
        _time_fit(m, min(cfg.widths), head(min(cfg.pool_sizes)), replace(cfg, repeats=1), dt,
                  nominal, clock)
    for m in cfg.methods:
        for k in cfg.pool_sizes:
            fit_pool[m][str(k)] = _time_fit(m, default_width, head(k), cfg, dt, nominal, clock)
            tick(f"fit {m} pool={k}")
    fit_width: dict[str, dict[str, float]] = {m: {} for m in cfg.methods}
    for m in cfg.methods:
        for w in cfg.widths:
            fit_width[m][str(w)] = _time_fit(m, w, head(cfg.width_pool_size), cfg, dt, nominal,
                                             clock)
            tick(f"fit {m} width={w}")

    breaks: dict[str, Any] = {}
    for hz in RATES_HZ:
        period_ms = 1e3 / hz
        update_ms = period_ms * cfg.train_every_ticks

        def first_over(table: dict[str, Any], key: str, limit: float) -> int | None:
            over = [int(s) for s, v in table.items() if v[key] > limit]
            return min(over) if over else None

        breaks[f"{int(hz)}Hz"] = {
            "tick_budget_ms": period_ms,
            "update_budget_ms": update_ms,
            "mpc_horizon_breaks_at": first_over(mpc_n, "p99_ms", period_ms),
            "learned_mpc_width_breaks_at": first_over(mpc_w, "p99_ms", period_ms),
            "fit_pool_breaks_at": {
                m: min([int(k) for k, v in t.items() if v > update_ms], default=None)
                for m, t in fit_pool.items()},
            "fit_width_breaks_at": {
                m: min([int(k) for k, v in t.items() if v > update_ms], default=None)
                for m, t in fit_width.items()},
        }
    return {
        "config": {"interface": cfg.interface.value, "horizons": list(cfg.horizons),
                   "pool_sizes": list(cfg.pool_sizes), "widths": list(cfg.widths),
                   "methods": list(cfg.methods), "budget": cfg.budget,
                   "mpc_steps": cfg.mpc_steps, "width_pool_size": cfg.width_pool_size,
                   "width_horizon": cfg.width_horizon,
                   "train_every_ticks": cfg.train_every_ticks},
        "mpc_step_vs_horizon": mpc_n,
        "learned_mpc_step_vs_width": mpc_w,
        "fit_ms_vs_pool_size": fit_pool,
        "fit_ms_vs_width": fit_width,
        "breaks": breaks,
        "not_run": ({} if torch_available() or "mlp_adam" in cfg.methods
                    else {"mlp_adam": MLP_NEEDS_TORCH}),
    }


def _f(v: Any) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "—"
    return f"{v:.3g}" if isinstance(v, float) else str(v)


def markdown(result: dict[str, Any]) -> str:
    """Return item 5 as markdown tables."""
    lines = ["MPC step (Clarabel, nominal model) vs horizon N:", "",
             "| N | p50 (ms) | p99 (ms) | linearise p50 | solve p50 |", "|---|---|---|---|---|"]
    for n, v in result["mpc_step_vs_horizon"].items():
        lines.append(f"| {n} | {_f(v['p50_ms'])} | {_f(v['p99_ms'])} | "
                     f"{_f(v['linearize_p50_ms'])} | {_f(v['solve_p50_ms'])} |")
    lines += ["", f"MPC step on a learned model (lstsq) vs hidden width, "
              f"N = {result['config']['width_horizon']}:", "",
              "| width | p50 (ms) | p99 (ms) | linearise p50 | solve p50 |",
              "|---|---|---|---|---|"]
    for w, v in result["learned_mpc_step_vs_width"].items():
        lines.append(f"| {w} | {_f(v['p50_ms'])} | {_f(v['p99_ms'])} | "
                     f"{_f(v['linearize_p50_ms'])} | {_f(v['solve_p50_ms'])} |")
    for title, key in (("pool size 𝒩", "fit_ms_vs_pool_size"), ("hidden width", "fit_ms_vs_width")):
        table = result[key]
        cols = list(next(iter(table.values())).keys())
        lines += ["", f"Learner update (one fit, ms, median) vs {title}:", "",
                  "| method | " + " | ".join(cols) + " |", "|---" * (len(cols) + 1) + "|"]
        for m, t in table.items():
            lines.append(f"| {m} | " + " | ".join(_f(t[c]) for c in cols) + " |")
    lines += ["", "Where the budgets break (smallest size over budget; — = none in the sweep):", ""]
    for rate, b in result["breaks"].items():
        lines.append(f"- {rate}: tick {b['tick_budget_ms']:.0f} ms -> MPC horizon N = "
                     f"{_f(b['mpc_horizon_breaks_at'])}, learned-model width = "
                     f"{_f(b['learned_mpc_width_breaks_at'])}; update {b['update_budget_ms']:.0f} "
                     f"ms -> fit pool {b['fit_pool_breaks_at']}, width {b['fit_width_breaks_at']}")
    for name, why in result.get("not_run", {}).items():
        lines += ["", f"Not run: {name} ({why})."]
    return "\n".join(lines) + "\n"
