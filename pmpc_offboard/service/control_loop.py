"""The control loop: ticks clocked by vehicle time, ParallelMPC.step, safety filter, setpoint out.

A tick runs when the assembled state's vehicle time (the older of position and attitude, so both
parts are fresh) crosses the next multiple of the control period. This works at any simulator
speed and in lockstep, where the simulator only advances when a setpoint arrives. A wall-clock
watchdog in the same task catches missing telemetry: after ``stale_hold_periods`` periods without
a fresh sample it sends a level hover setpoint each period (stale hold, with a warning); beyond
``stale_limit_s`` it stops commanding for good, so PX4's own offboard-loss failsafe acts
(COM_OF_LOSS_T) and the daemon does not fight it.

In lockstep (``lockstep=True``) each setpoint advances the simulator by one period and it answers
with the next sample, so exactly one sample may be unanswered at a time. A sample that arrived
before the previous setpoint went out was sent for an earlier setpoint: the simulator is one step
ahead (a free-running sample answered late as lockstep began, measured: 6 of 14 flights). It
is left unanswered (``lockstep_resyncs``), which brings the loop back to one step in flight;
answering it would keep the state one period old for the rest of the flight.

Every setpoint, MPC or hover, passes :func:`safety.filter_setpoint`, whose vertical limits are
relative to the hover thrust estimated in flight (``hover_thrust.HoverThrustEstimator``, the
nominal model's trim its prior). When the loop is switched off (vehicle left OFFBOARD, stop
requested) no further setpoint is sent — also not one whose step was already running.

Each tracking tick is checked by the ground watch (``ground_watch.GroundWatch``) before the step:
a sample in ground contact is passed to the step as such (the pool never learns it), and the
first contact or altitude-floor breach sets ``safety_event`` (the supervisor ends the flight).

The tick's parts, each in its own module: ``step_runner`` (the step's worker thread, budget and
keep-alive), ``plan_fallback`` (the input of a tick without a fresh step), ``input_delay`` (the
sample -> in-effect delay the step learns and compensates with), ``overrun`` (lost tick
boundaries, ``overrun_event``) and ``tick_records`` (the ``controller.csv`` row).
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import logging
import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pmpc_offboard.algorithm.layout import POS, YAW, Interface
from pmpc_offboard.service.events import EventLog
from pmpc_offboard.service.ground_watch import GroundWatch
from pmpc_offboard.service.hover_thrust import HoverThrustEstimator
from pmpc_offboard.service.input_delay import InputDelay
from pmpc_offboard.service.loop_types import LoopMode, LoopStats, SetpointSink, StepController
from pmpc_offboard.service.overrun import OverrunWindow
from pmpc_offboard.service.plan import FlightPlan
from pmpc_offboard.service.plan_fallback import PlanFallback
from pmpc_offboard.service.recorder import ControllerLog
from pmpc_offboard.service.safety import (
    SafetyFlag,
    SafetyLimits,
    filter_setpoint,
    hover_setpoint,
)
from pmpc_offboard.service.state_assembly import AssembledState, StateAssembler
from pmpc_offboard.service.step_result import status_name, step_field
from pmpc_offboard.service.step_runner import (
    StepLate,
    StepRunner,
    deferred_preparation,
    run_preparation,
)
from pmpc_offboard.service.tick_records import flag_names, tick_record

FloatArray = NDArray[np.float64]

log = logging.getLogger(__name__)


class ControlLoop:
    """Tick on vehicle time, call the controller, filter, send, record (see module docstring).

    Dependencies are injected: ``controller`` (ParallelMPC or a fake), ``assembler``, ``plan``,
    ``sink``, ``recorder``. ``hover_thrust_fn(state12) -> thrust_norm`` gives the hover estimate.
    ``time_scale`` is vehicle seconds per wall second (simulator speed) for the wall-clock
    watchdog thresholds; ``clock`` is a monotonic wall clock in s.
    """

    def __init__(
        self,
        *,
        controller: StepController,
        assembler: StateAssembler,
        plan: FlightPlan,
        sink: SetpointSink,
        limits: SafetyLimits,
        interface: Interface,
        period_s: float,
        hover_thrust_fn: Callable[[FloatArray], float],
        recorder: ControllerLog | None = None,
        status_fn: Callable[[], tuple[str, str, bool, bool]] = lambda: ("", "", False, False),
        step_in_thread: bool = True,
        stale_hold_periods: int = 3,
        stale_limit_s: float = 1.0,
        time_scale: float = 1.0,
        watchdog_stall_s: float = 0.5,
        overrun_fraction: float = 0.25,
        overrun_window: int = 50,
        step_budget_fraction: float | None = 0.8,
        transport_delay_s: float | None = 0.002,
        lockstep: bool = False,
        clock: Callable[[], float] = time.monotonic,
        ground_watch: GroundWatch | None = None,
        landed_state_fn: Callable[[], int] = lambda: 0,
        hover_estimator: HoverThrustEstimator | None = None,
    ) -> None:
        self.controller = controller
        self.assembler = assembler
        self.plan = plan
        self.sink = sink
        self.limits = limits
        self.interface = interface
        self.period_s = period_s
        self.hover_thrust_fn = hover_thrust_fn
        self.recorder = recorder
        self.status_fn = status_fn
        self.stale_hold_periods = stale_hold_periods
        self.stale_limit_s = stale_limit_s
        self.time_scale = time_scale
        self.watchdog_stall_s = watchdog_stall_s
        self.clock = clock
        #: the vehicle advances one period per setpoint (module docstring)
        self.lockstep = lockstep
        #: lost tick boundaries over the last ``overrun_window`` (``overrun_event``)
        self.overrun = OverrunWindow(overrun_fraction, overrun_window)
        #: [s] wall-clock budget of a step run in the worker thread: ``step_budget_fraction`` of
        #: the period (a late step is replaced within its tick, so the stream
        #: never has a gap longer than one period). None: wait for it (the simulator's
        #: lockstep, where vehicle time waits for the setpoint).
        self.step_budget_s = (None if step_budget_fraction is None
                              else step_budget_fraction * period_s / time_scale)
        self._last_sent_u: FloatArray | None = None
        #: sample -> in-effect delay of the setpoints sent (``transport_delay_s`` [s] vehicle
        #: time of the unmeasured legs; None: no delay compensation, the simulator's lockstep)
        self.delay = InputDelay(transport_delay_s, time_scale)
        self._last_send_wall = -math.inf
        #: [s] wall time the last track tick spent on its step (lost boundaries count as an
        #: overrun only when it exceeded a period)
        self._last_tick_busy_s = 0.0
        #: the input of a tick without a fresh step (the last step's plan)
        self._fallback = PlanFallback()
        #: set once when too many tick boundaries were lost while tracking (``overrun``).
        self.overrun_event = asyncio.Event()
        self.stats = LoopStats()
        self._mode = LoopMode.OFF
        #: why commanding stopped for good (``operator``, ``stale_limit``, ``done``...), or None.
        self.off_reason: str | None = None
        self._wake = asyncio.Event()
        self._last_k: int | None = None
        self._last_tick_wall = -math.inf
        self._last_normal_tick_wall = -math.inf
        self._stale = False
        self._steps = StepRunner(in_thread=step_in_thread, clock=clock)
        #: the last track tick's ControlStep (console, summary).
        self.last_step: Any = None
        self.last_error_m = math.nan
        #: set once when the stale limit is crossed (the supervisor waits on it).
        self.stale_limit_event = asyncio.Event()
        self.last_state: AssembledState | None = None
        #: (trajectory time s, position m NED, reference position m NED) of every tracking tick
        #: before :meth:`end_tracking` (the tracking figures of the summary).
        self.track_log: list[tuple[float, FloatArray, FloatArray]] = []
        self._tracking_ended = False
        #: checks every tracking tick for ground contact and altitude-floor breaches
        self.ground_watch = ground_watch
        #: PX4's MAV_LANDED_STATE now (0: unknown)
        self.landed_state_fn = landed_state_fn
        #: set once by the first ground contact or floor breach (the supervisor lands)
        self.safety_event = asyncio.Event()
        #: why ``safety_event`` was set ("" before)
        self.safety_reason = ""
        self.hover_estimator = hover_estimator
        #: (vehicle time s, state, thrust sent) of the last normal tick, for the estimator
        self._hover_prev: tuple[float, FloatArray, float] | None = None
        #: safety events: safety-filter spans, stale holds, the end of commanding (any part of
        #: the daemon may add its own kinds)
        self.events = EventLog()

    # -- mode -------------------------------------------------------------------------------

    @property
    def mode(self) -> LoopMode:
        """Return what the loop sends each tick."""
        return self._mode

    @property
    def latched_off(self) -> bool:
        """Return True once commanding stopped for good."""
        return self.off_reason is not None

    def set_mode(self, mode: LoopMode) -> None:
        """Switch what the loop sends (ignored once latched off)."""
        if self.latched_off:
            return
        if mode is not self._mode:
            log.info("control loop: %s -> %s", self._mode, mode)
        self._mode = mode
        self._wake.set()

    def end_tracking(self) -> None:
        """Close the tracking window: later ticks are not tracking figures.

        The supervisor calls it when it asks PX4 to land: from then on the vehicle follows
        PX4's landing, and until PX4's answer arrives the loop keeps streaming (module
        docstring), but the error to the reference is no longer the controller's.
        """
        self._tracking_ended = True

    def stop_commanding(self, reason: str) -> None:
        """Stop sending setpoints at once and for good (never switches back by itself)."""
        if self.off_reason is None:
            self.off_reason = reason
            log.warning("control loop: stop commanding (%s)", reason)
            t = self.last_state.t_s if self.last_state is not None else math.nan
            self.events.note(t, "stop_commanding", reason, self._traj_time(t))
        self._mode = LoopMode.OFF
        self._wake.set()

    def notify(self) -> None:
        """Tell the loop that a telemetry sample arrived (called by the receive path)."""
        self._wake.set()

    # -- run --------------------------------------------------------------------------------

    async def run(self) -> None:
        """Run ticks and the watchdog until cancelled."""
        try:
            while True:
                timeout = self.period_s / self.time_scale
                # asyncio.timeout, not wait_for: 3.11's wait_for can swallow a cancellation.
                with contextlib.suppress(TimeoutError):
                    async with asyncio.timeout(timeout):
                        await self._wake.wait()
                self._wake.clear()
                await self._service()
        finally:
            self.close()

    async def _service(self) -> None:
        now = self.clock()
        # Silence counts from the newest sample or the end of our own last tick, whichever is
        # later: in lockstep the vehicle only answers after our setpoint, so a slow step is not
        # stale telemetry. Stale-hold setpoints do not reset it, so the limit is reached.
        silence = now - max(self.assembler.last_rx_s, self._last_normal_tick_wall)
        if (
            self._mode is not LoopMode.OFF
            and math.isfinite(silence)
            and self._check_stale(now, silence)
        ):
            return
        st = self.assembler.assemble()
        if st is None or self._mode is LoopMode.OFF:
            return
        k = math.floor(st.t_s / self.period_s + 1e-6)
        if self._last_k is not None and k <= self._last_k:
            return
        if self.lockstep and st.rx_s < self._last_send_wall:
            # sent before our last setpoint reached the simulator: it is a step ahead
            self._last_k = k
            self.stats.lockstep_resyncs += 1
            log.info("lockstep: sample at t=%.3f s left unanswered (simulator a step ahead)",
                     st.t_s)
            return
        if self._last_k is not None and not self._stale:
            lost = max(0, k - self._last_k - 1)
            self.stats.skipped_boundaries += lost
            if self._mode is LoopMode.TRACK:
                # only boundaries that passed while the previous tick was still busy mean the
                # step cannot keep the rate; samples lost on the link (packet loss) do not
                busy = self._last_tick_busy_s > self.period_s / self.time_scale
                if self.overrun.note_boundaries(lost if busy else 0):
                    self.overrun_event.set()
        self._last_k = k
        if self._stale:
            log.warning("telemetry fresh again: resume (%d stale holds so far)",
                        self.stats.stale_hold_ticks)
            self._stale = False
            self.events.span("stale_hold", False, st.t_s)
        await self._tick(st, kind=str(self._mode))

    def _check_stale(self, now: float, silence_wall_s: float) -> bool:
        """Handle missing telemetry; return True if this wake-up was a stale-hold tick."""
        hold_after = self.stale_hold_periods * self.period_s / self.time_scale
        if silence_wall_s <= hold_after:
            return False
        if silence_wall_s * self.time_scale > self.stale_limit_s:
            log.error(
                "no fresh telemetry for %.2f s (limit %.2f s): stop commanding, PX4 failsafe acts",
                silence_wall_s * self.time_scale,
                self.stale_limit_s,
            )
            self.stop_commanding("stale_limit")
            self.stale_limit_event.set()
            return True
        if not self._stale:
            self._stale = True
            self.stats.stale_events += 1
            log.warning("telemetry stale for %.3f s: hold setpoint", silence_wall_s)
        if now - self._last_tick_wall >= 0.999 * self.period_s / self.time_scale:
            self._stale_hold(now)
        return True

    def _stale_hold(self, now: float) -> None:
        st = self.assembler.assemble()
        x = st.x if st is not None else np.full(12, math.nan)
        t = st.t_newest_s if st is not None else math.nan
        hover = self._hover_thrust(x)
        u = self._hover_u(x, hover)
        safe = filter_setpoint(u, self.interface, x, self.limits, hover)
        self._fallback.clear()  # the plan is for a state before the gap
        self._send(safe.u, t)
        self._last_tick_wall = now
        self.stats.stale_hold_ticks += 1
        self.events.span("stale_hold", True, t, "", self._traj_time(t))
        self._count_flags(safe.flags)
        self._record(t, st=st, x=x, kind="stale_hold", u_raw=u, u_sent=safe.u,
                     flags=int(safe.flags), res=None, step_s=0.0, latency_s=math.nan, miss=False)

    def _hover_thrust(self, x: FloatArray) -> float:
        try:
            prior = float(self.hover_thrust_fn(x))
        except Exception:  # a hover estimate must never stop a hold
            log.exception("hover thrust estimate failed; using mid-range thrust")
            return 0.5 * (self.limits.thrust_min_norm + self.limits.thrust_max_norm)
        if self.hover_estimator is None:
            return prior
        return self.hover_estimator.hover_thrust(prior)

    def _note_hover(self, t_s: float, x: FloatArray, thrust_sent: float) -> None:
        """Feed the hover-thrust estimator the period just flown (a gap restarts it)."""
        est = self.hover_estimator
        if est is None:
            return
        prev, self._hover_prev = self._hover_prev, (t_s, x.copy(), thrust_sent)
        if prev is None:
            return
        dt = t_s - prev[0]
        if not 0.5 * self.period_s <= dt <= 1.5 * self.period_s:
            est.reset()
            return
        est.update(prev[2], prev[1], x, dt)

    def _watch_ground(self, t_s: float, x: FloatArray) -> bool:
        """Return True if the tracking sample touches the ground; raise the safety event."""
        watch = self.ground_watch
        if watch is None:
            return False
        try:
            landed = int(self.landed_state_fn())
        except Exception:
            log.exception("landed state unavailable; ground watch on the state alone")
            landed = 0
        obs = watch.observe(t_s, x, landed)
        if obs.event is not None and not self.safety_event.is_set():
            floor = watch.config.altitude_floor_m
            self.safety_reason = (f"{obs.event} at t={t_s:.2f} s, {-float(x[POS][2]):.2f} m "
                                  "above the take-off ground"
                                  + ("" if floor is None else f" (floor {floor:.2f} m)"))
            log.error("safety event: %s", self.safety_reason)
            self.events.note(t_s, str(obs.event), self.safety_reason, self._traj_time(t_s))
            self.safety_event.set()
        return obs.contact

    async def _run_step(self, x: FloatArray, t_s: float, contact: bool = False) -> Any:
        """Run the step; raise ``StepLate`` if it misses its budget or one is still running."""
        # what the vehicle flew since the previous step: the safety filter's output, or the
        # plan's input that replaced a late step (the pool must learn from what was flown)
        applied = None if self._last_sent_u is None else self._last_sent_u.copy()
        kwargs: dict[str, Any] = {"input_delay_s": self.delay.expected_s,
                                  "applied_delay_s": self.delay.applied_s}
        if contact:
            kwargs["ground_contact"] = True
        call = functools.partial(self.controller.step, x, t_s, applied, **kwargs)
        return await self._steps.run(call, budget_s=self.step_budget_s,
                                     keepalive_at=self._keepalive_at, keepalive=self._keepalive)

    def _keepalive_at(self) -> float | None:
        """Return the wall time [s] the stream needs a setpoint again (None before any)."""
        if self._last_sent_u is None:
            return None
        return self._last_send_wall + self.period_s / self.time_scale

    def _keepalive(self) -> None:
        """Re-send the last setpoint unchanged (a step is still running a period after it).

        The vehicle already flies this setpoint, so nothing changes physically (and the pool's
        record of the applied input stays true); the stream just never goes silent for longer
        than one period. Nothing is sent once the loop is off.
        """
        if self._mode is LoopMode.OFF:
            return
        assert self._last_sent_u is not None
        self.stats.keepalives += 1
        self._send(self._last_sent_u.copy(), math.nan)

    def _hover_u(self, x: FloatArray, hover: float) -> FloatArray:
        """Return the level hover setpoint at the state's yaw."""
        return hover_setpoint(self.interface, float(x[YAW]), hover, self.limits)

    async def _tick(self, st: AssembledState, kind: str) -> None:
        x = st.x
        t = st.t_s
        hover = self._hover_thrust(x)
        res: Any = None
        step_s = 0.0
        if self._mode is LoopMode.TRACK:
            contact = self._watch_ground(t, x)
            t0 = self.clock()
            try:
                res = await self._run_step(x.copy(), t, contact)
                u_raw = np.asarray(res.u, dtype=float)
            except StepLate as late:
                # Solver over budget: fall back within this tick to the last
                # plan's input for now (the setpoint sent if none, hover before any); the late
                # result is dropped when it comes.
                self.stats.step_overruns += 1
                self.stats.fallbacks += 1
                # a tick flown on a held input counts as a lost boundary
                if self.overrun.mark_held_tick():
                    self.overrun_event.set()
                log.debug("tick at t=%.3f s: %s; the plan's input flown instead", t, late)
                u_raw = self._fallback.next_input(self._last_sent_u,
                                                  lambda: self._hover_u(x, hover))
                res = None
            except Exception as exc:
                if getattr(exc, "fatal", False):
                    raise  # no later step can succeed (the controller process died): land
                # A failing step is a bug or bad data: hover, count it, keep flying.
                log.exception("ParallelMPC.step failed at t=%.3f s: hover setpoint", t)
                self.stats.step_errors += 1
                self.stats.fallbacks += 1
                u_raw = self._hover_u(x, hover)
                res = None
            step_s = self.clock() - t0
            self._last_tick_busy_s = step_s
            self.stats.step_s.append(step_s)
            self.stats.track_ticks += 1
            if res is not None:
                status = status_name(step_field(res, "status", None))
                if status and status not in ("solved", "ok"):
                    self.stats.fallbacks += 1
                version = step_field(res, "model_version", None)
                if version is not None:
                    self.stats.model_versions.add(int(version))
                self.last_step = res
                self._fallback.remember(res)
        else:
            u_raw = self._hover_u(x, hover)
            self._fallback.clear()
        if self._mode is LoopMode.OFF:
            # switched off while the step ran: send nothing, but record the tick (its state is
            # S_k of the transition the step stored in the pool); u_sent NaN = not sent
            self.stats.not_sent_ticks += 1
            self._record(t, st=st, x=x, kind="not_sent", u_raw=u_raw,
                         u_sent=np.full(4, math.nan), flags=0, res=res, step_s=step_s,
                         latency_s=math.nan, miss=False)
            return
        safe = filter_setpoint(u_raw, self.interface, x, self.limits, hover)
        self._send(safe.u, t)
        self._note_hover(t, x, float(safe.u[0]))
        done = self.clock()
        if res is not None:
            self._prepare_next()
        delay_s = self.delay.note(done - st.rx_s)
        self._last_tick_wall = done
        self._last_normal_tick_wall = done
        latency = done - st.rx_s
        miss = latency > self.period_s / self.time_scale
        self.stats.ticks += 1
        self.stats.latencies_s.append(latency)
        if miss:
            self.stats.deadline_misses += 1
        if step_s > self.watchdog_stall_s:
            self.stats.stalls += 1
            log.warning("control tick stalled: step took %.3f s", step_s)
        self._count_flags(safe.flags)
        self.last_state = st
        ref = self.plan.ref_position(t)
        self.last_error_m = float(np.linalg.norm(x[POS] - ref))
        t_traj = self.plan.trajectory_time_s(t)
        if t_traj is not None and not self._tracking_ended:
            self.track_log.append((t_traj, x[POS].copy(), ref))
        self.events.span("safety_filter", bool(safe.flags), t, flag_names(safe.flags), t_traj)
        self._record(t, st=st, x=x, kind=kind, u_raw=u_raw, u_sent=safe.u, flags=int(safe.flags),
                     res=res, step_s=step_s, latency_s=latency, miss=miss, input_delay_s=delay_s)

    def _prepare_next(self) -> None:
        """Start the next tick's preparation now that the setpoint is out (``step_runner``)."""
        prepare = deferred_preparation(self.controller)
        if prepare is not None:
            self._steps.run_later(functools.partial(run_preparation, prepare))

    def _send(self, u: FloatArray, t_s: float) -> None:
        try:
            self.sink.send_setpoint(u, self.interface, t_s)
            self.stats.sent += 1
            self._last_sent_u = np.array(u, dtype=float)
            self._last_send_wall = self.clock()
        except Exception:
            log.exception("sending a setpoint failed")

    def _traj_time(self, t_s: float) -> float | None:
        return self.plan.trajectory_time_s(t_s) if math.isfinite(t_s) else None

    def _count_flags(self, flags: SafetyFlag) -> None:
        for f in SafetyFlag:
            if f.value and flags & f and f.name:
                self.stats.safety_limited[f.name] = self.stats.safety_limited.get(f.name, 0) + 1

    def _record(self, t: float, **fields: Any) -> None:
        """Write the tick at vehicle time ``t`` [s] to controller.csv (``tick_record``'s fields)."""
        if self.recorder is None:
            return
        t_traj = self.plan.trajectory_time_s(t) if math.isfinite(t) else None
        ref = self.plan.ref_position(t) if math.isfinite(t) else np.full(3, math.nan)
        self.recorder.write(tick_record(t=t, vehicle=self.status_fn(), t_traj=t_traj, ref=ref,
                                        **fields))

    def close(self) -> None:
        """Shut the step worker thread down (idempotent)."""
        self._steps.close()
