"""One flight's objects wired together, and the task group that runs them until the end.

One ``asyncio.TaskGroup`` owns every task of a flight: the MAVLink client (receiver + companion
heartbeat), telemetry dispatch into the state assembly, the control loop (ticks clocked by vehicle
time, with its wall-clock watchdog), the learner monitor, the supervisor's state machine and the
extra tasks it is given (the live console, test hooks). ``ParallelMPC`` trains in its own worker
thread (``mode='worker'``) and its step runs in a dedicated single thread, so neither blocks the
event loop. When the supervisor is done (or a task fails) the group is cancelled and the logs and
the checkpoint are flushed.
"""

from __future__ import annotations

import asyncio
import functools
import logging
import time
from collections.abc import Awaitable, Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from pmpc_offboard.algorithm.parallel_mpc import ParallelMPC
from pmpc_offboard.algorithm.quadrotor import QuadrotorParams
from pmpc_offboard.algorithm.references import Reference
from pmpc_offboard.checkpoint import FLIGHT_CHECKPOINT, save_flight_checkpoint
from pmpc_offboard.errors import LinkError, PmpcError, VehicleError
from pmpc_offboard.link.px4 import Px4Client
from pmpc_offboard.service.control_loop import ControlLoop
from pmpc_offboard.service.controller_process import ControllerProcess
from pmpc_offboard.service.controller_setup import (
    build_controller,
    build_nominal,
    build_reference,
    check_reference_above_floor,
)
from pmpc_offboard.service.flight_config import FlightConfig
from pmpc_offboard.service.flight_outcome import SupervisorReport
from pmpc_offboard.service.ground_watch import GroundWatch, GroundWatchConfig
from pmpc_offboard.service.hover_thrust import HoverThrustEstimator
from pmpc_offboard.service.mission_setup import MissionSetup
from pmpc_offboard.service.plan import FlightPlan
from pmpc_offboard.service.recorder import ControllerLog
from pmpc_offboard.service.state_assembly import StateAssembler
from pmpc_offboard.service.step_margin import (
    NOT_CHECKED_LOCKSTEP,
    StepTimes,
    check_step_margin,
    probe_step_times,
)
from pmpc_offboard.service.supervisor import Supervisor
from pmpc_offboard.service.vehicle_adapter import Px4Vehicle
from pmpc_offboard.service.vehicle_status import VehicleStatus

log = logging.getLogger(__name__)

#: Fraction of the control period a step may take before the previous setpoint is resent in its
#: place (no gap in the setpoint stream longer than one period).
STEP_BUDGET_FRACTION = 0.8

#: A coroutine function run in the flight's task group: ``f(flight)``.
FlightTask = Callable[["Flight"], Awaitable[None]]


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
        step_probe: Callable[[], StepTimes] | None = None,
    ) -> None:
        self.cfg = cfg
        self.client = client
        self.out_dir = out_dir
        self.is_simulator = is_simulator
        self.assembler = StateAssembler()
        self.status = VehicleStatus()
        self.limits = mission.limits if mission is not None else cfg.safety
        self.reference: Reference = (mission.reference if mission is not None
                                     else build_reference(cfg))
        if mission is None:
            check_reference_above_floor(cfg, self.reference)
        #: the mission flown (summary.json's ``mission``), None for a named trajectory
        self.mission_info = mission.info if mission is not None else None
        self.plan = FlightPlan(self.reference, self.limits)
        lockstep = is_simulator and cfg.sim_time_mode == "lockstep"
        #: the start-up step timing (``step_margin``); None in lockstep
        self._step_probe: Callable[[], StepTimes] | None = None
        if not lockstep:
            self._step_probe = step_probe or functools.partial(
                probe_step_times, cfg, self.reference, model_params, is_simulator=is_simulator)
        #: summary.json's ``step_margin``: set as the flight starts (``run``)
        self.step_margin: dict[str, Any] = dict(NOT_CHECKED_LOCKSTEP)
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
                altitude_floor_m=cfg.safety.altitude_floor_m,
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

    async def run(self, extra: Sequence[tuple[str, FlightTask]] = ()) -> SupervisorReport:
        """Run every task in one TaskGroup until the supervisor finishes; return its report.

        ``extra``: (name, task) pairs run in the same group (the live console, test hooks); a
        failing one lands the vehicle like any other task.
        """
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
                for name, fn in extra:
                    tasks.append(tg.create_task(self._guard(name, fn(self))))
                try:
                    await self.client.wait_heartbeat(self.cfg.connect_timeout_s)
                except VehicleError as exc:
                    hint = _signing_hint(self.client.link.stats.drops)
                    raise LinkError(f"no vehicle answered: {exc}{hint}") from exc
                if self._step_probe is not None:
                    # before the supervisor arms anything; in a thread: the loop keeps serving
                    self.step_margin = await asyncio.to_thread(
                        check_step_margin, self._step_probe, self.cfg.rate_hz)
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


def _signing_hint(drops: dict[str, int]) -> str:
    """Return why a signed link heard no vehicle, from its drop counts ('' if not signing)."""
    if drops.get("bad_signature", 0):
        return "; the vehicle's frames are signed with another key"
    if drops.get("unsigned", 0):
        return ("; the vehicle's frames are unsigned: provision the key on it (SETUP_SIGNING "
                "over a trusted link) or fly without a signing key")
    return ""
