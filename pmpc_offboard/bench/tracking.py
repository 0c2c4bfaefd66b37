"""Suite item 2 (tracking): on the same plant, PMPC against the baselines and the CasADi NMPC.

Every run goes through the lead's harness: controllers from ``experiment.reproduce``
(``pmpc``, ``nominal_mpc``, ``oracle_mpc``, ``px4_cascade``, built with the same 5 %-wrong
nominal parameters and seed) plus ``casadi_nmpc``: the CasADi + IPOPT multiple-shooting NMPC
(``nmpc_casadi``) on the same wrong nominal model, horizon, weights and constraints. Each flies the
simulator with the same scenario (``paper``: dynamics change at 10 s, push at 20 s) along each
reference: the paper helix (eq. 27), a circle of radius 2 m at 2 m/s and a figure-8 with ~2 m/s
peak speed. Figures: true position RMSE (full / after the change), mean and max error, and the
recovery time after the dynamics change (``metrics.tracking_metrics``).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Final

import numpy as np
from numpy.typing import NDArray

from pmpc_offboard.algorithm.layout import Interface
from pmpc_offboard.algorithm.mpc_config import MPCConfig
from pmpc_offboard.algorithm.mpc_result import MPCStatus
from pmpc_offboard.algorithm.quadrotor import nominal_model
from pmpc_offboard.algorithm.references import Reference, reference_from_name
from pmpc_offboard.errors import ConfigError
from pmpc_offboard.experiment.closed_loop import (
    Command,
    Controller,
    run_closed_loop,
)
from pmpc_offboard.experiment.reproduce import (
    ExperimentConfig,
    MPCController,
    _new_sim,
    _schedule,
    build_controllers,
    run_metrics,
)
from pmpc_offboard.sim_airframe import nominal_params_of
from sim_bridge.core.scenario import named_scenario
from sim_bridge.core.simulation import Simulation

FloatArray = NDArray[np.float64]
_LOG = logging.getLogger(__name__)

HARNESS_CONTROLLERS: Final = ("pmpc", "nominal_mpc", "oracle_mpc", "px4_cascade")
NMPC_NAME: Final = "casadi_nmpc"

#: reference name -> (``reference_from_name`` name, parameters); centre added at run time
REFERENCES: Final[dict[str, tuple[str, dict[str, float]]]] = {
    "helix": ("helix", {}),
    "circle_2m_2mps": ("circle", {"radius_m": 2.0, "speed_m_s": 2.0}),
    "figure8_2mps": ("figure8", {"peak_speed_m_s": 2.0}),
}


class NMPCController:
    """The CasADi NMPC as a harness controller (``experiment.closed_loop.Controller``)."""

    name = NMPC_NAME

    def __init__(self, config: MPCConfig, model: Any, reference: Reference) -> None:
        """Plan with ``model`` (a nominal model) along ``reference``."""
        from pmpc_offboard.bench.nmpc_casadi import CasadiNMPC

        self._nmpc = CasadiNMPC(config, model)
        self._ref = reference
        self._n = config.horizon
        self._dt = model.dt_s
        self._u_prev: FloatArray | None = None

    def step(self, t_s: float, state: FloatArray, sim: Simulation) -> Command:
        """Return the NMPC's first input for experiment time ``t_s``."""
        targets = self._ref.target_states(t_s + self._dt * np.arange(1, self._n + 1))
        res = self._nmpc.solve(state, targets, self._u_prev)
        self._u_prev = res.u0
        return Command(u=res.u0, fallback=res.status is not MPCStatus.SOLVED,
                       mpc_time_s=res.total_time_s)


@dataclass(frozen=True)
class TrackingConfig:
    """What item 2 measures."""

    references: tuple[str, ...] = tuple(REFERENCES)
    controllers: tuple[str, ...] = (*HARNESS_CONTROLLERS, NMPC_NAME)
    scenario: str = "paper"
    interface: Interface = Interface.ATTITUDE
    duration_s: float = 30.0
    horizon: int = 20
    seed: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "interface", Interface(self.interface))
        bad_r = [r for r in self.references if r not in REFERENCES]
        bad_c = [c for c in self.controllers if c not in (*HARNESS_CONTROLLERS, NMPC_NAME)]
        if bad_r or not self.references:
            raise ConfigError(f"references: unknown {bad_r}; choose from {list(REFERENCES)}")
        if bad_c or not self.controllers:
            raise ConfigError(f"controllers: unknown {bad_c}")
        if not (math.isfinite(self.duration_s) and self.duration_s > 0):
            raise ConfigError(f"duration_s must be > 0, got {self.duration_s!r}")


def _reference(name: str, center: tuple[float, float, float]) -> Reference:
    kind, params = REFERENCES[name]
    return reference_from_name(kind, center_ned_m=center, **params)


