"""The parts of a flight built from its FlightConfig: reference, nominal model, parallel MPC."""

from __future__ import annotations

import logging
from dataclasses import replace
from typing import Any

import numpy as np

from pmpc_offboard.algorithm.artificial_system import ArtificialSystem
from pmpc_offboard.algorithm.learner_config import LearnerConfig
from pmpc_offboard.algorithm.parallel_mpc import ParallelMPC
from pmpc_offboard.algorithm.pmpc_config import PMPCConfig, TrainingMode
from pmpc_offboard.algorithm.quadrotor import QuadrotorParams, nominal_model
from pmpc_offboard.algorithm.references import Reference, reference_from_name
from pmpc_offboard.config import dataclass_from_dict
from pmpc_offboard.errors import ConfigError
from pmpc_offboard.learning.worker import ThreadedFitRunner
from pmpc_offboard.service.flight_config import FlightConfig

log = logging.getLogger(__name__)

#: Ticks between a snapshot's hand-over to the learner worker and the adoption of its fit in the
#: built-in simulator's lockstep (``build_pmpc_config``). Close to real time at 50 Hz, where a
#: fit (≈ 9 ms alone) is published within one or two ticks; measured in a 40 s lockstep flight:
#: the steps waited 0.26 s in all for its ~200 fits.
LOCKSTEP_ADOPT_AFTER_TICKS = 2


def check_reference_above_floor(cfg: FlightConfig, reference: Reference) -> None:
    """Raise ConfigError if the reference goes below the altitude floor within the flight.

    Sampled every 50 ms over the tracking duration; heights above the NED origin (z up).
    """
    floor = cfg.safety.altitude_floor_m
    if floor is None:
        return
    t = np.arange(0.0, cfg.duration_s + 1e-9, 0.05)
    lowest = float(np.min(-np.asarray(reference.target_states(t))[:, 2]))
    if lowest < floor:
        raise ConfigError(
            f"trajectory {cfg.trajectory!r} goes down to {lowest:.2f} m above the take-off "
            f"ground, below safety.altitude_floor_m ({floor} m): raise the trajectory "
            "(trajectory_params) or lower safety.altitude_floor_m")


def build_reference(cfg: FlightConfig) -> Reference:
    """Return the trajectory of ``cfg`` (helix of eq. 27 by default, centred 1 m up)."""
    params = dict(cfg.trajectory_params)
    if cfg.trajectory == "helix":
        params.setdefault("center_ned_m", (0.0, 0.0, -cfg.takeoff_alt_m))
    return reference_from_name(cfg.trajectory, **params)


def build_pmpc_config(cfg: FlightConfig, *, is_simulator: bool = True) -> PMPCConfig:
    """Return the PMPCConfig: ``cfg.pmpc`` table, the interface, worker-mode training.

    In the built-in simulator's lockstep, vehicle time waits for each setpoint, so a fit need
    not be adopted whenever the worker happens to finish it (wall time): it is adopted
    ``LOCKSTEP_ADOPT_AFTER_TICKS`` ticks after its hand-over (``adopt_after_ticks``), which
    makes the flight reproducible. Anywhere else a tick must not wait for a fit: a
    ``pmpc.adopt_after_ticks`` set there is refused (ConfigError).
    """
    table = dict(cfg.pmpc)
    table.pop("learner", None)
    if "altitude_floor_m" in dict(table.get("mpc", {})):
        raise ConfigError("pmpc.mpc.altitude_floor_m: set the flight's safety.altitude_floor_m "
                          "(the MPC, the safety filter and the ground watch share it)")
    base = dataclass_from_dict(PMPCConfig, table, "pmpc") if table else PMPCConfig()
    mpc = replace(base.mpc, interface=cfg.interface,
                  altitude_floor_m=cfg.safety.altitude_floor_m)
    out = replace(base, mpc=mpc, mode=TrainingMode.WORKER)
    lockstep = is_simulator and cfg.sim_time_mode == "lockstep"
    if not lockstep and out.adopt_after_ticks > 0:
        raise ConfigError(
            f"pmpc.adopt_after_ticks = {out.adopt_after_ticks}: only for the built-in "
            "simulator's lockstep (in real time a tick would wait for the learner); remove it")
    if lockstep and "adopt_after_ticks" not in table:
        out = replace(out, adopt_after_ticks=min(LOCKSTEP_ADOPT_AFTER_TICKS,
                                                 max(out.train_every_ticks, 1)))
    return out


def build_nominal(
    cfg: FlightConfig, model_params: QuadrotorParams | None = None, *, is_simulator: bool = True
) -> Any:
    """Return the flight's nominal model (see :func:`build_controller`)."""
    base = model_params or dataclass_from_dict(QuadrotorParams, cfg.vehicle, "vehicle")
    if is_simulator and cfg.sim_model_error_fraction > 0:
        rng = np.random.default_rng(cfg.seed)
        params = base.perturbed(rng, cfg.sim_model_error_fraction)
    else:
        params = base
    return nominal_model(cfg.interface, params, 1.0 / cfg.rate_hz)


def build_controller(
    cfg: FlightConfig,
    reference: Reference,
    model_params: QuadrotorParams | None = None,
    *,
    is_simulator: bool = True,
    train: bool = True,
) -> tuple[ParallelMPC, Any]:
    """Return (ParallelMPC, nominal model) for a flight.

    ``model_params``: the built-in simulator's airframe; for a real vehicle the nominal
    parameters are ``cfg.vehicle`` (``QuadrotorParams`` fields; default the paper's airframe).
    On the simulator they are made ``cfg.sim_model_error_fraction`` off with ``cfg.seed``: the
    same construction as the in-process reproduction's ``pmpc`` controller, so the two compare.
    The learner is ``LearnerConfig.product()`` unless ``cfg.pmpc["learner"]`` names another
    preset or overrides fields (``LearnerConfig.from_table``). ``train`` False: the same
    controller that never trains and starts from no checkpoint (no worker thread; the
    start-up step timing of ``step_margin``).
    """
    dt = 1.0 / cfg.rate_hz
    nominal = build_nominal(cfg, model_params, is_simulator=is_simulator)
    lcfg = LearnerConfig.from_table(cfg.pmpc.get("learner", {}), where="pmpc.learner")
    learner = ArtificialSystem(lcfg, interface=cfg.interface, dt_s=dt, nominal=nominal)
    pcfg = build_pmpc_config(cfg, is_simulator=is_simulator)
    if not train:
        pcfg = replace(pcfg, train_every_ticks=0)
    runner: ThreadedFitRunner[Any] | None = (
        ThreadedFitRunner() if pcfg.mode is TrainingMode.WORKER and train else None)
    pm = ParallelMPC(pcfg, nominal, learner, reference, fit_runner=runner)
    if cfg.model_path and train:
        from pmpc_offboard.checkpoint import load_checkpoint

        _, snap = load_checkpoint(cfg.model_path)
        gate = pm.warm_start(snap)
        log.info("warm start from %s: %d transitions, gate %s", cfg.model_path, len(snap),
                 "passed" if gate is not None and gate.use_learned else "kept the nominal model")
    return pm, nominal
