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

A vehicle found **armed** is refused ("already armed: land and disarm it first", outcome
``aborted``, exit 1) unless ``resume_airborne`` (``fly --resume-airborne``) is set. Then the
**resume path** (a daemon restarted mid-flight) takes back a vehicle that is
armed, in the air (MAV_LANDED_STATE 2) and in PX4's Hold:

connect -> wait for telemetry and the landed state -> resume checks -> pre-stream level hover
setpoints (> 1 s; PX4 ignores them outside OFFBOARD) -> checks again -> OFFBOARD holding the
position the vehicle is at *now* (no jump) -> hold ``RESUME_HOLD_S`` -> approach the reference
start -> track for the configured duration -> land -> disarm -> summary (``resumed``).
No ARM and no take-off command is ever sent on this path; ``track_start_s`` is ignored (the
vehicle's clock has moved on: tracking starts after the approach).

What it resumes from, and why (a PX4 user's expectations):

- ``AUTO_LOITER`` (Hold): resumed. It is where PX4's offboard-loss failsafe leaves a vehicle
  whose controller died (``COM_OBL_RC_ACT`` 5) and where an operator parks one; no human is
  flying it and PX4 holds a valid position.
- ``OFFBOARD``: another controller may still be streaming, or PX4 has not yet noticed that
  ours died. The daemon sends nothing and waits up to ``RESUME_OFFBOARD_WAIT_S`` of vehicle time
  for PX4's offboard-loss failsafe to leave OFFBOARD, then decides on the mode it went to; still
  OFFBOARD: refused (two controllers must not fight).
- ``AUTO_LAND``, ``AUTO_RTL``, ``AUTO_PRECLAND`` (a failsafe or an operator ends the flight),
  MAV_LANDED_STATE 3/4 (taking off, landing), or sinking faster than ``RESUME_MAX_SINK_M_S``:
  refused: PX4's decision to end the flight is never fought.
- ``POSCTL``, ``ALTCTL``, ``MANUAL``, ``STABILIZED``, ``ACRO``, ``RATTITUDE``: a pilot has the
  sticks (PX4's RC failsafe modes with RC present; ALTCTL is also PX4's fallback without a valid
  position estimate): refused; switch to Hold to let the daemon resume.
- ``AUTO_MISSION``, ``AUTO_TAKEOFF`` and anything else: refused (the vehicle is busy).
- armed on the ground, outside the geofence, no landed state within ``phase_timeout_s``:
  refused.

A refusal sends no command at all: outcome ``aborted``, reason ``resume refused: ...``, exit
status 1, logged at ERROR. Once the vehicle has shown OFFBOARD, the flight is like any other
(takeover watch, stale failsafe, stop request = land). Before that, the daemon has not flown the
vehicle and leaves it where PX4 holds it: a denied OFFBOARD is an ``aborted`` flight without a
landing, a stop request an ``interrupted`` one without a landing.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any, Protocol

import numpy as np

from pmpc_offboard.algorithm.layout import POS, VEL, YAW
from pmpc_offboard.errors import VehicleError
from pmpc_offboard.service.control_loop import ControlLoop
from pmpc_offboard.service.flight_config import FlightConfig
from pmpc_offboard.service.loop_types import LoopMode
from pmpc_offboard.service.plan import FlightPlan
from pmpc_offboard.service.safety import clamp_to_geofence
from pmpc_offboard.service.state_assembly import StateAssembler

log = logging.getLogger(__name__)

#: MAV_LANDED_STATE values.
LANDED_UNDEFINED = 0
LANDED_ON_GROUND = 1
LANDED_IN_AIR = 2
LANDED_TAKEOFF = 3
LANDED_LANDING = 4

#: PX4 modes (``px4_modes.px4_mode_name``) the resume path takes a vehicle back from.
RESUMABLE_MODES = ("AUTO_LOITER",)
#: modes in which PX4 ends the flight (failsafe or operator): never resumed.
LANDING_MODES = ("AUTO_LAND", "AUTO_RTL", "AUTO_PRECLAND")
#: modes in which a pilot flies the vehicle with RC sticks: never resumed.
PILOT_MODES = ("POSCTL", "ALTCTL", "MANUAL", "STABILIZED", "ACRO", "RATTITUDE")
#: [s] vehicle time the resume path waits for PX4 to leave OFFBOARD (COM_OF_LOSS_T 1 s + margin).
RESUME_OFFBOARD_WAIT_S = 3.0
#: [m/s] a vehicle sinking faster than this (NED down velocity) is not resumed.
RESUME_MAX_SINK_M_S = 0.3
#: [s] vehicle time the resumed vehicle holds its position in OFFBOARD before the approach.
RESUME_HOLD_S = 1.0
#: reason prefix of every refusal of the resume path.
RESUME_REFUSED = "resume refused"


class Phase(StrEnum):
    """Supervisor phases (the console and the log show them)."""

    CONNECT = "connect"
    WAIT_TELEMETRY = "wait_telemetry"
    #: resume path: the vehicle was found armed in the air and is being taken back.
    RESUME = "resume"
    PRESTREAM = "prestream"
    ARM = "arm"
    TAKEOFF = "takeoff"
    OFFBOARD = "offboard"
    APPROACH = "approach"
    HOLD = "hold"
    TRACK = "track"
    LAND = "land"
    DISARM = "disarm"
    DONE = "done"
    TAKEN_OVER = "taken_over"
    FAILSAFE = "failsafe"
    ABORTED = "aborted"
    SAFETY_STOP = "safety_stop"


class Outcome(StrEnum):
    """How the flight ended (summary.json ``outcome``)."""

    COMPLETED = "completed"
    INTERRUPTED = "interrupted"
    TAKEN_OVER = "taken_over"
    FAILSAFE = "failsafe"
    ABORTED = "aborted"
    #: the daemon stopped the flight for safety (ground contact, altitude-floor breach)
    SAFETY_STOP = "safety_stop"


class VehicleCommands(Protocol):
    """PX4 commands the supervisor uses (``link.px4.Px4Client`` satisfies it)."""

    async def arm(self) -> Any:
        """Arm; raise VehicleError if refused."""
        ...

    async def disarm(self, force: bool = False) -> Any:
        """Disarm; raise VehicleError if refused."""
        ...

    async def takeoff(self, alt_m: float = math.nan) -> Any:
        """Take off (AUTO.TAKEOFF); raise VehicleError if refused."""
        ...

    async def set_mode_offboard(self) -> Any:
        """Switch to OFFBOARD; raise VehicleError if refused."""
        ...

    async def land(self) -> Any:
        """Land (AUTO.LAND); raise VehicleError if refused."""
        ...


@dataclass
class VehicleStatus:
    """Mode, armed state and landed state from HEARTBEAT / EXTENDED_SYS_STATE."""

    mode: str = "UNKNOWN"
    armed: bool = False
    landed_state: int = 0
    heartbeats: int = 0
    #: mode history [(vehicle time s, mode)] for the summary.
    mode_changes: list[tuple[float, str]] = field(default_factory=list)
    _listeners: list[Callable[[VehicleStatus], None]] = field(default_factory=list)

    def add_listener(self, fn: Callable[[VehicleStatus], None]) -> None:
        """Call ``fn(status)`` synchronously on every heartbeat or landed-state update."""
        self._listeners.append(fn)

    def on_heartbeat(self, mode: str, armed: bool, t_vehicle_s: float = math.nan) -> None:
        """Update from a HEARTBEAT (mode name as ``px4_modes.px4_mode_name`` gives it)."""
        if mode != self.mode:
            self.mode_changes.append((t_vehicle_s, mode))
            log.info("vehicle mode %s -> %s", self.mode, mode)
        self.mode, self.armed = mode, armed
        self.heartbeats += 1
        for fn in list(self._listeners):
            fn(self)

    def on_landed_state(self, landed_state: int) -> None:
        """Update from EXTENDED_SYS_STATE (MAV_LANDED_STATE)."""
        self.landed_state = int(landed_state)
        for fn in list(self._listeners):
            fn(self)

    @property
    def in_air(self) -> bool:
        """Return True in air, taking off or landing (MAV_LANDED_STATE 2, 3, 4)."""
        return self.landed_state in (2, 3, 4)


class StopRequested(Exception):
    """Internal: a stop (Ctrl-C / SIGTERM) was requested while waiting."""


class TakenOver(Exception):
    """Internal: the vehicle left OFFBOARD (operator or failsafe) while we were commanding."""


class Overrun(Exception):
    """Internal: the control loop cannot keep its rate (tick boundaries lost)."""


class SafetyStop(Exception):
    """Internal: the ground watch raised a safety event (ground contact, floor breach)."""


@dataclass
class SupervisorReport:
    """What happened, for the summary."""

    outcome: Outcome = Outcome.ABORTED
    reason: str = ""
    phases: list[tuple[float, str]] = field(default_factory=list)
    #: [s] vehicle time when tracking started / ended.
    track_start_s: float | None = None
    track_end_s: float | None = None
    stale_limit_hit: bool = False
    #: the flight took back a vehicle found armed in the air (resume path; no ARM, no take-off):
    #: set once the vehicle has shown OFFBOARD
    resumed: bool = False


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
        self.poll_s = poll_s
        #: awaited once the pre-stream runs (the runner re-phases the simulator's streams).
        self.on_prestream = on_prestream
        self.phase = Phase.CONNECT
        self.report = SupervisorReport()
        self._stop = asyncio.Event()
        self._taken_over = asyncio.Event()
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

    async def _until(
        self, pred: Callable[[], bool], timeout_s: float, what: str, *, interruptible: bool = True
    ) -> None:
        """Wait until ``pred()``; raise StopRequested / TakenOver / VehicleError (timeout)."""
        deadline = time.monotonic() + timeout_s
        while not pred():
            if interruptible and self._stop.is_set():
                raise StopRequested
            if interruptible and (
                self._taken_over.is_set() or self.loop.off_reason == "stale_limit"
            ):
                raise TakenOver
            if interruptible and self.loop.safety_event.is_set():
                raise SafetyStop
            if interruptible and self.loop.overrun_event.is_set():
                raise Overrun
            if time.monotonic() > deadline:
                raise VehicleError(f"timed out after {timeout_s:.1f} s waiting for {what}")
            await asyncio.sleep(self.poll_s)

    async def _vehicle_sleep(self, duration_s: float, what: str) -> None:
        """Wait ``duration_s`` of vehicle time (the telemetry clock)."""
        t_end = self.assembler.vehicle_time_s + duration_s
        wall = duration_s / self.time_scale * 3.0 + self.config.phase_timeout_s
        await self._until(lambda: self.assembler.vehicle_time_s >= t_end, wall, what)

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
        await self._until(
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
            await self._vehicle_sleep(0.2, "the first pre-stream setpoints")
            await self.on_prestream()
        await self._vehicle_sleep(cfg.prestream_s, "the setpoint pre-stream")

        self._set_phase(Phase.ARM)
        await self._command("arm", self.vehicle.arm())
        await self._until(lambda: self.status.armed, cfg.phase_timeout_s, "armed")

        self._set_phase(Phase.TAKEOFF)
        await self._command("takeoff", self.vehicle.takeoff())
        alt = cfg.takeoff_alt_m

        def climbed() -> bool:
            x = self._state()
            return self.status.in_air and -x[POS][2] >= 0.8 * alt and abs(x[VEL][2]) < 0.15

        await self._until(climbed, cfg.phase_timeout_s, f"take-off to {alt:.2f} m")
        # Let the take-off settle (PX4 reaches its height, then loiters).
        await self._vehicle_sleep(0.5, "take-off settling")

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
                await self._vehicle_sleep(wait_s, "the scheduled track start")
        await self._track_and_land(t0)

    async def _switch_offboard(self) -> None:
        """Hold the current position in TRACK mode, switch to OFFBOARD, wait for it."""
        self._set_phase(Phase.OFFBOARD)
        x = self._state()
        self.plan.hold(x[POS], float(x[YAW]))
        self.loop.set_mode(LoopMode.TRACK)
        self._commanding_offboard = True
        await self._command("offboard", self.vehicle.set_mode_offboard())
        await self._until(lambda: self.status.mode == "OFFBOARD", self.config.phase_timeout_s,
                          "OFFBOARD")

    async def _approach(self) -> float:
        """Fly straight to the reference start; return the vehicle time tracking starts [s]."""
        self._set_phase(Phase.APPROACH)
        x = self._state()
        t_now = self.assembler.vehicle_time_s
        dur = self.plan.approach(t_now, x[POS], float(x[YAW]), self.config.approach_speed_m_s)
        await self._vehicle_sleep(dur + 1.0, "the approach")
        return self.assembler.vehicle_time_s

    async def _track_and_land(self, t0: float) -> None:
        """Track from vehicle time ``t0`` for ``duration_s``, then land (or hold)."""
        cfg = self.config
        self.plan.track(t0)
        self._set_phase(Phase.TRACK)
        self.report.track_start_s = self.assembler.vehicle_time_s
        t_end = t0 + cfg.duration_s
        wall = (t_end - self.assembler.vehicle_time_s) / self.time_scale * 3 + cfg.phase_timeout_s
        await self._until(lambda: self.assembler.vehicle_time_s >= t_end, wall, "the track")
        self.report.track_end_s = self.assembler.vehicle_time_s

        if not cfg.land_at_end:
            x = self._state()
            self.plan.hold(x[POS], float(x[YAW]))
            return
        await self._land()

    # -- the resume path (module docstring) ---------------------------------------------

    def _resume_refusal(self) -> str | None:
        """Return why the armed vehicle may not be resumed now, or None if it may."""
        st = self.status
        mode = st.mode
        if not st.armed:
            return "the vehicle disarmed"
        if st.landed_state == LANDED_ON_GROUND:
            return "the vehicle is armed on the ground: disarm it first"
        if st.landed_state in (LANDED_TAKEOFF, LANDED_LANDING):
            what = "taking off" if st.landed_state == LANDED_TAKEOFF else "landing"
            return f"the vehicle is {what} (MAV_LANDED_STATE {st.landed_state}) in {mode}"
        if st.landed_state != LANDED_IN_AIR:
            return f"landed state {st.landed_state} unknown"
        if mode in LANDING_MODES:
            return (f"PX4 is in {mode} (a failsafe or an operator ends the flight): "
                    "not fought")
        if mode in PILOT_MODES:
            return (f"{mode} is a pilot's mode (RC sticks): switch to Hold (AUTO_LOITER) "
                    "to let the daemon resume")
        if mode == "OFFBOARD":
            return "another controller is still streaming setpoints in OFFBOARD"
        if mode not in RESUMABLE_MODES:
            return f"{mode} is not a hold the daemon resumes from (only {RESUMABLE_MODES})"
        x = self._state()
        sink = float(x[VEL][2])
        if sink > RESUME_MAX_SINK_M_S:
            return f"the vehicle is descending at {sink:.2f} m/s"
        pos = np.asarray(x[POS], dtype=float)
        floor = self.config.safety.altitude_floor_m
        if floor is not None and -float(pos[2]) < floor:
            return (f"the vehicle is {-float(pos[2]):.2f} m above the take-off ground, below "
                    f"the altitude floor ({floor:.2f} m)")
        inside = clamp_to_geofence(pos, self.plan.limits, self.plan.margin_m)
        if float(np.linalg.norm(inside - pos)) > 1e-6:
            return (f"the vehicle at {np.round(pos, 2).tolist()} m NED is outside the geofence "
                    "(minus its margin): holding it there would be a jump")
        return None

    def _refuse_resume(self, why: str) -> VehicleError:
        return VehicleError(f"{RESUME_REFUSED}: {why}")

    async def _resume(self) -> None:
        """Take back the vehicle found armed in the air (no ARM, no take-off), fly, land."""
        cfg = self.config
        self._resuming = True
        self._set_phase(Phase.RESUME)
        try:
            await self._until(lambda: self.status.landed_state != LANDED_UNDEFINED,
                              cfg.phase_timeout_s, "the landed state (EXTENDED_SYS_STATE)")
        except VehicleError as exc:
            raise self._refuse_resume(str(exc)) from exc
        if self.status.mode == "OFFBOARD":
            # PX4 leaves OFFBOARD COM_OF_LOSS_T after the dead daemon's last setpoint; wait for
            # it (sending nothing) unless another controller keeps it there.
            log.warning("vehicle found in OFFBOARD: waiting up to %.1f s for PX4's "
                        "offboard-loss failsafe", RESUME_OFFBOARD_WAIT_S)
            t_end = self.assembler.vehicle_time_s + RESUME_OFFBOARD_WAIT_S
            wall = RESUME_OFFBOARD_WAIT_S / self.time_scale * 3.0 + cfg.phase_timeout_s
            await self._until(lambda: self.status.mode != "OFFBOARD"
                              or self.assembler.vehicle_time_s >= t_end, wall,
                              "the vehicle to leave OFFBOARD")
        why = self._resume_refusal()
        if why is not None:
            raise self._refuse_resume(why)
        x = self._state()
        log.warning("resuming the airborne vehicle in %s at %s m NED (no arm, no take-off)",
                    self.status.mode, np.round(x[POS], 2).tolist())

        self._set_phase(Phase.PRESTREAM)
        self.plan.hold(x[POS], float(x[YAW]))
        self.loop.set_mode(LoopMode.HOVER)
        # checked all along: a failsafe or an operator acting now stops the stream at once
        t_end = self.assembler.vehicle_time_s + cfg.prestream_s
        wall = cfg.prestream_s / self.time_scale * 3.0 + cfg.phase_timeout_s
        await self._until(lambda: self.assembler.vehicle_time_s >= t_end
                          or self._resume_refusal() is not None, wall, "the setpoint pre-stream")
        why = self._resume_refusal()
        if why is not None:
            self.loop.stop_commanding("resume_refused")
            raise self._refuse_resume(f"{why} (during the pre-stream)")

        await self._switch_offboard()
        self.report.resumed = True
        self._set_phase(Phase.HOLD)
        await self._vehicle_sleep(RESUME_HOLD_S, "the hold after resuming")
        t0 = await self._approach()
        await self._track_and_land(t0)

    async def _land(self) -> None:
        cfg = self.config
        self._set_phase(Phase.LAND)
        self._expect_mode_exit = True
        await self._command("land", self.vehicle.land())
        self.loop.stop_commanding("landing")
        self._commanding_offboard = False
        await self._until(
            lambda: self.status.landed_state == LANDED_ON_GROUND or not self.status.armed,
            cfg.phase_timeout_s * 2,
            "the landing",
            interruptible=False,
        )
        self._set_phase(Phase.DISARM)
        try:
            # PX4 disarms by itself after landing (COM_DISARM_LAND); ask if it has not.
            await self._until(lambda: not self.status.armed, 3.0 / self.time_scale + 1.0,
                              "auto-disarm", interruptible=False)
        except VehicleError:
            await self._command("disarm", self.vehicle.disarm())
            await self._until(lambda: not self.status.armed, cfg.phase_timeout_s, "disarmed",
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
            await self._until(lambda: not self.status.armed or self._stop.is_set(),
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


def stale_watch_task(sup: Supervisor) -> Callable[[], Awaitable[None]]:
    """Return a coroutine function that marks the stale-limit failsafe in the report."""

    async def watch() -> None:
        await sup.loop.stale_limit_event.wait()
        sup.report.stale_limit_hit = True
        log.error("telemetry lost beyond the limit: PX4 failsafe expected, not fought")

    return watch
