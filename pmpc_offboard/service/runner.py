"""``fly()``: the offboard daemon's library entry point (``pmpc-offboard fly`` calls it).

One ``asyncio.TaskGroup`` owns every task of a flight: the MAVLink client (receiver + companion
heartbeat), telemetry dispatch into the state assembly, the control loop (ticks clocked by vehicle
time, with its wall-clock watchdog), the learner monitor, the optional console and the
supervisor's state machine. ``ParallelMPC`` trains in its own worker thread (``mode='worker'``)
and its step runs in a dedicated single thread, so neither blocks the event loop. When the
supervisor is done (or fails) the group is cancelled, the logs are flushed and
``out_dir/summary.json`` is written.

``vehicle_uri=None`` starts the built-in simulator (``sim_bridge.mavlink.vehicle``) on free
loopback ports and flies it; its scenario clock starts at ``track_start_s`` so the flight and the
in-process reproduction see the same events at the same trajectory times. With a signing key the
simulator's offboard link uses the same key, strict, like a vehicle provisioned with it.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import functools
import json
import logging
import math
import os
import signal
import sys
import time
from collections.abc import AsyncIterator, Awaitable, Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from pmpc_offboard.algorithm.artificial_system import (
    LEARNER_PRESETS,
    ArtificialSystem,
    LearnerConfig,
)
from pmpc_offboard.algorithm.layout import Interface
from pmpc_offboard.algorithm.parallel_mpc import (
    ABLATIONS,
    ParallelMPC,
    PMPCConfig,
    TrainingMode,
)
from pmpc_offboard.algorithm.quadrotor import QuadrotorParams, nominal_model
from pmpc_offboard.algorithm.references import Reference, reference_from_name
from pmpc_offboard.checkpoint import FLIGHT_CHECKPOINT, save_flight_checkpoint
from pmpc_offboard.config import dataclass_from_dict
from pmpc_offboard.errors import ConfigError, LinkError, PmpcError, VehicleError
from pmpc_offboard.learning.worker import ThreadedFitRunner
from pmpc_offboard.link.px4 import Px4Client
from pmpc_offboard.link.signing import KEY_ENV_VAR, SigningConfig
from pmpc_offboard.link.transport import MavlinkLink, open_link
from pmpc_offboard.metrics import PhaseSchedule, percentiles_ms, tracking_metrics
from pmpc_offboard.mission.path import Home
from pmpc_offboard.service.control_loop import ControlLoop
from pmpc_offboard.service.controller_process import ControllerProcess
from pmpc_offboard.service.flight_config import FlightConfig
from pmpc_offboard.service.flight_figures import tracking_figure
from pmpc_offboard.service.ground_watch import GroundWatch, GroundWatchConfig
from pmpc_offboard.service.hover_thrust import HoverThrustEstimator
from pmpc_offboard.service.mission_setup import (
    MISSION_TRAJECTORIES,
    MissionSetup,
    build_mission,
    fetch_vehicle_plan,
    load_plan,
)
from pmpc_offboard.service.plan import FlightPlan
from pmpc_offboard.service.recorder import ControllerLog, TlogRecorder
from pmpc_offboard.service.safety import SafetyLimits
from pmpc_offboard.service.state_assembly import StateAssembler
from pmpc_offboard.service.supervisor import (
    Outcome,
    Supervisor,
    SupervisorReport,
    VehicleStatus,
)
from pmpc_offboard.service.vehicle_adapter import Px4Vehicle

log = logging.getLogger(__name__)

#: [s] default vehicle time of the track start on the built-in simulator (take-off done by then).
SIM_TRACK_START_S = 8.0
#: Environment variable holding the MAVLink 2 signing key (hex or passphrase).
SIGNING_KEY_ENV = KEY_ENV_VAR
#: Fraction of the control period a step may take before the previous setpoint is resent in its
#: place (no gap in the stream longer than one period).
STEP_BUDGET_FRACTION = 0.8
#: Ticks between a snapshot's hand-over to the learner worker and the adoption of its fit in the
#: built-in simulator's lockstep (``build_pmpc_config``). Close to real time at 50 Hz, where a
#: fit (≈ 9 ms alone) is published within one or two ticks; measured in a 40 s lockstep flight:
#: the steps waited 0.26 s in all for its ~200 fits.
LOCKSTEP_ADOPT_AFTER_TICKS = 2


@dataclass
class FlightSummary:
    """What ``fly()`` returns; ``summary`` is what ``out_dir/summary.json`` holds."""

    outcome: Outcome
    reason: str
    out_dir: Path
    summary: dict[str, Any]

    @property
    def ok(self) -> bool:
        """Return True for a completed or a cleanly interrupted (landed) flight: exit status 0."""
        return self.outcome in (Outcome.COMPLETED, Outcome.INTERRUPTED)


@dataclass
class SimHooks:
    """Test/benchmark hooks for the built-in simulator (ignored with ``vehicle_uri``)."""

    #: UDP port of a ground-station client the simulator also sends to (its GCS link).
    gcs_port: int | None = None
    #: called with (SimVehicle, daemon link port) once the simulator runs; may return the port
    #: the simulator should send the daemon's traffic to (a relay), or None.
    relay: Callable[[int], Awaitable[int]] | None = None
    #: called with the running SimVehicle.
    on_start: Callable[[Any], None] | None = None
    #: extra coroutine functions run in the flight's task group: f(flight) -> None.
    tasks: list[Callable[[Flight], Awaitable[None]]] = field(default_factory=list)
    #: the simulator's scenario (``sim_bridge.core.scenario.Scenario``: events of a test or a
    #: campaign) instead of the named ``FlightConfig.scenario``.
    scenario: Any = None


def safety_limits(cfg: FlightConfig) -> SafetyLimits:
    """Return the safety filter's limits from a FlightConfig."""
    return SafetyLimits(
        tilt_max_rad=cfg.tilt_max_rad,
        thrust_min_norm=cfg.thrust_min_norm,
        thrust_max_norm=cfg.thrust_max_norm,
        rate_max_rad_s=cfg.rate_max_rad_s,
        geofence_min_ned_m=cfg.geofence_min_ned_m,
        geofence_max_ned_m=cfg.geofence_max_ned_m,
        brake_m_s2=cfg.geofence_brake_m_s2,
        altitude_floor_m=cfg.altitude_floor_m,
    )


