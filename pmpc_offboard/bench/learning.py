"""Suite item 3 (learning): how fast each learner variant re-learns the dynamics after a change.

Data: one closed-loop flight of the nominal MPC (5 % wrong parameters, like the paper's
baseline) in the simulator through the reproduction's closed-loop harness
(``experiment/closed_loop.py``), with a scenario that changes the dynamics at ``change_t_s``
(default ``PAPER_CHANGE_ONLY``: mass +30 % and rotor 1 −15 % at 10 s). The transitions (S_{k−1},
U_{k−1}, S_k) of that flight are replayed in order into an experience pool of capacity 𝒩 (eq. 7,
Alg. 3 steps 7–12). After the change, every ``update_every`` new transitions, each variant is
fitted on the pool snapshot (Alg. 3 step 13: eq. 8–11 or the alternatives) with the same work
budget, and its ``horizon``-step open-loop position error is measured on a held-out segment at
the end of the flight (never in a pool). Reported per variant: the error curve, the time and
data after the change needed to reach the threshold, and the compute per update. The threshold
is ``threshold_factor`` × the same error of the *oracle* nominal model (eq. 1 + inner loop with
the plant's true post-change parameters) unless given in metres.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Final

import numpy as np
from numpy.typing import NDArray

from pmpc_offboard.algorithm.artificial_system import ArtificialSystem
from pmpc_offboard.algorithm.experience_pool import PoolSnapshot
from pmpc_offboard.algorithm.layout import ANGLE_INDICES, POS, Interface
from pmpc_offboard.algorithm.learner_config import LearnerConfig
from pmpc_offboard.algorithm.ltv_mpc import LinearTimeVaryingMPC
from pmpc_offboard.algorithm.mpc_config import MPCConfig
from pmpc_offboard.algorithm.mpc_result import MPCStatus
from pmpc_offboard.algorithm.optional_torch import MLP_NEEDS_TORCH, torch_available
from pmpc_offboard.algorithm.quadrotor import DiscreteModel, nominal_model
from pmpc_offboard.algorithm.references import Reference, reference_from_name
from pmpc_offboard.errors import ConfigError
from pmpc_offboard.experiment.closed_loop import (
    Command,
    oracle_params,
    run_closed_loop,
    start_in_offboard,
)
from pmpc_offboard.sim_airframe import nominal_params_of
from sim_bridge.core.scenario import Scenario, named_scenario, scenario_from_dict
from sim_bridge.core.simulation import Simulation

FloatArray = NDArray[np.float64]
_LOG = logging.getLogger(__name__)
_ANGLES: Final = np.array(ANGLE_INDICES)


#: The paper's dynamics change (Sec. 4 as in ``named_scenario('paper')``: t = 10 s mass ×1.3,
#: rotor 1 at 85 % efficiency) without its later push: item 3 isolates the change (an external
#: force is not in the state, so it is no dynamics to learn and would corrupt the pool).
PAPER_CHANGE_ONLY: Final[Mapping[str, Any]] = {
    "name": "paper_change_only",
    "events": [
        {"type": "mass", "t_s": 10.0, "factor": 1.3},
        {"type": "rotor_efficiency", "t_s": 10.0, "rotor": 1, "efficiency": 0.85},
    ],
}


def default_variants() -> dict[str, LearnerConfig]:
    """Return the artificial-system variants compared (docs/design.md, "Learner variants").

    The MLP variant is included only when torch (the optional ``[mlp]`` extra) is installed;
    the result's ``not_run`` names it otherwise.
    """
    variants = {
        # the paper's rule (10) and state target on the product's feature map (linear Φ);
        # ``LearnerConfig.paper()`` is the paper's network as written (raw T_k, sigmoid Φ)
        "paper_gd_state": LearnerConfig(method="paper_gd", target="state", linear_skip=False,
                                        thrust_features=False),
        "lstsq_state": LearnerConfig(method="lstsq", target="state"),
        "lstsq_delta": LearnerConfig(method="lstsq", target="delta"),
        "lstsq_residual": LearnerConfig(method="lstsq", target="residual"),
        "rls_delta": LearnerConfig(method="rls", target="delta"),
    }
    if torch_available():
        variants["mlp_delta"] = LearnerConfig(method="mlp_adam", target="delta")
    return variants


def not_run_variants(variants: Mapping[str, LearnerConfig]) -> dict[str, str]:
    """Return the standard variants missing from ``variants`` for want of torch, and why."""
    if torch_available() or "mlp_delta" in variants:
        return {}
    return {"mlp_delta": MLP_NEEDS_TORCH}


@dataclass(frozen=True)
class LearningBenchConfig:
    """What item 3 measures."""

    variants: Mapping[str, LearnerConfig] = field(default_factory=default_variants)
    interface: Interface = Interface.ATTITUDE
    #: a ``named_scenario`` name, or a ``scenario_from_dict`` table (e.g. an earlier change)
    scenario: str | Mapping[str, Any] = field(default_factory=lambda: dict(PAPER_CHANGE_ONLY))
    trajectory: str = "helix"
    #: [s] flight length (the change is at ``change_t_s``, the held-out segment at the end)
    duration_s: float = 40.0
    #: [s] time of the dynamics change in the scenario
    change_t_s: float = 10.0
    #: [s] held-out segment at the end of the flight
    holdout_s: float = 5.0
    #: 𝒩, experience-pool capacity
    pool_capacity: int = 500
    #: fit every this many new transitions (PMPCConfig.train_every_ticks)
    update_every: int = 25
    #: work budget per fit (PMPCConfig.train_budget)
    budget: int = 200
    #: prediction horizon of the error (the MPC horizon N)
    horizon: int = 20
    #: MPC horizon of the data flight
    flight_horizon: int = 10
    #: threshold = factor × oracle model's error (if ``threshold_m`` is None)
    threshold_factor: float = 1.5
    #: [m] explicit threshold on the N-step position RMS error
    threshold_m: float | None = None
    control_rate_hz: float = 50.0
    model_error_fraction: float = 0.05
    seed: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "interface", Interface(self.interface))
        if not self.variants:
            raise ConfigError("variants must not be empty")
        if not (0.0 < self.change_t_s < self.duration_s - self.holdout_s):
            raise ConfigError(
                f"change_t_s ({self.change_t_s}) must lie in (0, duration_s − holdout_s)")
        for name in ("pool_capacity", "update_every", "budget", "horizon", "flight_horizon"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 1):
                raise ConfigError(f"{name} must be an integer >= 1, got {v!r}")
        if self.threshold_m is not None and not (math.isfinite(self.threshold_m)
                                                 and self.threshold_m > 0):
            raise ConfigError(f"threshold_m must be > 0 or None, got {self.threshold_m!r}")


def rollout_position_rms_m(
    model: DiscreteModel, states: FloatArray, inputs: FloatArray, horizon: int
) -> float:
    """Return the RMS 3-D position error (m) of ``horizon``-step open-loop rollouts along a record.

    From every start k the model is rolled out under the recorded inputs; its position after
    ``horizon`` steps is compared with ``states[k + horizon]`` (all starts batched).
    """
    x = np.asarray(states, dtype=float)
    u = np.asarray(inputs, dtype=float)
    t = u.shape[0]
    if t < horizon:
        raise ConfigError(f"need at least horizon={horizon} inputs, got {t}")
    starts = np.arange(t - horizon + 1)
    xk = x[starts].copy()
    for j in range(horizon):
        xk = np.asarray(model.predict(xk, u[starts + j]), dtype=float)
    err = xk[:, POS] - x[starts + horizon][:, POS]
    return float(np.sqrt(np.mean(np.sum(err**2, axis=1))))


class _NominalMPCController:
    """The nominal LTV-MPC as a harness controller (the data flight)."""

    name = "nominal_mpc"

    def __init__(self, cfg: MPCConfig, model: DiscreteModel, reference: Reference) -> None:
        self._mpc = LinearTimeVaryingMPC(cfg)
        self._model = model
        self._ref = reference
        self._n = cfg.horizon
        self._u_prev: FloatArray | None = None

    def step(self, t_s: float, state: FloatArray, sim: Simulation) -> Command:
        targets = self._ref.target_states(t_s + self._model.dt_s * np.arange(1, self._n + 1))
        res = self._mpc.solve(state, targets, self._model, self._u_prev)
        self._u_prev = res.u0
        return Command(u=res.u0, fallback=res.status is not MPCStatus.SOLVED,
                       mpc_time_s=res.total_time_s)


def make_scenario(scenario: str | Mapping[str, Any], seed: int) -> Scenario:
    """Return a scenario from a name (``named_scenario``) or a table (``scenario_from_dict``)."""
    if isinstance(scenario, str):
        return named_scenario(scenario, seed=seed)
    return scenario_from_dict(scenario)


def fly_data(cfg: LearningBenchConfig) -> tuple[FloatArray, FloatArray, DiscreteModel,
                                                 DiscreteModel]:
    """Return (states (T,12), inputs (T,4), wrong nominal model, oracle post-change model)."""
    dt = 1.0 / cfg.control_rate_hz
    center = (0.0, 0.0, -1.0)
    reference = reference_from_name(cfg.trajectory, center_ned_m=center)
    sim = Simulation(scenario=make_scenario(cfg.scenario, cfg.seed), seed=cfg.seed)
    start_in_offboard(sim, center)
    rng = np.random.default_rng(cfg.seed)
    wrong = nominal_params_of(sim).perturbed(rng, cfg.model_error_fraction)
    nominal = nominal_model(cfg.interface, wrong, dt)
    ctl = _NominalMPCController(MPCConfig(interface=cfg.interface, horizon=cfg.flight_horizon),
                                nominal, reference)
    rec = run_closed_loop(sim, ctl, reference, cfg.interface, cfg.duration_s,
                          cfg.control_rate_hz)
    oracle = nominal_model(cfg.interface, oracle_params(sim), dt)  # sim is after the change now
    return rec.state, rec.u, nominal, oracle


def run_learning_benchmark(
    config: LearningBenchConfig | None = None,
    *,
    progress: Callable[[str, float], None] | None = None,
    clock: Callable[[], float] = time.perf_counter,
) -> dict[str, Any]:
    """Return item 3's figures per variant (module docstring); see ``markdown`` for the table."""
    cfg = config if config is not None else LearningBenchConfig()
    dt = 1.0 / cfg.control_rate_hz
    states, inputs, nominal, oracle = fly_data(cfg)
    ok = np.all(np.isfinite(inputs), axis=1) & np.all(np.isfinite(states), axis=1)
    if not ok.all():
        raise ConfigError("the data flight produced non-finite samples")
    t_total = states.shape[0]
    c = round(cfg.change_t_s / dt)
    h0 = t_total - round(cfg.holdout_s / dt)
    hold_x, hold_u = states[h0:], inputs[h0:-1]
    err_nominal = rollout_position_rms_m(nominal, hold_x, hold_u, cfg.horizon)
    err_oracle = rollout_position_rms_m(oracle, hold_x, hold_u, cfg.horizon)
    threshold = (cfg.threshold_m if cfg.threshold_m is not None
                 else cfg.threshold_factor * err_oracle)
    # transitions i: (states[i], inputs[i], states[i+1]) for i < h0 − 1 (held-out never in a pool)
    s_all, u_all, s_next_all = states[:-1], inputs[:-1], states[1:]
    result: dict[str, Any] = {
        "config": {
            "variants": list(cfg.variants),
            "scenario": cfg.scenario if isinstance(cfg.scenario, str) else dict(cfg.scenario),
            "trajectory": cfg.trajectory, "interface": cfg.interface.value,
            "duration_s": cfg.duration_s, "change_t_s": cfg.change_t_s,
            "holdout_s": cfg.holdout_s, "pool_capacity": cfg.pool_capacity,
            "update_every": cfg.update_every, "budget": cfg.budget, "horizon": cfg.horizon,
        },
        "nominal_model_error_m": err_nominal,
        "oracle_model_error_m": err_oracle,
        "threshold_m": threshold,
        "variants": {},
        "not_run": not_run_variants(cfg.variants),
    }
    ends = list(range(c + cfg.update_every, h0, cfg.update_every))
    for vi, (name, lcfg) in enumerate(cfg.variants.items()):
        learner = ArtificialSystem(lcfg, interface=cfg.interface, dt_s=dt, nominal=nominal)
        curve: list[dict[str, float]] = []
        fit_s: list[float] = []
        reached: int | None = None
        for j, end in enumerate(ends):
            start = max(0, end - cfg.pool_capacity)
            snap = PoolSnapshot(s_all[start:end], u_all[start:end], s_next_all[start:end],
                                first_seq=start)
            t0 = clock()
            report = learner.fit(snap, budget=cfg.budget)
            fit_s.append(clock() - t0)
            if report.skipped is not None or not learner.fitted:
                continue
            try:
                err = rollout_position_rms_m(learner.model(), hold_x, hold_u, cfg.horizon)
            except Exception:  # a diverging model is a measurement, not a crash
                _LOG.exception("variant %s: rollout failed", name)
                err = math.inf
            if not math.isfinite(err):
                err = math.inf
            curve.append({"samples_after_change": end - c, "t_after_change_s": (end - c) * dt,
                          "error_m": err})
            if reached is None and err <= threshold:
                reached = end - c
            if progress is not None:
                progress(f"learning {name}", (vi + (j + 1) / len(ends)) / len(cfg.variants))
        fit_ms = np.asarray(fit_s) * 1e3
        finals = [p["error_m"] for p in curve]
        result["variants"][name] = {
            "method": lcfg.method, "target": lcfg.target,
            "samples_to_threshold": reached,
            "time_to_threshold_s": None if reached is None else reached * dt,
            "final_error_m": finals[-1] if finals else None,
            "best_error_m": min(finals) if finals else None,
            "fit_ms_p50": float(np.median(fit_ms)) if fit_ms.size else None,
            "fit_ms_max": float(np.max(fit_ms)) if fit_ms.size else None,
            "updates": len(fit_s),
            "curve": curve,
        }
    return result


def _f(v: Any, d: int = 3) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "—"
    return f"{v:.{d}g}" if isinstance(v, float) else str(v)


def markdown(result: dict[str, Any]) -> str:
    """Return item 3 as a markdown table."""
    lines = [
        f"Threshold: {result['threshold_m']:.3g} m N-step position RMS (oracle model "
        f"{result['oracle_model_error_m']:.3g} m, wrong nominal "
        f"{result['nominal_model_error_m']:.3g} m).",
        "",
        "| variant | method | target | time to threshold (s) | samples | final err (m) "
        "| best err (m) | fit p50 (ms) | fit max (ms) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, v in result["variants"].items():
        lines.append(
            f"| {name} | {v['method']} | {v['target']} | {_f(v['time_to_threshold_s'])} | "
            f"{_f(v['samples_to_threshold'])} | {_f(v['final_error_m'])} | {_f(v['best_error_m'])} "
            f"| {_f(v['fit_ms_p50'])} | {_f(v['fit_ms_max'])} |"
        )
    for name, why in result.get("not_run", {}).items():
        lines += ["", f"Not run: {name} ({why})."]
    return "\n".join(lines) + "\n"
