"""The paper's experiment (Sec. 4) reproduced in process: PMPC against its baselines.

``pmpc-offboard reproduce`` drives this module. Scenario ``paper``: the paper airframe starts
hovering 1 m above the origin; the reference is the helix of eq. (27) for 40 s; every model-based
baseline's nominal parameters are 5 % off (seeded); at t = 10 s the mass grows 30 % and rotor 1
loses 15 % thrust; at t = 20 s a 0.25 N push north acts for 0.5 s. Controllers:

- ``pmpc``: Alg. 3 — the artificial system learns online from the experience pool, the MPC plans
  with the gated model (nominal until the learned one validates better);
- ``nominal_mpc``: the same MPC on the 5 %-off nominal model;
- ``frozen_nn_mpc``: the network pre-trained offline on a flight of the unchanged vehicle, then
  kept constant (the prior art the paper argues against);
- ``oracle_mpc``: the same MPC on the plant's true parameters at every instant;
- ``px4_cascade``: the reference as position/velocity/acceleration targets to the PX4-like
  position controller;
- ``pmpc_paper``: the paper's Alg. 1–3 as written, its own learner and no product layer;
  ``pmpc_paper_gated``: that learner behind the product's layers (``paper_method``).

A run that diverges (position error above ``divergence_error_m``, ground contact, or a
simulation that left its physical bounds) is recorded as such with the time it diverged
(``metrics.divergence``) and fails every target it takes part in.
"""

from __future__ import annotations

import logging
import math
import platform
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from pmpc_offboard.algorithm import layout
from pmpc_offboard.algorithm.artificial_system import ArtificialSystem
from pmpc_offboard.algorithm.layout import Interface
from pmpc_offboard.algorithm.learner_config import LearnerConfig
from pmpc_offboard.algorithm.model_handover import ModelSource
from pmpc_offboard.algorithm.mpc_config import MPCConfig
from pmpc_offboard.algorithm.mpc_result import MPCStatus
from pmpc_offboard.algorithm.parallel_mpc import ParallelMPC
from pmpc_offboard.algorithm.pmpc_config import ModelSelection, PMPCConfig
from pmpc_offboard.algorithm.quadrotor import QuadrotorParams, input_bounds, nominal_model
from pmpc_offboard.algorithm.references import Reference, reference_from_name
from pmpc_offboard.errors import ConfigError
from pmpc_offboard.experiment.closed_loop import (
    CascadeController,
    Command,
    Controller,
    oracle_params,
    run_closed_loop,
    start_in_offboard,
)
from pmpc_offboard.experiment.paper_method import (
    PAPER_CONTROLLERS,
    FitLog,
    paper_pmpc_config,
)
from pmpc_offboard.experiment.report import (
    RunRecord,
    plot_runs,
    write_summary,
)
from pmpc_offboard.experiment.settings import plant_effects, with_limits, with_weights
from pmpc_offboard.experiment.targets import evaluate_targets, results_md
from pmpc_offboard.mavlink_enums import MavLandedState
from pmpc_offboard.metrics import (
    DIVERGENCE_ERROR_M,
    PhaseSchedule,
    constraint_violation,
    divergence,
    percentiles_ms,
    tracking_metrics,
)
from pmpc_offboard.sim_airframe import nominal_params_of
from sim_bridge.core.scenario import Scenario, named_scenario, scenario_from_dict
from sim_bridge.core.scenario_overrides import override_scenario
from sim_bridge.core.simulation import SensorNoise, Simulation

FloatArray = np.ndarray
log = logging.getLogger(__name__)

CONTROLLERS = ("pmpc", "nominal_mpc", "frozen_nn_mpc", "oracle_mpc", "px4_cascade",
               *PAPER_CONTROLLERS)