def check_reference_above_floor(cfg: FlightConfig, reference: Reference) -> None:
    """Raise ConfigError if the reference goes below the altitude floor within the flight.

    Sampled every 50 ms over the tracking duration; heights above the NED origin (z up).
    """
    floor = cfg.altitude_floor_m
    if floor is None:
        return
    t = np.arange(0.0, cfg.duration_s + 1e-9, 0.05)
    lowest = float(np.min(-np.asarray(reference.target_states(t))[:, 2]))
    if lowest < floor:
        raise ConfigError(
            f"trajectory {cfg.trajectory!r} goes down to {lowest:.2f} m above the take-off "
            f"ground, below altitude_floor_m ({floor} m): raise the trajectory "
            "(trajectory_params) or lower altitude_floor_m")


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
        raise ConfigError("pmpc.mpc.altitude_floor_m: set the flight's altitude_floor_m instead "
                          "(the MPC, the safety filter and the ground watch share it)")
    base = dataclass_from_dict(PMPCConfig, table, "pmpc") if table else PMPCConfig()
    mpc = replace(base.mpc, interface=cfg.interface, altitude_floor_m=cfg.altitude_floor_m)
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
) -> tuple[ParallelMPC, Any]:
    """Return (ParallelMPC, nominal model) for a flight.

    ``model_params``: the built-in simulator's airframe; for a real vehicle the nominal
    parameters are ``cfg.vehicle`` (``QuadrotorParams`` fields; default the paper's airframe).
    On the simulator they are made ``cfg.sim_model_error_fraction`` off with ``cfg.seed``: the
    same construction as the in-process reproduction's ``pmpc`` controller, so the two compare.
    The learner is ``LearnerConfig.product()`` unless ``cfg.pmpc["learner"]`` names another
    preset or overrides fields (``LearnerConfig.from_table``).
    """
    dt = 1.0 / cfg.rate_hz
    nominal = build_nominal(cfg, model_params, is_simulator=is_simulator)
    lcfg = LearnerConfig.from_table(cfg.pmpc.get("learner", {}), where="pmpc.learner")
    learner = ArtificialSystem(lcfg, interface=cfg.interface, dt_s=dt, nominal=nominal)
    pcfg = build_pmpc_config(cfg, is_simulator=is_simulator)
    runner: ThreadedFitRunner[Any] | None = (
        ThreadedFitRunner() if pcfg.mode is TrainingMode.WORKER else None)
    pm = ParallelMPC(pcfg, nominal, learner, reference, fit_runner=runner)
    if cfg.model_path:
        from pmpc_offboard.checkpoint import load_checkpoint

        _, snap = load_checkpoint(cfg.model_path)
        gate = pm.warm_start(snap)
        log.info("warm start from %s: %d transitions, gate %s", cfg.model_path, len(snap),
                 "passed" if gate is not None and gate.use_learned else "kept the nominal model")
    return pm, nominal