def run_tracking_benchmark(
    config: TrackingConfig | None = None,
    *,
    progress: Callable[[str, float], None] | None = None,
) -> dict[str, Any]:
    """Return item 2's figures: ``result['references'][ref][controller]`` = run metrics."""
    cfg = config if config is not None else TrackingConfig()
    harness = tuple(c for c in cfg.controllers if c in HARNESS_CONTROLLERS)
    exp = ExperimentConfig(scenario=cfg.scenario, interface=cfg.interface,
                           controllers=harness or ("nominal_mpc",), duration_s=cfg.duration_s,
                           seed=cfg.seed, horizon=cfg.horizon)
    center = (0.0, 0.0, -exp.start_altitude_m)
    dt = 1.0 / exp.control_rate_hz
    schedule = _schedule(named_scenario(cfg.scenario, seed=cfg.seed))
    out: dict[str, Any] = {"config": {
        "references": list(cfg.references), "controllers": list(cfg.controllers),
        "scenario": cfg.scenario, "interface": cfg.interface.value,
        "duration_s": cfg.duration_s, "horizon": cfg.horizon, "seed": cfg.seed,
        "velocity_limit_m_s": list(MPCConfig().velocity_max_m_s),
    }, "references": {}}
    n_runs = len(cfg.references) * len(cfg.controllers)
    done = 0
    for ref_name in cfg.references:
        reference = _reference(ref_name, center)
        probe = _new_sim(exp, named_scenario(cfg.scenario, seed=cfg.seed))
        controllers: list[Controller] = list(build_controllers(exp, reference, probe)) \
            if harness else []
        if NMPC_NAME in cfg.controllers:
            # the same 5 %-wrong parameters as build_controllers (same seed, same draw)
            rng = np.random.default_rng(cfg.seed)
            wrong = nominal_params_of(probe).perturbed(rng, exp.model_error_fraction)
            controllers.append(NMPCController(
                MPCConfig(interface=cfg.interface, horizon=cfg.horizon),
                nominal_model(cfg.interface, wrong, dt), reference))
        per: dict[str, Any] = {}
        for ctl in controllers:
            sim = _new_sim(exp, named_scenario(cfg.scenario, seed=cfg.seed))

            def tick(t: float, label: str = f"{ref_name}/{ctl.name}", k: int = done) -> None:
                if progress is not None:
                    progress(f"tracking {label}", (k + t / cfg.duration_s) / n_runs)

            rec = run_closed_loop(sim, ctl, reference, cfg.interface, cfg.duration_s,
                                  exp.control_rate_hz, progress=tick)
            if isinstance(ctl, MPCController):
                ctl.pmpc.close()
            m = run_metrics(rec, schedule, exp)
            per[ctl.name] = m
            done += 1
            _LOG.info("item 2 %s/%s: rmse %.3f m", ref_name, ctl.name,
                      (m.get("rmse_m") or {}).get("full") or math.nan)
        out["references"][ref_name] = per
        t_grid = np.arange(0.0, cfg.duration_s, dt)
        speed = np.linalg.norm(np.asarray(reference.target_states(t_grid))[:, 3:6], axis=1)
        out.setdefault("reference_peak_speed_m_s", {})[ref_name] = float(speed.max())
    out["findings"] = findings(out)
    return out


def _post(m: dict[str, Any]) -> float | None:
    r = m.get("rmse_m", {})
    v = r.get("post_change")
    return v if v is not None else r.get("full")


def findings(result: dict[str, Any]) -> dict[str, Any]:
    """Return, per reference, PMPC's post-change RMSE ratio to the oracle and who beats PMPC."""
    out: dict[str, Any] = {}
    for ref, per in result["references"].items():
        if "pmpc" not in per:
            continue
        p = _post(per["pmpc"])
        entry: dict[str, Any] = {"pmpc_post_change_rmse_m": p}
        if "oracle_mpc" in per and p is not None:
            o = _post(per["oracle_mpc"])
            entry["ratio_to_oracle"] = None if not o else p / o
            entry["within_1_3x_oracle"] = None if not o else bool(p / o <= 1.3)
        beaten_by = [c for c, m in per.items()
                     if c not in ("pmpc", "oracle_mpc") and p is not None
                     and _post(m) is not None and _post(m) < p]  # type: ignore[operator]
        entry["baselines_better_than_pmpc"] = beaten_by
        entry["better_than_every_baseline_except_oracle"] = not beaten_by
        peak = result.get("reference_peak_speed_m_s", {}).get(ref)
        v_max = min(result["config"]["velocity_limit_m_s"])
        if peak is not None and peak > v_max:
            entry["why"] = (
                f"the reference reaches {peak:.2f} m/s but every MPC (PMPC, nominal, oracle, NMPC) "
                f"keeps the paper's soft velocity limit (24) of {v_max:g} m/s, so it lags the "
                f"reference by design; px4_cascade has no such limit")
        out[ref] = entry
    return out


def _f(v: Any, d: int = 3) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "—"
    return f"{v:.{d}f}" if isinstance(v, float) else str(v)


def markdown(result: dict[str, Any]) -> str:
    """Return item 2 as one markdown table per reference."""
    lines: list[str] = []
    for ref, per in result["references"].items():
        lines += [f"Reference `{ref}`:", "",
                  "| controller | RMSE full (m) | RMSE post-change (m) | mean err (m) "
                  "| max err (m) | recovery after change (s) | MPC step p50 / p99 (ms) "
                  "| controller tick p50 / p99 (ms) | fallbacks |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for name, m in per.items():
            st = m.get("step_time_ms") or {}
            ct = m.get("controller_time_ms") or {}
            r = m.get("rmse_m", {})
            lines.append(
                f"| {name} | {_f(r.get('full'))} | {_f(r.get('post_change'))} | "
                f"{_f(m.get('mean_err_m'))} | {_f(m.get('max_err_m'))} | "
                f"{_f((m.get('recovery_time_s') or {}).get('change'), 2)} | "
                f"{_f(st.get('p50'), 2)} / {_f(st.get('p99'), 2)} | "
                f"{_f(ct.get('p50'), 2)} / {_f(ct.get('p99'), 2)} | {m.get('fallbacks')} |"
            )
        f = result.get("findings", {}).get(ref)
        if f:
            better = ", ".join(f["baselines_better_than_pmpc"]) or "none"
            lines += ["", f"PMPC post-change RMSE / oracle: {_f(f.get('ratio_to_oracle'), 2)}; "
                      f"baselines better than PMPC: {better}"]
            if f.get("why"):
                lines += ["", f"Why: {f['why']}."]
        lines.append("")
    return "\n".join(lines)
