"""The PX4 side of the MAVLink conversation: heartbeat, streams, commands (docs/px4-protocol.md).

:class:`Px4Client` talks to one autopilot (``target_sysid``, component 1) over a
:class:`~pmpc_offboard.link.transport.MavlinkLink`:

- sends the companion's HEARTBEAT at 1 Hz (MAV_TYPE_ONBOARD_CONTROLLER 18, MAV_AUTOPILOT_INVALID 8);
- receives, filters (anything not from the autopilot is counted ``foreign_source`` and ignored),
  decodes with :mod:`pmpc_offboard.link.codec` (drops counted by reason in ``link.stats``), drops
  duplicated and reordered timestamped samples (``duplicate``, ``reordered``), keeps the latest
  value of each telemetry type and publishes to bounded subscriptions;
- runs COMMAND_LONG with COMMAND_ACK matching (command id + our sysid/compid), retries with
  ``confirmation`` incremented, IN_PROGRESS waited, and typed results / errors;
- asks for stream rates (SET_MESSAGE_INTERVAL) and checks they arrive.

Nothing starts in the constructor: the caller schedules :meth:`Px4Client.run` in its own
``asyncio.TaskGroup`` (structured concurrency: the group owns every task), so no task leaks.
The offboard control loop that feeds these setpoints implements the paper's Alg. 3 (Sec. 3.4)
one layer up, in ``service/``.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections import defaultdict, deque
from collections.abc import AsyncIterator, Callable, Iterator, Mapping, Sequence
from typing import Any, Final, TypeVar

from pmpc_offboard.errors import InputError
from pmpc_offboard.link import codec
from pmpc_offboard.link.command_results import (
    CommandFailed,
    CommandResult,
    StreamError,
    VehicleTimeout,
)
from pmpc_offboard.link.decoding import CommandAck, Heartbeat, Telemetry, decode
from pmpc_offboard.link.transport import DropReason, LinkClosed, MavlinkLink
from pmpc_offboard.mavlink_enums import MavCmd, MavResult
from pmpc_offboard.px4_modes import (
    FORCE_ARM_DISARM_MAGIC,
    MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
    MAV_MODE_FLAG_SAFETY_ARMED,
    PX4_MODES,
)

__all__ = ["Px4Client", "Subscription"]

_log = logging.getLogger(__name__)

T = TypeVar("T")

#: MAV_COMP_ID_AUTOPILOT1: the only component MAVSDK (and this client) takes for the autopilot.
AUTOPILOT_COMPID: Final = 1
#: [s] an older telemetry sample within this window is a reordered datagram, not a reboot.
REORDER_WINDOW_S: Final = 5.0
class Subscription:
    """A bounded queue of telemetry from :class:`Px4Client`; the oldest item goes when full.

    Use as ``async with client.subscribe() as sub: async for value in sub: ...``.
    """

    def __init__(self, client: Px4Client, maxsize: int,
                 types: tuple[type, ...] | None) -> None:
        self._client = client
        self._queue: asyncio.Queue[Telemetry | None] = asyncio.Queue(maxsize=maxsize)
        self._types = types
        self.dropped = 0
        self._closed = False

    def _put(self, value: Telemetry) -> None:
        if self._closed or (self._types is not None and not isinstance(value, self._types)):
            return
        if self._queue.full():
            self._queue.get_nowait()  # telemetry: the newest matters most
            self.dropped += 1
            self._client.link.stats.count_drop(DropReason.SUBSCRIBER_FULL)
        self._queue.put_nowait(value)

    async def get(self) -> Telemetry:
        """Return the next value; raise :class:`LinkClosed` once the subscription is closed."""
        item = await self._queue.get()
        if item is None:
            self._queue.put_nowait(None)
            raise LinkClosed("subscription closed")
        return item

    def close(self) -> None:
        """Stop receiving; a waiting :meth:`get` raises :class:`LinkClosed`."""
        if self._closed:
            return
        self._closed = True
        self._client._subscribers.discard(self)
        if self._queue.full():
            self._queue.get_nowait()
        self._queue.put_nowait(None)

    async def __aenter__(self) -> Subscription:
        return self

    async def __aexit__(self, *exc: object) -> None:
        self.close()

    def __aiter__(self) -> AsyncIterator[Telemetry]:
        return self._iterate()

    async def _iterate(self) -> AsyncIterator[Telemetry]:
        while True:
            try:
                yield await self.get()
            except LinkClosed:
                return


class Px4Client:
    """PX4 protocol client of one autopilot over one link (see module docstring).

    ``clock`` (default ``time.monotonic``, the asyncio loop's clock) gives seconds for rates and
    ages; timeouts use the event loop.
    """

    def __init__(
        self,
        link: MavlinkLink,
        *,
        target_sysid: int = 1,
        target_compid: int = AUTOPILOT_COMPID,
        heartbeat_period_s: float = 1.0,
        clock: Callable[[], float] | None = None,
    ) -> None:
        if not 1 <= target_sysid <= 255:
            raise InputError(f"target_sysid {target_sysid} out of range 1..255")
        if not 0 <= target_compid <= 255:
            raise InputError(f"target_compid {target_compid} out of range 0..255")
        if not (math.isfinite(heartbeat_period_s) and heartbeat_period_s > 0):
            raise InputError(f"heartbeat_period_s must be > 0, got {heartbeat_period_s}")
        self.link = link
        self.target_sysid = target_sysid
        if hasattr(link, "peer_system"):
            link.peer_system = target_sysid  # udpin answers only the vehicle we fly
        self.target_compid = target_compid
        self.heartbeat_period_s = heartbeat_period_s
        self._clock = clock if clock is not None else time.monotonic
        self.heartbeat: Heartbeat | None = None
        self.last_heartbeat_s: float | None = None
        self.latest: dict[type, Telemetry] = {}
        self._subscribers: set[Subscription] = set()
        self._arrivals: dict[int, deque[float]] = defaultdict(lambda: deque(maxlen=4096))
        self._ack_waiters: dict[int, asyncio.Queue[CommandAck]] = {}
        self._cmd_locks: dict[int, asyncio.Lock] = defaultdict(asyncio.Lock)
        self._changed = asyncio.Event()
        self._t0: float | None = None
        self._listeners: dict[str, list[asyncio.Queue[Any]]] = defaultdict(list)

    # -- time -------------------------------------------------------------------------------
    def now_s(self) -> float:
        """Return the client's monotonic time in s."""
        return self._clock()

    def time_boot_ms(self) -> int:
        """Return ms since this client first asked (the companion's ``time_boot_ms``)."""
        now = self.now_s()
        if self._t0 is None:
            self._t0 = now
        return int((now - self._t0) * 1000.0) & 0xFFFFFFFF

    # -- tasks the caller schedules ---------------------------------------------------------
    async def run(self) -> None:
        """Run the receiver and the heartbeat until the link closes or the task is cancelled."""
        async with asyncio.TaskGroup() as tg:
            rx = tg.create_task(self.run_receiver())
            hb = tg.create_task(self.run_heartbeat())
            await rx  # link closed: stop the heartbeat too
            hb.cancel()

    async def run_heartbeat(self) -> None:
        """Send the companion HEARTBEAT every ``heartbeat_period_s`` until cancelled or closed."""
        while not self.link.closed:
            self.send_heartbeat()
            await asyncio.sleep(self.heartbeat_period_s)

    def send_heartbeat(self) -> bool:
        """Send one companion HEARTBEAT (MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID)."""
        return self.link.send(codec.heartbeat_msg())

    async def run_receiver(self) -> None:
        """Consume the link: filter by source, decode, dispatch; return when the link closes."""
        async for msg in self.link:
            self.handle(msg)
        for sub in list(self._subscribers):
            sub.close()

    def handle(self, msg: Any) -> Telemetry | None:
        """Process one received message; return its typed value if it was accepted."""
        if (msg.get_srcSystem() != self.target_sysid
                or msg.get_srcComponent() != self.target_compid):
            self.link.stats.count_drop(DropReason.FOREIGN_SOURCE)
            return None
        for q in self._listeners.get(msg.get_type(), ()):
            if q.full():
                q.get_nowait()
            q.put_nowait(msg)
        now = self.now_s()
        self._arrivals[int(msg.get_msgId())].append(now)
        dec = decode(msg)
        if dec.reason is not None:
            self.link.stats.count_drop(dec.reason)
            _log.debug("dropped %s: %s (%s)", msg.get_type(), dec.reason, dec.field)
            return None
        value = dec.value
        if value is None:
            return None
        reason = self._order_check(value)
        if reason is not None:
            self.link.stats.count_drop(reason)
            return None
        self.latest[type(value)] = value
        if isinstance(value, Heartbeat):
            first = self.heartbeat is None
            self.heartbeat = value
            self.last_heartbeat_s = now
            if first:  # on udpin the peer is known only now: introduce ourselves at once
                _log.info("autopilot %d/%d found: %s armed=%s", self.target_sysid,
                          self.target_compid, value.mode, value.armed)
                self.send_heartbeat()
        elif isinstance(value, CommandAck):
            self._dispatch_ack(value)
        for sub in list(self._subscribers):
            sub._put(value)
        self._changed.set()
        self._changed = asyncio.Event()
        return value

    def _order_check(self, value: Telemetry) -> DropReason | None:
        """Return why timestamped telemetry is out of order, None if it is new.

        A duplicate (same time) or an older sample within ``REORDER_WINDOW_S`` is dropped; a
        larger backwards jump is a vehicle reboot (time since boot restarts) and is accepted.
        """
        t_new = getattr(value, "t_s", None)
        if t_new is None:
            return None
        prev = self.latest.get(type(value))
        t_prev = getattr(prev, "t_s", None)
        if t_prev is None:
            return None
        if t_new == t_prev:
            return DropReason.DUPLICATE
        if t_prev - REORDER_WINDOW_S < t_new < t_prev:
            return DropReason.REORDERED
        return None

    def _dispatch_ack(self, ack: CommandAck) -> None:
        if ack.target_system not in (0, self.link.src_system):
            return
        if ack.target_component not in (0, self.link.src_component):
            return
        q = self._ack_waiters.get(ack.command)
        if q is None:
            _log.debug("unexpected COMMAND_ACK for %s: %s", ack.command, ack.result)
            return
        q.put_nowait(ack)

    def subscribe(self, maxsize: int = 256,
                  types: Sequence[type] | None = None) -> Subscription:
        """Return a bounded :class:`Subscription` to decoded telemetry (optionally of ``types``)."""
        if maxsize < 1:
            raise InputError(f"maxsize {maxsize} must be >= 1")
        sub = Subscription(self, maxsize, tuple(types) if types is not None else None)
        self._subscribers.add(sub)
        return sub

    @contextlib.contextmanager
    def listen(self, *mtypes: str, maxsize: int = 256) -> Iterator[asyncio.Queue[Any]]:
        """Yield a bounded queue of the autopilot's raw messages of ``mtypes``.

        For protocol clients (``link.mission``); the oldest message goes when it is full.
        """
        q: asyncio.Queue[Any] = asyncio.Queue(maxsize=maxsize)
        for t in mtypes:
            self._listeners[t].append(q)
        try:
            yield q
        finally:
            for t in mtypes:
                self._listeners[t].remove(q)

    def get(self, kind: type[T]) -> T | None:
        """Return the latest received value of telemetry type ``kind`` (e.g. LocalPosition)."""
        value = self.latest.get(kind)
        return value if isinstance(value, kind) else None

    # -- waiting for the vehicle ------------------------------------------------------------
    async def wait_until(self, predicate: Callable[[], bool], timeout_s: float, what: str) -> None:
        """Return once ``predicate()`` holds (checked on every accepted message).

        Raise :class:`VehicleTimeout` saying ``what`` after ``timeout_s`` s.
        """
        try:
            async with asyncio.timeout(timeout_s):
                while not predicate():
                    await self._changed.wait()
        except TimeoutError:
            raise VehicleTimeout(
                f"timed out after {timeout_s:.1f} s waiting for {what} "
                f"(sysid {self.target_sysid} compid {self.target_compid} on "
                f"{self.link.endpoint.uri}; link {self.link.stats.as_dict()})") from None

    async def wait_heartbeat(self, timeout_s: float = 10.0) -> Heartbeat:
        """Return the next HEARTBEAT of the autopilot; raise :class:`VehicleTimeout`."""
        before = self.last_heartbeat_s
        await self.wait_until(lambda: self.last_heartbeat_s is not None
                              and self.last_heartbeat_s != before, timeout_s,
                              "the autopilot's heartbeat")
        assert self.heartbeat is not None
        return self.heartbeat

    async def wait_mode(self, mode: str, timeout_s: float = 3.0) -> Heartbeat:
        """Return the first HEARTBEAT that shows PX4 mode ``mode``; raise VehicleTimeout."""
        if mode not in PX4_MODES:
            raise InputError(f"unknown PX4 mode {mode!r} (one of {sorted(PX4_MODES)})")
        await self.wait_until(lambda: self.heartbeat is not None and self.heartbeat.mode == mode,
                              timeout_s, f"mode {mode}")
        assert self.heartbeat is not None
        return self.heartbeat

    async def wait_armed(self, armed: bool = True, timeout_s: float = 3.0) -> Heartbeat:
        """Return the first HEARTBEAT with the armed flag ``armed``; raise VehicleTimeout."""
        await self.wait_until(lambda: self.heartbeat is not None
                              and self.heartbeat.armed == armed, timeout_s,
                              "armed" if armed else "disarmed")
        assert self.heartbeat is not None
        return self.heartbeat

    def heartbeat_age_s(self) -> float | None:
        """Return seconds since the autopilot's last heartbeat, None before the first."""
        return None if self.last_heartbeat_s is None else self.now_s() - self.last_heartbeat_s

    # -- commands ---------------------------------------------------------------------------
    async def command(
        self,
        command: int,
        params: Sequence[float] = (),
        *,
        timeout_s: float = 0.5,
        retries: int = 3,
        in_progress_timeout_s: float = 10.0,
    ) -> CommandResult:
        """Send COMMAND_LONG and return the final ACK as a :class:`CommandResult`.

        A denial or a timeout is a result, not an exception (see :meth:`command_checked`).
        Each attempt waits ``timeout_s`` for an ACK; up to ``retries`` resends follow with
        ``confirmation`` 1, 2, ... An IN_PROGRESS ACK stops resending and waits up to
        ``in_progress_timeout_s`` for the final one. One command id is in flight at a time.
        """
        if not (math.isfinite(timeout_s) and timeout_s > 0):
            raise InputError(f"timeout_s must be > 0, got {timeout_s}")
        if not 0 <= retries <= 255:
            raise InputError(f"retries {retries} out of range 0..255")
        codec.command_long(command, params)  # validate before taking the lock (InputError)
        async with self._cmd_locks[int(command)]:
            acks: asyncio.Queue[CommandAck] = asyncio.Queue()
            self._ack_waiters[int(command)] = acks
            t_start = self.now_s()
            attempts = 0
            try:
                for confirmation in range(retries + 1):
                    self.link.send(codec.command_long(
                        command, params, target_system=self.target_sysid,
                        target_component=self.target_compid, confirmation=confirmation))
                    attempts += 1
                    in_progress = False
                    while True:
                        try:
                            async with asyncio.timeout(
                                    in_progress_timeout_s if in_progress else timeout_s):
                                ack = await acks.get()
                        except TimeoutError:
                            if in_progress:  # IN_PROGRESS, then silence: do not resend
                                return CommandResult(int(command), MavResult.NO_ACK, attempts,
                                                     self.now_s() - t_start)
                            break
                        result = MavResult.of(ack.result)
                        if result is MavResult.IN_PROGRESS:
                            in_progress = True
                            continue
                        return CommandResult(int(command), result, attempts,
                                             self.now_s() - t_start, ack.progress,
                                             ack.result_param2)
                return CommandResult(int(command), MavResult.NO_ACK, attempts,
                                     self.now_s() - t_start)
            finally:
                self._ack_waiters.pop(int(command), None)

    async def command_checked(self, what: str, command: int, params: Sequence[float] = (),
                              **kw: Any) -> CommandResult:
        """Run :meth:`command`; return the result if ACCEPTED, else raise :class:`CommandFailed`."""
        res = await self.command(command, params, **kw)
        if not res.ok:
            _log.warning("%s failed: %s", what, res.describe())
            raise CommandFailed(what, res)
        _log.info("%s accepted (%d attempt(s), %.3f s)", what, res.attempts, res.elapsed_s)
        return res

    async def arm(self, **kw: Any) -> CommandResult:
        """Arm (MAV_CMD_COMPONENT_ARM_DISARM 400 [1]); raise :class:`CommandFailed` if refused."""
        return await self.command_checked("arm", MavCmd.COMPONENT_ARM_DISARM, (1.0,), **kw)

    async def disarm(self, force: bool = False, **kw: Any) -> CommandResult:
        """Disarm (400 [0]; ``force`` adds PX4's force magic, honoured in the air too)."""
        params = (0.0, float(FORCE_ARM_DISARM_MAGIC)) if force else (0.0,)
        return await self.command_checked("disarm", MavCmd.COMPONENT_ARM_DISARM, params, **kw)

    async def set_mode(self, mode: str, **kw: Any) -> CommandResult:
        """Switch PX4 mode by name (MAV_CMD_DO_SET_MODE 176 [base, main, sub])."""
        if mode not in PX4_MODES:
            raise InputError(f"unknown PX4 mode {mode!r} (one of {sorted(PX4_MODES)})")
        main, sub = PX4_MODES[mode]
        armed = self.heartbeat is not None and self.heartbeat.armed
        base = float(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                     | (MAV_MODE_FLAG_SAFETY_ARMED if armed else 0))
        return await self.command_checked(f"set mode {mode}", MavCmd.DO_SET_MODE,
                                          (base, float(main), float(sub)), **kw)

    async def set_mode_offboard(self, **kw: Any) -> CommandResult:
        """Switch to OFFBOARD (the setpoint stream must already run: docs/px4-protocol.md)."""
        return await self.set_mode("OFFBOARD", **kw)

    async def set_mode_hold(self, **kw: Any) -> CommandResult:
        """Switch to AUTO_LOITER ("Hold")."""
        return await self.set_mode("AUTO_LOITER", **kw)

    async def land(self, **kw: Any) -> CommandResult:
        """Land where the vehicle is (MAV_CMD_NAV_LAND 21; yaw/lat/lon/alt NaN = current)."""
        nan = math.nan
        return await self.command_checked("land", MavCmd.NAV_LAND,
                                          (0.0, 0.0, 0.0, nan, nan, nan, nan), **kw)

    async def takeoff(self, alt_m: float = math.nan, **kw: Any) -> CommandResult:
        """Take off (MAV_CMD_NAV_TAKEOFF 22); ``alt_m`` AMSL or NaN for PX4's default height."""
        nan = math.nan
        return await self.command_checked("takeoff", MavCmd.NAV_TAKEOFF,
                                          (nan, 0.0, 0.0, nan, nan, nan, float(alt_m)), **kw)

    # -- streams ----------------------------------------------------------------------------
    async def request_message_interval(self, msg_id: int, rate_hz: float,
                                       **kw: Any) -> CommandResult:
        """Ask for message ``msg_id`` at ``rate_hz`` (MAV_CMD_SET_MESSAGE_INTERVAL 511).

        ``rate_hz`` 0 stops the stream (interval -1); the interval is sent in µs.
        """
        if not (math.isfinite(rate_hz) and 0.0 <= rate_hz <= 1000.0):
            raise InputError(f"rate_hz {rate_hz} out of range [0, 1000]")
        interval_us = -1.0 if rate_hz == 0.0 else round(1e6 / rate_hz)
        return await self.command_checked(f"set message interval of {msg_id} to {rate_hz} Hz",
                                          MavCmd.SET_MESSAGE_INTERVAL,
                                          (float(msg_id), float(interval_us)), **kw)

    def measured_rate_hz(self, msg_id: int, since_s: float) -> float:
        """Return the arrival rate in Hz of ``msg_id`` from the autopilot since ``since_s``."""
        now = self.now_s()
        if now <= since_s:
            return 0.0
        n = sum(1 for t in self._arrivals.get(int(msg_id), ()) if t > since_s)
        return n / (now - since_s)

    async def ensure_streams(
        self,
        rates_hz: Mapping[int, float],
        timeout_s: float = 5.0,
        *,
        tolerance: float = 0.8,
        window_s: float = 1.0,
    ) -> dict[int, float]:
        """Request each ``{msg_id: hz}`` and return measured rates once all reach ``tolerance``·hz.

        Streams still short after a window are requested again; after ``timeout_s`` raise
        :class:`StreamError` listing requested and measured rates.
        """
        if not rates_hz:
            return {}
        for msg_id, hz in rates_hz.items():
            if not (math.isfinite(hz) and hz > 0):
                raise InputError(f"rate for message {msg_id} must be > 0 Hz, got {hz}")
        if not 0.0 < tolerance <= 1.0:
            raise InputError(f"tolerance {tolerance} out of range (0, 1]")
        window_s = max(window_s, 3.0 / min(rates_hz.values()))
        deadline = self.now_s() + timeout_s
        pending = dict(rates_hz)
        measured: dict[int, float] = {}
        while True:
            for msg_id, hz in pending.items():
                try:
                    await self.request_message_interval(msg_id, hz)
                except CommandFailed as exc:
                    # A lost or refused ACK is not the verdict (on a lossy link the stream may
                    # already flow, or the next window's request gets through): the measured
                    # rate decides, and a stream still short at the deadline raises StreamError.
                    _log.warning("stream %d: %s; judging by the measured rate", msg_id, exc)
            t_start = self.now_s()
            await asyncio.sleep(min(window_s, max(0.0, deadline - t_start)))
            measured.update({m: self.measured_rate_hz(m, t_start) for m in pending})
            pending = {m: hz for m, hz in pending.items() if measured[m] < tolerance * hz}
            if not pending:
                _log.info("streams ok: %s", {m: round(r, 1) for m, r in measured.items()})
                return measured
            if self.now_s() >= deadline:
                detail = ", ".join(f"{m}: asked {hz:g} Hz, got {measured[m]:.1f} Hz"
                                   for m, hz in pending.items())
                raise StreamError(f"telemetry streams too slow after {timeout_s:.1f} s: {detail}",
                                  measured)

    # -- setpoints --------------------------------------------------------------------------
    def send(self, msg: Any) -> bool:
        """Send an already encoded message (from :mod:`codec` encoders) to the autopilot."""
        return self.link.send(msg)