class Flight:
    """One flight's objects, wired (constructor injection all the way down)."""

    def __init__(
        self,
        cfg: FlightConfig,
        client: Px4Client,
        *,
        out_dir: Path,
        is_simulator: bool,
        time_scale: float = 1.0,
        home_alt_amsl_m: float | None = None,
        model_params: QuadrotorParams | None = None,
        mission: MissionSetup | None = None,
    ) -> None:
        self.cfg = cfg
        self.client = client
        self.out_dir = out_dir
        self.is_simulator = is_simulator
        self.assembler = StateAssembler()
        self.status = VehicleStatus()
        self.limits = mission.limits if mission is not None else safety_limits(cfg)
        self.reference: Reference = (mission.reference if mission is not None
                                     else build_reference(cfg))
        if mission is None:
            check_reference_above_floor(cfg, self.reference)
        #: the mission flown (summary.json's ``mission``), None for a named trajectory
        self.mission_info = mission.info if mission is not None else None
        self.plan = FlightPlan(self.reference, self.limits)
        lockstep = is_simulator and cfg.sim_time_mode == "lockstep"
        self.pmpc: ParallelMPC | ControllerProcess
        if cfg.controller_process and not lockstep:
            # the step gets its own interpreter lock (controller_process.py)
            self.pmpc = ControllerProcess(
                functools.partial(build_controller, cfg, self.plan, model_params,
                                  is_simulator=is_simulator),
                self.plan,
            )
            self.nominal = build_nominal(cfg, model_params, is_simulator=is_simulator)
        else:
            self.pmpc, self.nominal = build_controller(cfg, self.plan, model_params,
                                                       is_simulator=is_simulator)
            # in real time the control loop runs the next tick's preparation after each send;
            # in lockstep the simulator waits for the setpoint and answers at once, so a
            # deferred preparation would only delay the next step: it runs inside the step
            self.pmpc.defer_preparation = not lockstep
        self.vehicle = Px4Vehicle(client, takeoff_alt_m=cfg.takeoff_alt_m,
                                  home_alt_amsl_m=home_alt_amsl_m)
        self.recorder = ControllerLog(out_dir / "controller.csv")
        self.loop = ControlLoop(
            controller=self.pmpc,
            assembler=self.assembler,
            plan=self.plan,
            sink=self.vehicle,
            limits=self.limits,
            interface=cfg.interface,
            period_s=cfg.period_s,
            hover_thrust_fn=self._hover_thrust,
            recorder=self.recorder,
            status_fn=lambda: (str(self.supervisor.phase), self.status.mode, self.status.armed,
                               self.status.in_air),
            step_in_thread=cfg.step_in_thread,
            stale_hold_periods=cfg.stale_hold_periods,
            stale_limit_s=cfg.stale_limit_s,
            time_scale=time_scale,
            watchdog_stall_s=cfg.watchdog_stall_s,
            overrun_fraction=cfg.overrun_abort_fraction,
            # lockstep: vehicle time waits for each setpoint, so a step has no wall deadline
            step_budget_fraction=None if lockstep else STEP_BUDGET_FRACTION,
            transport_delay_s=(cfg.transport_delay_s
                               if cfg.delay_compensation and not lockstep else None),
            lockstep=lockstep,
            ground_watch=GroundWatch(GroundWatchConfig(
                altitude_floor_m=cfg.altitude_floor_m,
                breach_margin_m=cfg.floor_breach_margin_m)),
            landed_state_fn=lambda: self.status.landed_state,
            hover_estimator=HoverThrustEstimator(),
        )
        self.supervisor = Supervisor(
            config=cfg,
            vehicle=self.vehicle,
            status=self.status,
            assembler=self.assembler,
            loop=self.loop,
            plan=self.plan,
            is_simulator=is_simulator,
            time_scale=time_scale,
            # Re-phasing the simulator's streams at a lockstep boundary was tried and made the
            # sample times irregular (sim_bridge's lockstep/stream scheduling): not used.
            on_prestream=None,
        )
        self.learner_updates = 0
        self.t_wall_start = time.monotonic()
        #: the first task failure (it ends the flight with a landing), or "".
        self.task_failure = ""
        #: file name of the checkpoint left in out_dir at teardown (None: not written).
        self.checkpoint: str | None = None

    async def _guard(self, name: str, coro: Awaitable[Any]) -> None:
        """Run a task; if it fails, log it and ask the supervisor for a safe end (land)."""
        try:
            await coro
        except asyncio.CancelledError:
            raise
        except Exception as exc:
            log.exception("task %s failed: landing", name)
            self.task_failure = self.task_failure or f"task {name} failed: {exc!r}"
            if name == "control-loop":
                self.loop.stop_commanding("task_failed")
            self.supervisor.request_stop()

    def _hover_thrust(self, x: np.ndarray) -> float:
        # The nominal model's trim (pure); ParallelMPC.hover_setpoint would reset its chain.
        return float(self.nominal.trim_input(x)[0])

    async def monitor_learner(self) -> None:
        """Log each model the learner publishes; surface a dead worker."""
        seen = 0
        while True:
            await asyncio.sleep(0.5)
            fits = int(getattr(self.pmpc, "fits", 0))
            if fits != seen:
                source, version, _ = self.pmpc.model_in_use
                log.info("learner: %d fits, planning with %s model v%d", fits, source, version)
                seen = fits
            self.learner_updates = fits
            err = getattr(self.pmpc, "worker_error", None)
            if err is not None:
                log.error("learner worker died: %r (the MPC keeps the last published model)", err)
                return

    async def run(self, extra: list[Callable[[Flight], Awaitable[None]]] | None = None,
                  console: bool = False) -> SupervisorReport:
        """Run every task in one TaskGroup until the supervisor finishes; return its report."""
        self.recorder.open()
        try:
            async with asyncio.TaskGroup() as tg:
                tasks = [
                    tg.create_task(self._guard("px4-client", self.client.run())),
                    tg.create_task(self._guard("telemetry", self.vehicle.run_telemetry(
                        self.assembler, self.status, self.loop.notify))),
                    tg.create_task(self._guard("control-loop", self.loop.run())),
                    tg.create_task(self._guard("learner-monitor", self.monitor_learner())),
                ]
                if console:
                    from pmpc_offboard.service.console import run_console

                    tasks.append(tg.create_task(self._guard("console", run_console(self))))
                for fn in extra or []:
                    tasks.append(tg.create_task(self._guard("hook", fn(self))))
                try:
                    await self.client.wait_heartbeat(self.cfg.connect_timeout_s)
                except VehicleError as exc:
                    hint = _signing_hint(self.client.link.stats.drops)
                    raise LinkError(f"no vehicle answered: {exc}{hint}") from exc
                await self.vehicle.request_streams(self.cfg.rate_hz)
                report = await self.supervisor.run()
                if self.task_failure and not report.reason:
                    report.reason = self.task_failure
                for t in tasks:
                    t.cancel()
        except BaseExceptionGroup as eg:
            # Surface the project's own error (LinkError, VehicleError...) to the CLI, not a group.
            leaf = _first_leaf(eg)
            if isinstance(leaf, PmpcError):
                raise leaf from eg
            raise
        finally:
            self.loop.close()
            self.recorder.close()
            # the live pool, in `replay --mode fit`'s checkpoint format (never raises); a
            # controller process holds the pool and writes it itself as it stops
            ckpt = self.out_dir / FLIGHT_CHECKPOINT
            if isinstance(self.pmpc, ControllerProcess):
                self.checkpoint = self.pmpc.close(ckpt)
            else:
                self.pmpc.close()
                self.checkpoint = save_flight_checkpoint(ckpt, self.pmpc, source=str(self.out_dir))
        return report


