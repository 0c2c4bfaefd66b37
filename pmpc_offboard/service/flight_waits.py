"""How the supervisor waits: for a condition or vehicle time, cut short by the flight's events.

Every wait of a flight phase ends early, with an exception the supervisor turns into the
flight's ending, when a stop is requested (:class:`StopRequested`), the vehicle left OFFBOARD or
the stale-telemetry limit was crossed (:class:`TakenOver`), the ground watch raised a safety
event (:class:`SafetyStop`) or the control loop cannot keep its rate (:class:`Overrun`); a wait
that runs past its wall-clock timeout raises VehicleError. Waits of the landing and of a
takeover (``interruptible=False``) only time out.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable
from typing import Protocol

from pmpc_offboard.errors import VehicleError


class StopRequested(Exception):
    """Internal: a stop (Ctrl-C / SIGTERM) was requested while waiting."""


class TakenOver(Exception):
    """Internal: the vehicle left OFFBOARD (operator or failsafe) while we were commanding."""


class Overrun(Exception):
    """Internal: the control loop cannot keep its rate (tick boundaries lost)."""


class SafetyStop(Exception):
    """Internal: the ground watch raised a safety event (ground contact, floor breach)."""


class LoopEvents(Protocol):
    """What a wait reads of the control loop (``ControlLoop`` satisfies it)."""

    off_reason: str | None
    safety_event: asyncio.Event
    overrun_event: asyncio.Event


class VehicleClock(Protocol):
    """The telemetry clock (``StateAssembler`` satisfies it)."""

    @property
    def vehicle_time_s(self) -> float:
        """Return the newest vehicle time [s]."""
        ...


class FlightWaits:
    """Waits of one flight (module docstring).

    ``stop`` and ``taken_over`` are the supervisor's events; ``time_scale`` is vehicle seconds
    per wall second (sizes the vehicle-time waits' wall-clock timeouts), ``poll_s`` the wall
    time between checks [s], ``phase_timeout_s`` the slack every vehicle-time wait gets [s].
    """

    def __init__(
        self,
        *,
        loop: LoopEvents,
        clock: VehicleClock,
        stop: asyncio.Event,
        taken_over: asyncio.Event,
        time_scale: float,
        poll_s: float,
        phase_timeout_s: float,
    ) -> None:
        self.loop = loop
        self.clock = clock
        self.stop = stop
        self.taken_over = taken_over
        self.time_scale = time_scale
        self.poll_s = poll_s
        self.phase_timeout_s = phase_timeout_s

    async def until(
        self, pred: Callable[[], bool], timeout_s: float, what: str, *, interruptible: bool = True
    ) -> None:
        """Wait until ``pred()``; raise StopRequested / TakenOver / VehicleError (timeout)."""
        deadline = time.monotonic() + timeout_s
        while not pred():
            if interruptible and self.stop.is_set():
                raise StopRequested
            if interruptible and (
                self.taken_over.is_set() or self.loop.off_reason == "stale_limit"
            ):
                raise TakenOver
            if interruptible and self.loop.safety_event.is_set():
                raise SafetyStop
            if interruptible and self.loop.overrun_event.is_set():
                raise Overrun
            if time.monotonic() > deadline:
                raise VehicleError(f"timed out after {timeout_s:.1f} s waiting for {what}")
            await asyncio.sleep(self.poll_s)

    def wall_timeout_s(self, vehicle_s: float) -> float:
        """Return the wall-clock timeout [s] of a wait of ``vehicle_s`` vehicle seconds."""
        return vehicle_s / self.time_scale * 3.0 + self.phase_timeout_s

    async def vehicle_sleep(self, duration_s: float, what: str) -> None:
        """Wait ``duration_s`` of vehicle time (the telemetry clock)."""
        t_end = self.clock.vehicle_time_s + duration_s
        wall = self.wall_timeout_s(duration_s)
        await self.until(lambda: self.clock.vehicle_time_s >= t_end, wall, what)