@dataclass(frozen=True)
class ExperimentConfig:
    """What ``reproduce`` runs (defaults: the paper's Sec. 4 experiment)."""

    #: scenario: a name of ``sim_bridge.core.scenario.named_scenario`` ('paper': change at 10 s,
    #: push at 20 s) or a table of ``scenario_from_dict`` (its seed is ``seed``: it has no ``seed``)
    scenario: str | dict[str, Any] = "paper"
    #: parameter overrides of the scenario, ``sim_bridge.core.scenario_overrides`` keys (e.g.
    #: ``{"impulse.force_ned_n": [0.5, 0, 0], "change.t_s": 12.0}``)
    scenario_overrides: dict[str, Any] = field(default_factory=dict)
    #: reference name of ``references.reference_from_name`` ('helix' is eq. 27)
    trajectory: str = "helix"
    #: keyword parameters of the reference (e.g. ``{"speed_m_s": 2.0}`` for a 2 m/s circle);
    #: its centre (``pos_ned_m`` for 'hover') defaults to the start point
    trajectory_params: dict[str, Any] = field(default_factory=dict)
    #: control interface: 'attitude' (the product), 'rates', or 'torque' (the paper's own setting)
    interface: Interface = Interface.ATTITUDE
    controllers: tuple[str, ...] = CONTROLLERS
    #: [s] length of each run
    duration_s: float = 40.0
    seed: int = 0
    #: [Hz] controller rate (the plant runs at 1 kHz)
    control_rate_hz: float = 50.0
    #: [m] start altitude above the origin (paper: hovering 1 m up)
    start_altitude_m: float = 1.0
    #: relative error of every model-based baseline's nominal parameters (paper Sec. 4: 5 %)
    model_error_fraction: float = 0.05
    #: MPC horizon N
    horizon: int = 20
    #: velocity and Euler-rate limits (24)–(25) of every MPC: 'paper' (Sec. 4: 1 m/s, π/15 rad/s)
    #: or 'airframe' (the simulated vehicle's PX4 limits; ``settings.with_limits``)
    limits: str = "paper"
    #: cost weights of every MPC: 'product' (the tuned defaults) or 'paper' (eq. 26 with the
    #: roles of eq. 20: Q = 10·I on the input, R = I on the error; ``settings.with_weights``)
    weights: str = "product"
    #: the simulator's plant: 'full' (eq. 1 plus drag, flapping, hub force, motor lag, exact
    #: rigid body) or 'paper' (eq. 1 only; ``settings.plant_effects``)
    plant: str = "full"
    #: [m] a run whose 3-D position error exceeds this has diverged (``metrics.divergence``)
    divergence_error_m: float = DIVERGENCE_ERROR_M
    #: [s] length of the offline flight that trains the frozen network
    frozen_training_s: float = 30.0
    #: 𝒩, the experience-pool length of ``pmpc`` (Alg. 3 step 1)
    pool_capacity: int = PMPCConfig.pool_capacity
    #: ``pmpc`` retrains every k control ticks (Alg. 3 step 13)
    train_every_ticks: int = PMPCConfig.train_every_ticks
    #: the learner of ``pmpc`` (and of ``frozen_nn_mpc``): a ``LearnerConfig``, a preset name of
    #: ``LearnerConfig.preset`` ('product', 'paper'...) or a table of fields over a preset
    learner: dict[str, Any] | str | LearnerConfig = field(default_factory=LearnerConfig.product)
    #: layers of ``pmpc`` switched off (``pmpc_config.ABLATIONS``: gate, transient_filter,
    #: trust_region, watchdog, delay_compensation)
    ablate: tuple[str, ...] = ()
    #: the learner of ``pmpc_paper`` and ``pmpc_paper_gated``: the paper's (default), or a
    #: table of fields over it (e.g. ``{target = "delta"}``) to find out what makes it fail
    paper_learner: dict[str, Any] | str | LearnerConfig = "paper"
    #: state-estimate noise the controllers (and the autopilot) see: 'off' (the true state, the
    #: paper's setting) or 'px4' (``SensorNoise.px4``: 1 σ 2 cm, 5 cm/s, 0.5°, 0.02 rad/s white
    #: noise, seeded by ``seed``); metrics are always on the true state
    sensor_noise: str = "off"
    #: [s] the state estimate lags the true state by this much (0..0.5)
    estimator_delay_s: float = 0.0
    #: ``MPCConfig`` fields replacing those of ``limits`` and ``weights`` for every MPC (e.g.
    #: ``{"altitude_floor_m": None}``: the paper's problem without the altitude floor)
    mpc_overrides: Mapping[str, Any] = field(default_factory=dict)
    #: ``PMPCConfig`` fields replacing the defaults for every MPC controller (e.g. a safety
    #: layer switched off: ``{"pool_ground_guard": False}``)
    pmpc_overrides: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "interface", Interface(self.interface))
        unknown = [c for c in self.controllers if c not in CONTROLLERS]
        if unknown or not self.controllers:
            raise ConfigError(
                f"controllers: unknown {unknown or 'empty list'}; "
                f"choose from {', '.join(CONTROLLERS)}"
            )
        for name in ("duration_s", "control_rate_hz", "frozen_training_s", "divergence_error_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ConfigError(f"{name} must be > 0, got {v!r}")
        if not 0.0 <= self.model_error_fraction < 0.5:
            raise ConfigError(f"model_error_fraction must be in [0, 0.5), got "
                              f"{self.model_error_fraction!r}")
        if self.horizon < 1:
            raise ConfigError(f"horizon must be >= 1, got {self.horizon!r}")
        if isinstance(self.scenario, dict) and "seed" in self.scenario:
            raise ConfigError("scenario.seed: the experiment's seed seeds the scenario; "
                              "remove the scenario table's seed")
        scenario_of(self)  # a bad scenario, override or reference is a config error now,
        self.noise()  # not a failure mid-run; likewise sensor_noise, estimator_delay_s,
        object.__setattr__(self, "trajectory_params", dict(self.trajectory_params))
        _mpc_config(self)  # limits, weights,
        plant_effects(self.plant)  # the plant,
        _reference(self)  # the trajectory and its parameters
        object.__setattr__(self, "learner", LearnerConfig.from_table(self.learner))
        object.__setattr__(self, "paper_learner",
                           LearnerConfig.from_table(self.paper_learner, default="paper",
                                                    where="paper_learner"))
        if isinstance(self.ablate, str):
            raise ConfigError(f"ablate must be a list of layer names, got {self.ablate!r}")
        ablate = PMPCConfig(ablate=frozenset(self.ablate)).ablate
        object.__setattr__(self, "ablate", tuple(sorted(ablate)))
        try:
            PMPCConfig(mpc=_mpc_config(self), **dict(self.pmpc_overrides))
        except TypeError as exc:
            raise ConfigError(f"mpc_overrides / pmpc_overrides: {exc}") from exc

    @property
    def learner_config(self) -> LearnerConfig:
        """Return ``learner`` as the ``LearnerConfig`` it is after validation."""
        assert isinstance(self.learner, LearnerConfig)
        return self.learner

    def noise(self) -> SensorNoise:
        """Return the simulator's ``SensorNoise`` of ``sensor_noise`` and ``estimator_delay_s``."""
        return SensorNoise.preset(self.sensor_noise, delay_s=self.estimator_delay_s)


def scenario_of(cfg: ExperimentConfig) -> Scenario:
    """Return the scenario of ``cfg`` (named or a table, then its overrides) seeded by its seed."""
    if isinstance(cfg.scenario, str):
        base = named_scenario(cfg.scenario, seed=cfg.seed)
    else:
        base = scenario_from_dict({**cfg.scenario, "seed": cfg.seed})
    return override_scenario(base, cfg.scenario_overrides) if cfg.scenario_overrides else base


def scenario_label(cfg: ExperimentConfig) -> str:
    """Return a short name of ``cfg``'s scenario for tables (name, then any overrides)."""
    name = (cfg.scenario if isinstance(cfg.scenario, str)
            else str(cfg.scenario.get("name", cfg.scenario.get("base", "custom"))))
    if not cfg.scenario_overrides:
        return name
    return name + " (" + ", ".join(f"{k}={v}" for k, v in cfg.scenario_overrides.items()) + ")"


def _reference(cfg: ExperimentConfig) -> Reference:
    center = (0.0, 0.0, -cfg.start_altitude_m)
    params = dict(cfg.trajectory_params)
    key = cfg.trajectory.strip().lower().replace("-", "").replace("_", "")
    if key == "hover":
        params.setdefault("pos_ned_m", center)
    elif key in ("helix", "circle", "figure8"):
        params.setdefault("center_ned_m", center)
    return reference_from_name(cfg.trajectory, **params)


def _mpc_config(cfg: ExperimentConfig) -> MPCConfig:
    mpc = MPCConfig(interface=cfg.interface, horizon=cfg.horizon)
    return replace(with_weights(with_limits(mpc, cfg.limits), cfg.weights),
                   **dict(cfg.mpc_overrides))


def _pmpc_config(cfg: ExperimentConfig, selection: ModelSelection, train: bool) -> PMPCConfig:
    base: dict[str, Any] = {
        "min_train_samples": min(PMPCConfig().min_train_samples, cfg.pool_capacity // 2),
        **dict(cfg.pmpc_overrides),
    }
    return PMPCConfig(
        mpc=_mpc_config(cfg),
        model_selection=selection,
        pool_capacity=cfg.pool_capacity,
        train_every_ticks=cfg.train_every_ticks if train else 0,
        **base,
    )


class MPCController:
    """A ``ParallelMPC`` as an in-process controller (optionally re-modelled every step)."""

    def __init__(
        self,
        name: str,
        pmpc: ParallelMPC,
        remodel: Callable[[Simulation], Any] | None = None,
    ) -> None:
        """Wrap ``pmpc``; ``remodel(sim)`` (oracle) returns the model to plan with this step."""
        self.name = name
        self.pmpc = pmpc
        self._remodel = remodel
        #: the learner's fits, when it learns online
        self.fit_log: FitLog | None = None
        if pmpc.learner is not None and pmpc.config.train_every_ticks > 0:
            learner_cfg = getattr(pmpc.learner, "config", None)
            if isinstance(learner_cfg, LearnerConfig):
                self.fit_log = FitLog(learner_cfg)
                pmpc.fit_observer = self.fit_log

    def step(self, t_s: float, state: FloatArray, sim: Simulation) -> Command:
        """Return the MPC's first input for experiment time ``t_s``.

        The autopilot's land detector is passed on as the daemon passes PX4's
        (EXTENDED_SYS_STATE): a sample on the ground never enters the pool.
        """
        if self._remodel is not None:
            self.pmpc.nominal = self._remodel(sim)
        cs = self.pmpc.step(state, t_s,
                            ground_contact=sim.landed_state is MavLandedState.ON_GROUND)
        if self.fit_log is not None and cs.gate is not None:
            self.fit_log.note_gate(cs.gate)
        return Command(
            u=cs.u,
            onestep_error_m=cs.onestep_pred_error_m,
            model_version=cs.model_version,
            learned=cs.model_source is ModelSource.LEARNED,
            fallback=cs.status is not MPCStatus.SOLVED,
            mpc_time_s=cs.mpc.total_time_s,
        )


def _new_sim(cfg: ExperimentConfig, scenario: Scenario) -> Simulation:
    sim = Simulation(effects=plant_effects(cfg.plant), scenario=scenario, seed=cfg.seed,
                     sensor_noise=cfg.noise())
    start_in_offboard(sim, (0.0, 0.0, -cfg.start_altitude_m))
    return sim


def _train_frozen_learner(
    cfg: ExperimentConfig, model_params: QuadrotorParams, reference: Reference
) -> ArtificialSystem:
    """Fly the unchanged vehicle under the nominal MPC and fit the network on that flight."""
    dt = 1.0 / cfg.control_rate_hz
    nominal = nominal_model(cfg.interface, model_params, dt)
    learner = ArtificialSystem(cfg.learner_config, interface=cfg.interface, dt_s=dt,
                               nominal=nominal)
    pm = ParallelMPC(_pmpc_config(cfg, ModelSelection.NOMINAL, train=False), nominal, None,
                     reference)
    sim = _new_sim(cfg, named_scenario("nominal", seed=cfg.seed))
    rec = run_closed_loop(sim, MPCController("training", pm), reference, cfg.interface,
                          cfg.frozen_training_s, cfg.control_rate_hz)
    ok = np.all(np.isfinite(rec.u), axis=1)
    s, u = rec.state[:-1][ok[:-1]], rec.u[:-1][ok[:-1]]
    s_next = rec.state[1:][ok[:-1]]
    from pmpc_offboard.algorithm.experience_pool import PoolSnapshot

    learner.fit(PoolSnapshot.from_arrays(s, u, s_next))
    return learner


def model_params_of(cfg: ExperimentConfig, sim_for_params: Simulation) -> QuadrotorParams:
    """Return the model-based baselines' nominal parameters: the true ones, off by the seed.

    A function of ``cfg.seed`` alone (a fresh generator per call), so every controller of a seed
    plans with the same wrong model whether it runs alone or with the others: paired runs.
    """
    rng = np.random.default_rng(cfg.seed)
    true_nominal = nominal_params_of(sim_for_params)
    return (true_nominal.perturbed(rng, cfg.model_error_fraction)
            if cfg.model_error_fraction > 0 else true_nominal)


def build_controller(
    cfg: ExperimentConfig, name: str, reference: Reference, sim_for_params: Simulation
) -> Controller:
    """Return the controller ``name`` of ``CONTROLLERS`` (model error seeded by ``cfg.seed``)."""
    dt = 1.0 / cfg.control_rate_hz
    if name == "px4_cascade":
        return CascadeController(reference)
    wrong = model_params_of(cfg, sim_for_params)
    nominal = nominal_model(cfg.interface, wrong, dt)
    if name == "pmpc":
        learner = ArtificialSystem(cfg.learner_config, interface=cfg.interface, dt_s=dt,
                                   nominal=nominal)
        pm = ParallelMPC(replace(_pmpc_config(cfg, ModelSelection.GATE, train=True),
                                 ablate=frozenset(cfg.ablate)), nominal, learner, reference)
        return MPCController(name, pm)
    if name in PAPER_CONTROLLERS:
        gated = name == "pmpc_paper_gated"
        assert isinstance(cfg.paper_learner, LearnerConfig)
        learner = ArtificialSystem(cfg.paper_learner, interface=cfg.interface, dt_s=dt,
                                   nominal=nominal)
        pcfg = paper_pmpc_config(_pmpc_config(cfg, ModelSelection.GATE, train=True), gated)
        if gated:  # the product's layers, as ``pmpc`` flies them (ablations included)
            pcfg = replace(pcfg, ablate=frozenset(cfg.ablate))
        return MPCController(name, ParallelMPC(pcfg, nominal, learner, reference))
    if name == "nominal_mpc":
        pm = ParallelMPC(_pmpc_config(cfg, ModelSelection.NOMINAL, train=False), nominal,
                         None, reference)
        return MPCController(name, pm)
    if name == "frozen_nn_mpc":
        learner = _train_frozen_learner(cfg, wrong, reference)
        pm = ParallelMPC(_pmpc_config(cfg, ModelSelection.LEARNED, train=False), nominal,
                         learner, reference)
        return MPCController(name, pm)
    if name == "oracle_mpc":
        def remodel(sim: Simulation) -> Any:
            return nominal_model(cfg.interface, oracle_params(sim), dt)

        pm = ParallelMPC(_pmpc_config(cfg, ModelSelection.NOMINAL, train=False),
                         remodel(sim_for_params), None, reference)
        return MPCController(name, pm, remodel)
    raise ConfigError(f"controller {name!r} unknown; choose from {', '.join(CONTROLLERS)}")


def build_controllers(
    cfg: ExperimentConfig, reference: Reference, sim_for_params: Simulation
) -> list[Controller]:
    """Return the controllers of ``cfg.controllers`` (model errors seeded by ``cfg.seed``)."""
    return [build_controller(cfg, name, reference, sim_for_params) for name in cfg.controllers]


def phase_schedule(cfg: ExperimentConfig) -> PhaseSchedule:
    """Return the metric phases of ``cfg``'s scenario (its change and disturbance times)."""
    return _schedule(scenario_of(cfg))


def _schedule(scenario: Scenario) -> PhaseSchedule:
    change_times = list(getattr(scenario, "change_times_s", ()))
    impulses = [e.t_s for e in scenario.events if type(e).__name__ == "Impulse"]
    return PhaseSchedule(
        change_t_s=min(change_times) if change_times else None,
        disturbance_t_s=min(impulses) if impulses else None,
    )


def run_metrics(
    rec: RunRecord, schedule: PhaseSchedule, cfg: ExperimentConfig
) -> dict[str, Any]:
    """Return the per-controller figures of ``summary.json`` (docs/output-formats.md)."""
    m = tracking_metrics(rec.t_s, rec.state[:, layout.POS], rec.reference[:, layout.POS],
                         schedule)
    mpc_cfg = _mpc_config(cfg)
    lo, hi = input_bounds(cfg.interface)
    u = np.where(np.isfinite(rec.u), rec.u, np.clip(0.0, lo, hi))
    m["constraint_violation"] = constraint_violation(
        rec.state, u, float(mpc_cfg.velocity_max_m_s[0]), float(mpc_cfg.euler_rate_max_rad_s[0]),
        lo, hi,
    )
    mpc_t = rec.mpc_time_s[np.isfinite(rec.mpc_time_s)]
    m["step_time_ms"] = percentiles_ms(mpc_t)
    m["controller_time_ms"] = percentiles_ms(rec.step_time_s)
    err = rec.onestep_error_m[np.isfinite(rec.onestep_error_m)]
    m["onestep_pred_error_m"] = float(np.mean(err)) if err.size else None
    m["fallbacks"] = rec.fallbacks
    m["learned_fraction"] = float(np.mean(rec.learned_in_use))
    m["model_versions"] = int(np.max(rec.model_version)) if rec.model_version.size else 0
    pos_err = np.linalg.norm(rec.state[:, layout.POS] - rec.reference[:, layout.POS], axis=1)
    m.update(divergence(rec.t_s, pos_err, rec.on_ground, cfg.divergence_error_m,
                        rec.sim_failure))
    m["sim_failure"] = rec.sim_failure
    m["t_end_s"] = float(rec.t_s[-1]) if rec.t_s.size else 0.0
    # NED: the altitude above the ground plane (z_d = 0) is -z_d
    m["min_altitude_m"] = (float(-np.max(rec.state[:, layout.Z_D])) + 0.0  # no -0.0
                           if rec.t_s.size else None)
    return m


def run_controller(
    cfg: ExperimentConfig,
    name: str,
    progress: Callable[[str, float], None] | None = None,
) -> RunRecord:
    """Fly the one controller ``name`` as ``run_experiment`` does; return its record and metrics.

    Everything it depends on is a function of ``cfg`` (plant and scenario seeded by ``cfg.seed``,
    the model error by ``model_params_of``), so its result is the same alone, inside a full
    ``run_experiment`` or in a campaign worker. ``rec.metrics`` is its ``summary.json`` entry.
    """
    reference = _reference(cfg)
    scenario_probe = scenario_of(cfg)
    schedule = _schedule(scenario_probe)
    ctl = build_controller(cfg, name, reference, _new_sim(cfg, scenario_probe))
    sim = _new_sim(cfg, scenario_of(cfg))

    def tick(t: float) -> None:
        if progress is not None:
            progress(name, t / cfg.duration_s)

    try:
        rec = run_closed_loop(sim, ctl, reference, cfg.interface, cfg.duration_s,
                              cfg.control_rate_hz, progress=tick)
    finally:
        if isinstance(ctl, MPCController):
            ctl.pmpc.close()
    rec.metrics = run_metrics(rec, schedule, cfg)
    if isinstance(ctl, MPCController) and ctl.fit_log is not None:
        rec.metrics["learner"] = ctl.fit_log.summary()
        rec.metrics["counters"] = ctl.pmpc.counters()
    log.info("%s: rmse full %.3f m", name, rec.metrics["rmse_m"]["full"] or math.nan)
    return rec


def run_experiment(
    cfg: ExperimentConfig,
    out_dir: Path,
    progress: Callable[[str, float], None] | None = None,
    *,
    figures: bool = True,
    save_runs: bool = True,
) -> dict[str, Any]:
    """Run every controller of ``cfg`` and write figures, ``results.md`` and ``summary.json``.

    Returns the summary (also written to ``out_dir/summary.json``). ``figures`` False skips
    the figures, ``save_runs`` False the time series (``runs.npz``): for many-seed studies.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    schedule = _schedule(scenario_of(cfg))
    runs = [run_controller(cfg, name, progress) for name in cfg.controllers]
    per = {rec.controller: rec.metrics for rec in runs}
    events = [e for e in (schedule.change_t_s, schedule.disturbance_t_s) if e is not None]
    drawn = plot_runs(out_dir, runs, events) if figures else []
    summary: dict[str, Any] = {
        "config": asdict(cfg),  # Interface is a StrEnum: JSON writes its value
        "machine": machine_info(),
        "controllers": per,
        "targets": evaluate_targets(per),
        "figures": [p.name for p in drawn],
    }
    (out_dir / "results.md").write_text(_results_md(cfg, per, summary["targets"]))
    write_summary(out_dir, summary)
    if not save_runs:
        return summary
    np.savez_compressed(
        out_dir / "runs.npz",
        **{f"{r.controller}__{k}": getattr(r, k) for r in runs
           for k in ("t_s", "state", "reference", "u", "step_time_s", "mpc_time_s",
                     "onestep_error_m", "on_ground", "learned_in_use")},
    )
    return summary


def _results_md(cfg: ExperimentConfig, per: dict[str, dict[str, Any]],
                targets: dict[str, Any]) -> str:
    header = f"# Reproduction of Qi et al. 2023, Sec. 4 — interface `{cfg.interface.value}`"
    extra = "".join(f", {k}={v}" for k, v in cfg.trajectory_params.items())
    settings = (
        f"Scenario `{scenario_label(cfg)}`, reference `{cfg.trajectory}`{extra}, "
        f"{cfg.duration_s:g} s, "
        f"seed {cfg.seed}, horizon N = {cfg.horizon}, controller {cfg.control_rate_hz:g} Hz, "
        f"physics 1 kHz; plant `{cfg.plant}`, limits `{cfg.limits}`, weights `{cfg.weights}`, "
        f"sensor noise `{cfg.sensor_noise}`"
        + (f" (estimator delay {cfg.estimator_delay_s:g} s)" if cfg.estimator_delay_s else "")
        + (f", pmpc ablated: {', '.join(cfg.ablate)}" if cfg.ablate else "")
        + ". RMSE: true 3-D position error (m); windows: full t >= 5 s, pre-change 5–10 s, "
        "change transient 10–12 s, post-change 12–20 s, disturbance transient 20–23 s, "
        "post-disturbance 23 s–end. Recovery: until the 1 s rolling error is back within "
        "1.2x its level just before the event (— : never)."
    )
    return results_md(header, settings, per, targets)


def machine_info() -> dict[str, Any]:
    """Return the machine and versions every figure is measured on."""
    import os

    cpu = platform.processor() or ""
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    import clarabel
    import qpsolvers
    import torch

    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "torch": torch.__version__,
        "qpsolvers": qpsolvers.__version__,
        "clarabel": getattr(clarabel, "__version__", "?"),
    }


def quick_config(**overrides: Any) -> ExperimentConfig:
    """Return the short CI variant: 16 s, change at 10 s; PMPC, nominal MPC only by default."""
    base: dict[str, Any] = {"duration_s": 16.0, "frozen_training_s": 10.0,
                            "controllers": ("pmpc", "nominal_mpc")}
    base.update(overrides)
    return ExperimentConfig(**base)


def controllers_from_arg(text: str) -> Sequence[str]:
    """Return controller names from a comma-separated list ('all' for every one)."""
    if text.strip() == "all":
        return CONTROLLERS
    return tuple(c.strip() for c in text.split(",") if c.strip())