def _first_leaf(eg: BaseExceptionGroup) -> BaseException:
    exc: BaseException = eg
    while isinstance(exc, BaseExceptionGroup) and exc.exceptions:
        exc = exc.exceptions[0]
    return exc


def schedule_for(cfg: FlightConfig, is_simulator: bool) -> PhaseSchedule:
    """Return the metric phases of a flight: the scenario's events on the built-in simulator."""
    if not is_simulator:
        return PhaseSchedule(change_t_s=None, disturbance_t_s=None)
    from sim_bridge.core.scenario import named_scenario

    sc = named_scenario(cfg.scenario, seed=cfg.seed)
    change = list(getattr(sc, "change_times_s", ()))
    impulses = [e.t_s for e in sc.events if type(e).__name__ == "Impulse"]
    return PhaseSchedule(
        change_t_s=min(change) if change else None,
        disturbance_t_s=min(impulses) if impulses else None,
    )


def summarize(flight: Flight, report: SupervisorReport, schedule: PhaseSchedule) -> dict[str, Any]:
    """Return summary.json's content (metric names as the reproduction's, ``metrics.py``)."""
    st = flight.loop.stats
    out: dict[str, Any] = {
        "outcome": str(report.outcome),
        "reason": report.reason,
        "phases": [[t if math.isfinite(t) else None, p] for t, p in report.phases],
        "mode_changes": [[t if math.isfinite(t) else None, m]
                         for t, m in flight.status.mode_changes],
        "config": _jsonable(flight.cfg.__dict__),
        "rate_hz": flight.cfg.rate_hz,
        "interface": str(flight.cfg.interface),
        "ticks": st.ticks,
        "track_ticks": st.track_ticks,
        "tick_latency_ms": percentiles_ms(st.latencies_s),
        "step_time_ms": percentiles_ms(st.step_s),
        "deadline_misses": st.deadline_misses + st.skipped_boundaries,
        # over every tick boundary the loop should have served (ticks + those lost while busy)
        "deadline_miss_fraction": (
            (st.deadline_misses + st.skipped_boundaries) / (st.ticks + st.skipped_boundaries)
            if st.ticks else None
        ),
        "late_ticks": st.deadline_misses,
        "skipped_boundaries": st.skipped_boundaries,
        "learner_updates": int(getattr(flight.pmpc, "fits", 0)),
        # the experience pool's and gate's counters (transitions skipped, transients dropped...)
        "learner": flight.pmpc.counters(),
        "checkpoint": flight.checkpoint,
        "model_versions": sorted(st.model_versions),
        "fallbacks": st.fallbacks,
        # steps over their budget (the plan's input flown instead) and unchanged re-sends that
        # kept the setpoint stream within one period while a step ran
        "step_overruns": st.step_overruns,
        "keepalives": st.keepalives,
        "not_sent_ticks": st.not_sent_ticks,
        "step_errors": st.step_errors,
        "safety_limited": dict(st.safety_limited),
        "stale_events": st.stale_events,
        "stale_hold_ticks": st.stale_hold_ticks,
        # lockstep: samples left unanswered because the simulator was a step ahead
        "lockstep_resyncs": st.lockstep_resyncs,
        # safety events in time order (safety filter spans, stale holds, end of commanding...)
        "events": flight.loop.events.as_list(),
        "events_dropped": flight.loop.events.dropped,
        "resumed": report.resumed,
        "mission": flight.mission_info,
        "stale_limit_hit": report.stale_limit_hit,
        # ground contact and altitude-floor breaches while tracking (ground_watch.py)
        "safety": _safety_summary(flight),
        "telemetry_dropped": dict(flight.assembler.dropped),
        "link": flight.client.link.stats.as_dict(),
        # MAVLink 2 signing of the daemon's link (None: unsigned): frames verified, drops by reason
        "signing": _signing_summary(flight.client.link),
        "wall_time_s": time.monotonic() - flight.t_wall_start,
    }
    if flight.loop.track_log:
        t = np.array([r[0] for r in flight.loop.track_log])
        pos = np.array([r[1] for r in flight.loop.track_log])
        ref = np.array([r[2] for r in flight.loop.track_log])
        out.update(tracking_metrics(t, pos, ref, schedule))
        fig = tracking_figure(flight.out_dir, t, pos, ref, schedule, out["events"])
        out["figures"] = [fig] if fig else []
    else:
        out["rmse_m"] = {}
        out["figures"] = []
    return out


