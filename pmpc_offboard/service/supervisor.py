"""The supervisor: the flight's state machine and the PX4 safety behaviour around the control loop.

connect -> wait for telemetry -> pre-stream setpoints (> 1 s) -> arm -> take off (AUTO.TAKEOFF)
-> OFFBOARD -> approach the reference start -> track for the configured duration -> land ->
disarm -> summary.

Safety:

- the vehicle leaves OFFBOARD while we command it (pilot or ground station took over, or PX4's
  failsafe): the heartbeat handler stops the control loop *synchronously* (so no further setpoint
  leaves, also not one already being computed) and the supervisor never switches back by itself;
  it waits for the vehicle to be disarmed by whoever took over, then reports;
- stale telemetry beyond the limit: the loop stops commanding; PX4's offboard-loss failsafe acts
  and is reported, not fought;
- ground contact or an altitude-floor breach while tracking (the control loop's ground watch):
  a safety stop. The learner has already been kept from the sample; the supervisor commands
  AUTO.LAND and waits for the landing and the disarm (outcome ``safety_stop``, exit status 4).
  If PX4's failsafe or a pilot has already taken the vehicle (it left OFFBOARD), that takeover
  is what is reported and nothing is commanded;
- a stop request (Ctrl-C / SIGTERM): land (AUTO.LAND), wait for the landing and the disarm,
  finish the logs; the outcome is ``interrupted`` and the exit status 0;
- arming anything but the built-in simulator needs ``confirm_real_vehicle``.

A vehicle found **armed** is refused unless ``resume_airborne`` is set; then the resume path
takes it back in the air without ARM or take-off (``resume_policy``: what it resumes from, why).
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Awaitable, Callable
from typing import Any

import numpy as np

from pmpc_offboard.algorithm.layout import POS, VEL, YAW
from pmpc_offboard.errors import VehicleError
from pmpc_offboard.mavlink_enums import MavLandedState
from pmpc_offboard.service.control_loop import ControlLoop
from pmpc_offboard.service.flight_config import FlightConfig
from pmpc_offboard.service.flight_outcome import Outcome, Phase, SupervisorReport
from pmpc_offboard.service.flight_waits import (
    FlightWaits,
    Overrun,
    SafetyStop,
    StopRequested,
    TakenOver,
)
from pmpc_offboard.service.loop_types import LoopMode
from pmpc_offboard.service.plan import FlightPlan
from pmpc_offboard.service.resume_policy import (
    RESUME_HOLD_S,
    RESUME_OFFBOARD_WAIT_S,
    refuse_resume,
    resume_refusal,
)
from pmpc_offboard.service.state_assembly import StateAssembler
from pmpc_offboard.service.vehicle_status import VehicleCommands, VehicleStatus

log = logging.getLogger(__name__)


class Supervisor:
    """Run one flight (see module docstring). Dependencies are injected.

    ``is_simulator``: the vehicle is the built-in simulator (no confirmation needed to arm).
    ``time_scale``: vehicle seconds per wall second, used to size wall-clock timeouts.
    """

    def __init__(
        self,
        *,
        config: FlightConfig,
        vehicle: VehicleCommands,
        status: VehicleStatus,
        assembler: StateAssembler,
        loop: ControlLoop,
        plan: FlightPlan,
        is_simulator: bool,
        time_scale: float = 1.0,
        poll_s: float = 0.005,
        on_prestream: Callable[[], Awaitable[None]] | None = None,
    ) -> None:
        self.config = config
        self.vehicle = vehicle
        self.status = status
        self.assembler = assembler
        self.loop = loop
        self.plan = plan
        self.is_simulator = is_simulator
        self.time_scale = time_scale
        #: awaited once the pre-stream runs (the runner re-phases the simulator's streams).
        self.on_prestream = on_prestream
        self.phase = Phase.CONNECT
        self.report = SupervisorReport()
        self._stop = asyncio.Event()
        self._taken_over = asyncio.Event()
        self._waits = FlightWaits(loop=loop, clock=assembler, stop=self._stop,
                                  taken_over=self._taken_over, time_scale=time_scale,
                                  poll_s=poll_s, phase_timeout_s=config.phase_timeout_s)
        self._commanding_offboard = False
        #: the takeover watch arms only once a heartbeat has shown OFFBOARD (no false alarm
        #: from a heartbeat sent before the switch).
        self._seen_offboard = False
        self._expect_mode_exit = False
        #: the resume path runs (set before its checks; see _graceful_land / _abort_safely)
        self._resuming = False
        status.add_listener(self._on_status)

    # -- external requests ------------------------------------------------------------------

    def request_stop(self) -> None:
        """Ask for a graceful end (land, disarm, flush): called by the SIGINT/SIGTERM handler."""
        if not self._stop.is_set():
            log.warning("stop requested in phase %s: landing", self.phase)
        self._stop.set()

    @property
    def stop_requested(self) -> bool:
        """Return True once a stop was requested."""
        return self._stop.is_set()

    # -- the safety hook (synchronous, called for every heartbeat) ---------------------------

    def _on_status(self, st: VehicleStatus) -> None:
        if not self._commanding_offboard or self._expect_mode_exit:
            return
        if st.mode == "OFFBOARD":
            self._seen_offboard = True
            return
        if self._seen_offboard:
            # Operator or PX4 failsafe took the vehicle: stop at once, never switch back.
            stale = self.loop.off_reason == "stale_limit"
            self.loop.stop_commanding("stale_limit" if stale else "mode_exit")
            self._commanding_offboard = False
            self.report.reason = f"vehicle left OFFBOARD for {st.mode}"
            self._taken_over.set()
            log.warning("vehicle left OFFBOARD (now %s): stopped commanding", st.mode)

    # -- helpers ----------------------------------------------------------------------------

    def _set_phase(self, phase: Phase) -> None:
        self.phase = phase
        self.report.phases.append((self.assembler.vehicle_time_s, str(phase)))
        log.info("phase %s", phase)

    async def _command(self, what: str, coro: Awaitable[Any]) -> None:
        try:
            await coro
        except VehicleError:
            raise
        except TimeoutError as exc:
            raise VehicleError(f"{what}: no answer from the vehicle") from exc

    def _state(self) -> np.ndarray:
        st = self.assembler.assemble()
        if st is None:
            raise VehicleError("no state assembled from telemetry")
        return st.x

    # -- the flight -------------------------------------------------------------------------

    async def run(self) -> SupervisorReport:
        """Fly the whole sequence and return the report (never raises for flight outcomes)."""
        try:
            await self._fly()
            self.report.outcome = Outcome.COMPLETED
            self._set_phase(Phase.DONE)
        except StopRequested:
            await self._graceful_land()
        except TakenOver:
            await self._after_takeover()
        except SafetyStop:
            await self._safety_stop()
        except Overrun:
            self.report.outcome = Outcome.ABORTED
            self.report.reason = "control loop overrun: the step cannot keep the control rate"
            log.error("%s: landing", self.report.reason)
            self._set_phase(Phase.ABORTED)
            await self._abort_safely()
        except VehicleError as exc:
            log.error("flight aborted: %s", exc)
            self.report.outcome = Outcome.ABORTED
            self.report.reason = str(exc)
            self._set_phase(Phase.ABORTED)
            await self._abort_safely()
        finally:
            if not self.loop.latched_off:
                self.loop.stop_commanding("done")
        return self.report

    async def _fly(self) -> None:
        cfg = self.config
        self._set_phase(Phase.WAIT_TELEMETRY)
        await self._waits.until(
            lambda: self.assembler.assemble() is not None and self.status.heartbeats > 0,
            cfg.connect_timeout_s,
            "position and attitude telemetry and a heartbeat",
        )
        if not self.is_simulator and not cfg.confirm_real_vehicle:
            raise VehicleError(
                "refusing to arm a vehicle that is not the built-in simulator: set "
                "confirm_real_vehicle (--confirm-real-vehicle) to fly it"
            )
        if self.status.armed and cfg.resume_airborne:
            await self._resume()
            return
        if self.status.armed:
            raise VehicleError("the vehicle is already armed: land and disarm it first")
        self._set_phase(Phase.PRESTREAM)
        x = self._state()
        self.plan.hold(x[POS], float(x[YAW]))
        self.loop.set_mode(LoopMode.HOVER)
        if self.on_prestream is not None:
            await self._waits.vehicle_sleep(0.2, "the first pre-stream setpoints")
            await self.on_prestream()
        await self._waits.vehicle_sleep(cfg.prestream_s, "the setpoint pre-stream")

        self._set_phase(Phase.ARM)
        await self._command("arm", self.vehicle.arm())
        await self._waits.until(lambda: self.status.armed, cfg.phase_timeout_s, "armed")

        self._set_phase(Phase.TAKEOFF)
        await self._command("takeoff", self.vehicle.takeoff())
        alt = cfg.takeoff_alt_m

        def climbed() -> bool:
            x = self._state()
            return self.status.in_air and -x[POS][2] >= 0.8 * alt and abs(x[VEL][2]) < 0.15

        await self._waits.until(climbed, cfg.phase_timeout_s, f"take-off to {alt:.2f} m")
        # Let the take-off settle (PX4 reaches its height, then loiters).
        await self._waits.vehicle_sleep(0.5, "take-off settling")

        await self._switch_offboard()

        if cfg.track_start_s is None:
            t0 = await self._approach()
        else:
            # Hold the take-off point until the scheduled start (the simulator's scenario clock
            # starts then too), like the in-process reproduction's initial hover.
            self._set_phase(Phase.HOLD)
            t0 = cfg.track_start_s
            wait_s = t0 - self.assembler.vehicle_time_s
            if wait_s < 0.0:
                log.warning("tracking starts %.2f s late (track_start_s %.2f s)", -wait_s, t0)
            else:
                await self._waits.vehicle_sleep(wait_s, "the scheduled track start")
        await self._track_and_land(t0)

    async def _switch_offboard(self) -> None:
        """Hold the current position in TRACK mode, switch to OFFBOARD, wait for it."""
        self._set_phase(Phase.OFFBOARD)
        x = self._state()
        self.plan.hold(x[POS], float(x[YAW]))
        self.loop.set_mode(LoopMode.TRACK)
        self._commanding_offboard = True
        await self._command("offboard", self.vehicle.set_mode_offboard())
        await self._waits.until(lambda: self.status.mode == "OFFBOARD", self.config.phase_timeout_s,
                          "OFFBOARD")

    async def _approach(self) -> float:
        """Fly straight to the reference start; return the vehicle time tracking starts [s]."""
        self._set_phase(Phase.APPROACH)
        x = self._state()
        t_now = self.assembler.vehicle_time_s
        dur = self.plan.approach(t_now, x[POS], float(x[YAW]), self.config.approach_speed_m_s)
        await self._waits.vehicle_sleep(dur + 1.0, "the approach")
        return self.assembler.vehicle_time_s

    async def _track_and_land(self, t0: float) -> None:
        """Track from vehicle time ``t0`` for ``duration_s``, then land (or hold)."""
        cfg = self.config
        self.plan.track(t0)
        self._set_phase(Phase.TRACK)
        self.report.track_start_s = self.assembler.vehicle_time_s
        t_end = t0 + cfg.duration_s
        wall = self._waits.wall_timeout_s(t_end - self.assembler.vehicle_time_s)
        await self._waits.until(lambda: self.assembler.vehicle_time_s >= t_end, wall, "the track")
        self.report.track_end_s = self.assembler.vehicle_time_s

        if not cfg.land_at_end:
            x = self._state()
            self.plan.hold(x[POS], float(x[YAW]))
            return
        await self._land()

    # -- the resume path (module docstring) ---------------------------------------------

    def _resume_refusal(self) -> str | None:
        """Return why the armed vehicle may not be resumed now, or None if it may."""
        return resume_refusal(self.status, self._state,
                              altitude_floor_m=self.config.safety.altitude_floor_m,
                              limits=self.plan.limits, margin_m=self.plan.margin_m)

    async def _resume(self) -> None:
        """Take back the vehicle found armed in the air (no ARM, no take-off), fly, land."""
        cfg = self.config
        self._resuming = True
        self._set_phase(Phase.RESUME)
        try:
            await self._waits.until(lambda: self.status.landed_state != MavLandedState.UNDEFINED,
                              cfg.phase_timeout_s, "the landed state (EXTENDED_SYS_STATE)")
        except VehicleError as exc:
            raise refuse_resume(str(exc)) from exc
        if self.status.mode == "OFFBOARD":
            # PX4 leaves OFFBOARD COM_OF_LOSS_T after the dead daemon's last setpoint; wait for
            # it (sending nothing) unless another controller keeps it there.
            log.warning("vehicle found in OFFBOARD: waiting up to %.1f s for PX4's "
                        "offboard-loss failsafe", RESUME_OFFBOARD_WAIT_S)
            t_end = self.assembler.vehicle_time_s + RESUME_OFFBOARD_WAIT_S
            wall = self._waits.wall_timeout_s(RESUME_OFFBOARD_WAIT_S)
            await self._waits.until(lambda: self.status.mode != "OFFBOARD"
                              or self.assembler.vehicle_time_s >= t_end, wall,
                              "the vehicle to leave OFFBOARD")
        why = self._resume_refusal()
        if why is not None:
            raise refuse_resume(why)
        x = self._state()
        log.warning("resuming the airborne vehicle in %s at %s m NED (no arm, no take-off)",
                    self.status.mode, np.round(x[POS], 2).tolist())

        self._set_phase(Phase.PRESTREAM)
        self.plan.hold(x[POS], float(x[YAW]))
        self.loop.set_mode(LoopMode.HOVER)
        # checked all along: a failsafe or an operator acting now stops the stream at once
        t_end = self.assembler.vehicle_time_s + cfg.prestream_s
        wall = self._waits.wall_timeout_s(cfg.prestream_s)
        await self._waits.until(lambda: self.assembler.vehicle_time_s >= t_end
                          or self._resume_refusal() is not None, wall, "the setpoint pre-stream")
        why = self._resume_refusal()
        if why is not None:
            self.loop.stop_commanding("resume_refused")
            raise refuse_resume(f"{why} (during the pre-stream)")

        await self._switch_offboard()
        self.report.resumed = True
        self._set_phase(Phase.HOLD)
        await self._waits.vehicle_sleep(RESUME_HOLD_S, "the hold after resuming")
        t0 = await self._approach()
        await self._track_and_land(t0)

    async def _land(self) -> None:
        cfg = self.config
        self._set_phase(Phase.LAND)
        self._expect_mode_exit = True
        self.loop.end_tracking()
        await self._command("land", self.vehicle.land())
        self.loop.stop_commanding("landing")
        self._commanding_offboard = False
        await self._waits.until(
            lambda: self.status.landed_state == MavLandedState.ON_GROUND or not self.status.armed,
            cfg.phase_timeout_s * 2,
            "the landing",
            interruptible=False,
        )
        self._set_phase(Phase.DISARM)
        try:
            # PX4 disarms by itself after landing (COM_DISARM_LAND); ask if it has not.
            await self._waits.until(lambda: not self.status.armed, 3.0 / self.time_scale + 1.0,
                              "auto-disarm", interruptible=False)
        except VehicleError:
            await self._command("disarm", self.vehicle.disarm())
            await self._waits.until(lambda: not self.status.armed, cfg.phase_timeout_s, "disarmed",
                              interruptible=False)

    async def _graceful_land(self) -> None:
        self.report.outcome = Outcome.INTERRUPTED
        self.report.reason = self.report.reason or f"stop requested in phase {self.phase}"
        if self._resuming and not self._seen_offboard:
            # Not taken back yet: PX4 keeps holding it; the daemon has nothing to land.
            self.loop.stop_commanding("stop")
            self._commanding_offboard = False
            self.report.reason += f" before the vehicle was taken back: left in {self.status.mode}"
            log.warning("%s", self.report.reason)
            self._set_phase(Phase.DONE)
            return
        try:
            if self.status.armed and self.status.in_air:
                await self._land()
            elif self.status.armed:
                self.loop.stop_commanding("stop")
                await self._command("disarm", self.vehicle.disarm())
            else:
                self.loop.stop_commanding("stop")
            self._set_phase(Phase.DONE)
        except VehicleError as exc:
            log.error("landing after the stop request failed: %s", exc)
            self.report.outcome = Outcome.ABORTED
            self.report.reason += f"; landing failed: {exc}"

    async def _after_takeover(self) -> None:
        stale = self.loop.off_reason == "stale_limit"
        self.report.outcome = Outcome.FAILSAFE if stale else Outcome.TAKEN_OVER
        self.report.stale_limit_hit = stale
        self._set_phase(Phase.FAILSAFE if stale else Phase.TAKEN_OVER)
        # Whoever has the vehicle now lands it; we only watch (no command, no setpoint).
        try:
            await self._waits.until(lambda: not self.status.armed or self._stop.is_set(),
                              self.config.phase_timeout_s * 4,
                              "the vehicle to be disarmed by whoever took over",
                              interruptible=False)
        except VehicleError as exc:
            log.warning("%s; leaving the vehicle to its operator", exc)

    async def _safety_stop(self) -> None:
        """Land after a safety event, unless PX4 or a pilot already has the vehicle."""
        if self._taken_over.is_set() or self.loop.off_reason == "stale_limit":
            await self._after_takeover()  # their failsafe acts: report it, command nothing
            return
        self.report.outcome = Outcome.SAFETY_STOP
        self.report.reason = f"safety stop: {self.loop.safety_reason}"
        log.error("%s: landing", self.report.reason)
        self._set_phase(Phase.SAFETY_STOP)
        if self._commanding_offboard and self.status.armed:
            # on the ground too: PX4's land mode disarms a landed vehicle (COM_DISARM_LAND)
            try:
                await self._land()
            except VehicleError as exc:
                log.error("landing after the safety stop failed: %s", exc)
        self.loop.stop_commanding("safety_stop")

    async def _abort_safely(self) -> None:
        """After an error: if we were commanding it in the air, hand it to PX4's land mode.

        A resumed vehicle that never showed OFFBOARD is left in its Hold (we never flew it).
        """
        never_taken = self._resuming and not self._seen_offboard
        if never_taken and self._commanding_offboard:
            log.error("OFFBOARD not reached on resume: the vehicle stays in %s", self.status.mode)
            self._commanding_offboard = False
        if self._commanding_offboard and self.status.armed and self.status.in_air:
            try:
                await self._land()
            except VehicleError as exc:
                log.error("landing after the abort failed: %s", exc)
        self.loop.stop_commanding("aborted")
