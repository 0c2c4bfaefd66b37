"""``fly()``: one flight from connect to summary.json (``pmpc-offboard fly`` calls it).

The orchestration only: open the link (and the tlog), start the built-in simulator when no
vehicle URI is given, fetch a mission if one is flown, wire the ``Flight`` and run it (with the
live console as one of its tasks), then write ``summary.json`` and the figures. The parts live
in their own modules: ``controller_setup`` (reference, nominal model, parallel MPC),
``flight`` (the objects and their task group), ``flight_summary`` (summary.json),
``flight_figures`` (tracking.png); the command line is ``pmpc_offboard.commands.fly``.

``vehicle_uri=None`` starts the built-in simulator (``sim_bridge.mavlink.vehicle``) on free
loopback ports and flies it; its scenario clock starts at ``track_start_s`` so the flight and the
in-process reproduction see the same events at the same trajectory times. With a signing key the
simulator's offboard link uses the same key, strict, like a vehicle provisioned with it.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import signal
from collections.abc import AsyncIterator, Awaitable, Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

from pmpc_offboard.algorithm.quadrotor import QuadrotorParams
from pmpc_offboard.link.px4 import Px4Client
from pmpc_offboard.link.signing import SigningConfig
from pmpc_offboard.link.transport import MavlinkLink, open_link
from pmpc_offboard.metrics import PhaseSchedule
from pmpc_offboard.mission.path import Home
from pmpc_offboard.service.console import run_console
from pmpc_offboard.service.controller_setup import build_pmpc_config
from pmpc_offboard.service.flight import Flight, FlightTask
from pmpc_offboard.service.flight_config import FlightConfig
from pmpc_offboard.service.flight_figures import tracking_figure
from pmpc_offboard.service.flight_outcome import Outcome
from pmpc_offboard.service.flight_summary import jsonable, schedule_for, summarize, track_arrays
from pmpc_offboard.service.mission_setup import (
    MISSION_TRAJECTORIES,
    MissionSetup,
    build_mission,
    fetch_vehicle_plan,
    load_plan,
)
from pmpc_offboard.service.recorder import TlogRecorder
from pmpc_offboard.sim_airframe import nominal_params_of

log = logging.getLogger(__name__)

#: [s] default vehicle time of the track start on the built-in simulator (take-off done by then).
SIM_TRACK_START_S = 8.0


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
    tasks: list[FlightTask] = field(default_factory=list)
    #: the simulator's scenario (``sim_bridge.core.scenario.Scenario``: events of a test or a
    #: campaign) instead of the named ``FlightConfig.scenario``.
    scenario: Any = None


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
    (out_dir / "config.json").write_text(json.dumps(jsonable(asdict(cfg)), indent=2))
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
                mission = build_mission(cfg, plan_, home, cfg.safety,
                                        build_pmpc_config(cfg, is_simulator=is_sim).mpc)
                cfg = replace(cfg, duration_s=mission.duration_s)
            flight = Flight(cfg, client, out_dir=out_dir, is_simulator=is_sim,
                            time_scale=time_scale, home_alt_amsl_m=home_alt,
                            model_params=params, mission=mission)
            if install_signal_handlers:
                for sig in (signal.SIGINT, signal.SIGTERM):
                    loop.add_signal_handler(sig, flight.supervisor.request_stop)
                    installed.append(sig)
            tasks: list[tuple[str, FlightTask]] = [("console", run_console)] if console else []
            tasks += [("hook", fn) for fn in (hooks.tasks if is_sim else [])]
            report = await flight.run(tasks)
    finally:
        for sig in installed:
            loop.remove_signal_handler(sig)
        link.close()
        tlog.close()
    schedule = metric_schedule if metric_schedule is not None else schedule_for(cfg, is_sim)
    summary = summarize(flight, report, schedule)
    summary["figures"] = []
    if flight.loop.track_log:
        fig = tracking_figure(out_dir, *track_arrays(flight), schedule, summary["events"])
        summary["figures"] = [fig] if fig else []
    (out_dir / "summary.json").write_text(json.dumps(jsonable(summary), indent=2))
    log.info("flight %s: %s", report.outcome, report.reason)
    return FlightSummary(report.outcome, report.reason, out_dir, summary)


__all__ = ["SIM_TRACK_START_S", "FlightSummary", "SimHooks", "fly"]