def _safety_summary(flight: Flight) -> dict[str, Any]:
    """Return summary.json's ``safety`` table: the ground watch and the hover estimate."""
    loop = flight.loop
    out: dict[str, Any] = (loop.ground_watch.summary() if loop.ground_watch is not None
                           else {"events": []})
    out["safety_stop"] = loop.safety_event.is_set()
    est = loop.hover_estimator
    if est is not None and loop.last_state is not None:
        prior = float(flight.nominal.trim_input(loop.last_state.x)[0])
        out["hover_thrust_prior_norm"] = prior
        out["hover_thrust_estimate_norm"] = est.hover_thrust(prior)
    return out


def _signing_hint(drops: dict[str, int]) -> str:
    """Return why a signed link heard no vehicle, from its drop counts ('' if not signing)."""
    if drops.get("bad_signature", 0):
        return "; the vehicle's frames are signed with another key"
    if drops.get("unsigned", 0):
        return ("; the vehicle's frames are unsigned: provision the key on it (SETUP_SIGNING "
                "over a trusted link) or fly without a signing key")
    return ""


def _signing_summary(link: Any) -> dict[str, Any] | None:
    state = getattr(link, "signing", None)
    return None if state is None else state.summary()


def _jsonable(v: Any) -> Any:
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_jsonable(x) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, int | float | str | bool) or v is None:
        return v
    return str(v)


@contextlib.asynccontextmanager
async def _builtin_simulator(
    cfg: FlightConfig, daemon_port: int, hooks: SimHooks, signing: SigningConfig | None = None
) -> AsyncIterator[Any]:
    from sim_bridge.core.scenario import named_scenario
    from sim_bridge.core.simulation import SensorNoise, Simulation
    from sim_bridge.mavlink.vehicle import LinkConfig, SimVehicle, VehicleConfig

    target = daemon_port
    if hooks.relay is not None:
        target = await hooks.relay(daemon_port)
    # the daemon's key, strict: unsigned and wrongly signed frames never reach the autopilot
    sim_signing = None if signing is None else SigningConfig(signing.key)
    links = [LinkConfig(f"udpout://127.0.0.1:{target}", "offboard", "onboard", sim_signing)]
    if hooks.gcs_port is not None:
        links.append(LinkConfig(f"udpout://127.0.0.1:{hooks.gcs_port}", "gcs", "normal"))
    noise = SensorNoise.preset(cfg.sim_sensor_noise, delay_s=cfg.sim_estimator_delay_s)
    scenario = (hooks.scenario if hooks.scenario is not None
                else named_scenario(cfg.scenario, seed=cfg.seed))
    sim = Simulation(scenario=scenario, seed=cfg.seed, sensor_noise=noise)
    track_start = cfg.track_start_s if cfg.track_start_s is not None else 0.0
    sim.reset(None, scenario_start_s=track_start)
    lockstep = cfg.sim_time_mode == "lockstep"
    vcfg = VehicleConfig(
        links=tuple(links),
        speed=cfg.sim_speed,
        lockstep=lockstep,
        lockstep_dt_s=cfg.period_s,
        seed=cfg.seed,
    )
    async with SimVehicle(vcfg, simulation=sim) as vehicle:
        if hooks.on_start is not None:
            hooks.on_start(vehicle)
        yield vehicle


async def fly(
    config: FlightConfig,
    *,
    vehicle_uri: str | None,
    out_dir: Path,
    console: bool = False,
    signing: SigningConfig | None = None,
    install_signal_handlers: bool = False,
    sim_hooks: SimHooks | None = None,
    metric_schedule: PhaseSchedule | None = None,
) -> FlightSummary:
    """Fly ``config`` and return the summary (also ``out_dir/summary.json``).

    ``vehicle_uri`` None: start the built-in simulator on free loopback ports and fly it
    (``track_start_s`` defaults to ``SIM_TRACK_START_S`` there). Otherwise connect to the URI
    (e.g. ``udpin://0.0.0.0:14540`` for PX4 SITL); arming then needs ``confirm_real_vehicle``.
    ``install_signal_handlers``: SIGINT/SIGTERM -> graceful landing (the CLI sets it).
    ``metric_schedule``: the phases of the tracking metrics (default: the built-in simulator's
    scenario events, none for another vehicle; a benchmark that knows a separate simulator's
    scenario passes them).
    """
    out_dir = Path(out_dir)
    hooks = sim_hooks or SimHooks()
    is_sim = vehicle_uri is None
    cfg = config
    plan = load_plan(cfg)  # a bad plan file stops here, before anything connects
    out_dir.mkdir(parents=True, exist_ok=True)
    if is_sim and cfg.track_start_s is None:
        cfg = replace(cfg, track_start_s=SIM_TRACK_START_S)
    time_scale = cfg.sim_speed if is_sim and cfg.sim_time_mode == "realtime" else 1.0
    # what was flown, next to its logs (the TOML it came from may change later)
    (out_dir / "config.json").write_text(json.dumps(_jsonable(asdict(cfg)), indent=2))
    tlog = TlogRecorder(out_dir / "flight.tlog")
    tlog.open()
    try:
        link: MavlinkLink = await open_link(
            "udpin://127.0.0.1:0" if is_sim else str(vehicle_uri), signing=signing,
            frame_hook=tlog.hook,
        )
    except BaseException:
        tlog.close()
        raise
    loop = asyncio.get_running_loop()
    installed: list[signal.Signals] = []
    try:
        async with contextlib.AsyncExitStack() as stack:
            home_alt: float | None = None
            params: QuadrotorParams | None = None
            if is_sim:
                from pmpc_offboard.experiment.closed_loop import nominal_params_of

                assert link.local_address is not None
                vehicle = await stack.enter_async_context(
                    _builtin_simulator(cfg, int(link.local_address[1]), hooks, signing))
                home_alt = float(vehicle.config.home.alt_m)
                params = nominal_params_of(vehicle.simulation)
            client = Px4Client(link)
            mission: MissionSetup | None = None
            if cfg.trajectory in MISSION_TRAJECTORIES:
                sim_home = None
                if is_sim:
                    h = vehicle.config.home
                    sim_home = Home(h.lat_deg, h.lon_deg, h.alt_m, (0.0, 0.0, 0.0))
                plan_, home = await fetch_vehicle_plan(client, cfg, plan, sim_home)
                mission = build_mission(cfg, plan_, home, safety_limits(cfg),
                                        build_pmpc_config(cfg, is_simulator=is_sim).mpc)
                cfg = replace(cfg, duration_s=mission.duration_s)
            flight = Flight(cfg, client, out_dir=out_dir, is_simulator=is_sim,
                            time_scale=time_scale, home_alt_amsl_m=home_alt,
                            model_params=params, mission=mission)
            if install_signal_handlers:
                for sig in (signal.SIGINT, signal.SIGTERM):
                    loop.add_signal_handler(sig, flight.supervisor.request_stop)
                    installed.append(sig)
            report = await flight.run(hooks.tasks if is_sim else None, console=console)
    finally:
        for sig in installed:
            loop.remove_signal_handler(sig)
        link.close()
        tlog.close()
    schedule = metric_schedule if metric_schedule is not None else schedule_for(cfg, is_sim)
    summary = summarize(flight, report, schedule)
    (out_dir / "summary.json").write_text(json.dumps(_jsonable(summary), indent=2))
    log.info("flight %s: %s", report.outcome, report.reason)
    return FlightSummary(report.outcome, report.reason, out_dir, summary)


def flight_config_from_args(base: FlightConfig | None = None, **overrides: Any) -> FlightConfig:
    """Return ``base`` (default FlightConfig) with the non-None ``overrides`` applied."""
    cfg = base or FlightConfig()
    changes = {k: v for k, v in overrides.items() if v is not None}
    if "interface" in changes:
        changes["interface"] = Interface(changes["interface"])
    try:
        return replace(cfg, **changes)
    except TypeError as exc:
        raise ConfigError(str(exc)) from exc


__all__ = [
    "SIM_TRACK_START_S",
    "Flight",
    "FlightSummary",
    "SimHooks",
    "build_controller",
    "build_reference",
    "fly",
    "safety_limits",
    "summarize",
]


def add_fly_arguments(p: Any) -> None:
    """Add the ``fly`` options to an argparse parser (the CLI subcommand and ``-m service``)."""
    p.add_argument("--connect", metavar="URI",
                   help="vehicle link: udpin://0.0.0.0:14540 (PX4 SITL), udpout://H:P, "
                        "tcpout://H:P, serial:///dev/ttyACM0:921600; absent: the built-in "
                        "simulator is started on loopback and flown")
    p.add_argument("--config", metavar="FILE.toml",
                   help="TOML file with a [fly] table (FlightConfig fields; flags win)")
    p.add_argument("--trajectory",
                   help="reference: helix (eq. 27, default), circle, figure8, hover, or "
                        "mission: download the vehicle's mission (and fence) and fly it")
    p.add_argument("--plan", metavar="FILE.plan",
                   help="fly a QGroundControl plan file (its mission as the reference, its "
                        "geofence as the safety box); bad or unknown items exit 2")
    p.add_argument("--duration", type=float, metavar="S",
                   help="tracking duration (default 40 s; a mission or plan flies to its end)")
    p.add_argument("--interface", choices=["attitude", "rates"],
                   help="SET_ATTITUDE_TARGET with attitude + thrust (default) or rates + thrust")
    p.add_argument("--rate", type=float, metavar="HZ", help="control rate (default 50 Hz)")
    p.add_argument("--scenario", help="built-in simulator scenario: paper (default), nominal, "
                                      "payload, rotor_loss, wind, battery")
    p.add_argument("--learner", choices=list(LEARNER_PRESETS),
                   help="the artificial system: product (default) or paper (eq. 6 state "
                        "target, sigmoid features, gradient rule 10), or a benchmark variant")
    p.add_argument("--ablate", metavar="LAYER,...",
                   help=f"switch layers of the parallel MPC off: {','.join(ABLATIONS)} ('none': "
                        "all on, the default)")
    p.add_argument("--sensor-noise", choices=["px4", "off"],
                   help="built-in simulator only: noise of the state estimate it reports, px4 "
                        "(default: white noise of 1 sigma 2 cm, 5 cm/s, 0.5 deg, 0.02 rad/s, "
                        "as SITL and real vehicles have) or off (the exact state)")
    p.add_argument("--out", default="flight", metavar="DIR",
                   help="output directory: summary.json, controller.csv, figures")
    p.add_argument("--console", action=argparse.BooleanOptionalAction, default=None,
                   help="live console view (default: on when stderr is a terminal)")
    p.add_argument("--confirm-real-vehicle", action="store_true",
                   help="required to arm anything that is not the built-in simulator")
    p.add_argument("--resume-airborne", action="store_true", default=None,
                   help="take back a vehicle found armed and in the air in PX4's Hold "
                        "(AUTO_LOITER), e.g. after a daemon restart: no ARM, no take-off; "
                        "refused while PX4 lands or returns (AUTO_LAND, AUTO_RTL)")
    p.add_argument("--model", metavar="CKPT",
                   help="warm-start the learner from a checkpoint: a flight's DIR/model.ckpt or "
                        "`replay --mode fit`'s model.npz")
    p.add_argument("--signing-key", metavar="FILE",
                   help="MAVLink 2 signing, strict: sign every frame and drop unsigned or "
                        "badly signed ones, key from FILE (mode 0600: raw 32 bytes, 64 hex "
                        "digits or a passphrase); or set PMPC_MAVLINK_KEY. Without --connect "
                        "the built-in simulator uses the same key. The key is never logged")


def build_arg_parser() -> Any:
    """Return the argument parser of ``python -m pmpc_offboard.service`` (= ``fly`` options)."""
    p = argparse.ArgumentParser(
        prog="python -m pmpc_offboard.service",
        description="Fly the Parallel MPC offboard (no --connect: the built-in simulator).",
    )
    add_fly_arguments(p)
    p.add_argument("-q", "--quiet", action="store_true", help="warnings only")
    return p


def run_from_args(args: Any) -> FlightSummary:
    """Fly what parsed ``fly`` arguments describe (SIGINT/SIGTERM land); return the summary."""
    cfg = config_from_args(args)
    # the learner and MPC tables are read when the flight is built: refuse bad ones before
    # anything starts (ConfigError -> exit 2)
    build_pmpc_config(cfg, is_simulator=args.connect is None)
    LearnerConfig.from_table(cfg.pmpc.get("learner", {}), where="pmpc.learner")
    console = args.console if args.console is not None else sys.stderr.isatty()
    signing: SigningConfig | None = None
    key_file = getattr(args, "signing_key", None)
    if key_file:
        signing = SigningConfig.from_file(key_file)
    elif os.environ.get(SIGNING_KEY_ENV):
        signing = SigningConfig.from_env(SIGNING_KEY_ENV)
    return asyncio.run(fly(cfg, vehicle_uri=args.connect, out_dir=Path(args.out),
                           console=console, signing=signing, install_signal_handlers=True))


def config_from_args(args: Any) -> FlightConfig:
    """Return the FlightConfig of parsed ``fly`` arguments (TOML ``[fly]`` table, then flags)."""
    base = FlightConfig()
    if args.config:
        from pmpc_offboard.config import load_toml

        doc = load_toml(args.config)
        base = FlightConfig.from_dict(doc.get("fly", doc))
    pmpc = dict(base.pmpc)
    if getattr(args, "learner", None):
        learner = pmpc.get("learner")
        pmpc["learner"] = ({**learner, "preset": args.learner} if isinstance(learner, dict)
                           else args.learner)
    if getattr(args, "ablate", None) is not None:
        text = str(args.ablate).strip()
        pmpc["ablate"] = ([] if text.lower() in ("", "none")
                          else [n.strip() for n in text.split(",") if n.strip()])
    return flight_config_from_args(
        base,
        pmpc=pmpc if pmpc != base.pmpc else None,
        trajectory=args.trajectory,
        plan_path=getattr(args, "plan", None),
        duration_s=args.duration,
        interface=args.interface,
        rate_hz=args.rate,
        scenario=args.scenario,
        confirm_real_vehicle=True if args.confirm_real_vehicle else None,
        model_path=getattr(args, "model", None),
        resume_airborne=True if getattr(args, "resume_airborne", None) else None,
        sim_sensor_noise=getattr(args, "sensor_noise", None),
    )


def main(argv: list[str] | None = None) -> int:
    """Run one flight from the command line; return 0 for a completed or landed flight."""
    args = build_arg_parser().parse_args(argv)
    logging.basicConfig(
        level=logging.WARNING if args.quiet else logging.INFO,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    return 0 if run_from_args(args).ok else 1
