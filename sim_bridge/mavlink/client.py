"""A small asyncio MAVLink client over loopback UDP, for tests and benchmarks of the simulator.

It plays the ground-station / companion side: one UDP socket, a pymavlink ``MAVLink`` codec
(optionally signing), a queue of received messages and helpers for COMMAND_LONG / COMMAND_ACK.
With a key it signs what it sends and checks what it receives with
``pmpc_offboard.link.signing``, but keeps every frame (a test must see a wrong-key vehicle):
each message's ``_signed`` says whether it verified, :attr:`MavClient.checks` counts outcomes.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections import Counter, deque
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from pmpc_offboard.errors import VehicleError
from pmpc_offboard.link.reader import FrameReader
from pmpc_offboard.link.signing import Check, SigningConfig, SigningState


class _Proto(asyncio.DatagramProtocol):
    def __init__(self, client: MavClient) -> None:
        self._client = client

    def datagram_received(self, data: bytes, addr: tuple[str | int, ...]) -> None:
        self._client._datagram(data, (str(addr[0]), int(addr[1])))

    def error_received(self, exc: Exception) -> None:
        self._client.errors += 1


class MavClient:
    """UDP MAVLink endpoint: ``async with MavClient(bind_port=0) as c: await c.recv("HEARTBEAT")``.

    With ``remote`` None it answers the address of the first datagram it receives (like a
    ``udpin`` client: the vehicle sends to it first); otherwise it sends to ``remote``.
    """

    def __init__(
        self,
        remote: tuple[str, int] | None = None,
        bind_port: int = 0,
        sysid: int = 255,
        compid: int = 190,
        key: bytes | None = None,
        history: int = 20000,
        parse: bool = True,
        link_id: int = 0,
        signing_timestamp: int | None = None,
    ) -> None:
        self.remote = remote
        self.bind_port = bind_port
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        #: signing state (None: unsigned client); ``signing_timestamp`` injects its clock
        self.signing: SigningState | None = None
        if key is not None:
            cfg = SigningConfig(key, link_id=link_id, allow_unsigned=True)
            self.signing = SigningState(cfg, timestamp=signing_timestamp)
            self.signing.attach(self.mav)
        #: signing outcome of every frame received (with a key), by Check value
        self.checks: Counter[str] = Counter()
        #: drops of the keyless parser (bad_crc, truncated...), by reason
        self.drops: Counter[str] = Counter()
        self._reader = FrameReader(None, self._count_drop, "MavClient")
        self._transport: asyncio.DatagramTransport | None = None
        # one bounded queue per message type: waiting for a rare COMMAND_ACK never wades
        # through thousands of queued telemetry messages
        self._queues: dict[str, deque[Any]] = {}
        self._events: dict[str, asyncio.Event] = {}
        #: (wall time s, message) of the last ``history`` messages received.
        self.received: deque[tuple[float, Any]] = deque(maxlen=history)
        self.counts: Counter[str] = Counter()
        self.errors = 0
        #: With ``parse`` False only datagrams and bytes are counted (a cheap sink for benches).
        self.parse = parse
        self.rx_datagrams = 0
        self.rx_bytes = 0

    async def __aenter__(self) -> MavClient:
        loop = asyncio.get_running_loop()
        self._transport, _ = await loop.create_datagram_endpoint(
            lambda: _Proto(self), local_addr=("127.0.0.1", self.bind_port)
        )
        self.bind_port = int(self._transport.get_extra_info("sockname")[1])
        return self

    async def __aexit__(self, *exc: object) -> None:
        if self._transport is not None:
            self._transport.close()
            self._transport = None

    @property
    def port(self) -> int:
        """Return the bound local UDP port."""
        return self.bind_port

    def _datagram(self, data: bytes, addr: tuple[str, int]) -> None:
        if self.remote is None:
            self.remote = addr
        self.rx_datagrams += 1
        self.rx_bytes += len(data)
        if not self.parse:
            return
        now = time.monotonic()
        for msg, _ in self._reader.read(data, datagram=True):
            if self.signing is not None:
                check = self.signing.check(msg.get_msgbuf())
                self.checks[check] += 1
                msg._signed = check is Check.SIGNED
            mtype = msg.get_type()
            self.counts[mtype] += 1
            self.received.append((now, msg))
            q = self._queues.get(mtype)
            if q is None:
                q = self._queues[mtype] = deque(maxlen=1000)
            q.append(msg)
            ev = self._events.get(mtype)
            if ev is not None:
                ev.set()

    def _count_drop(self, reason: str) -> None:
        self.drops[reason] += 1

    def send_bytes(self, data: bytes) -> None:
        """Send raw bytes (one datagram) to the vehicle."""
        if self._transport is None or self.remote is None:
            raise VehicleError("MavClient: no vehicle address yet")
        self._transport.sendto(data, self.remote)

    def pack(self, msg: Any) -> bytes:
        """Return ``msg`` packed as the next frame of this client (sequence number advances)."""
        data = bytes(msg.pack(self.mav))
        self.mav.seq = (self.mav.seq + 1) % 256
        return data

    def send(self, msg: Any) -> None:
        """Pack and send one message."""
        self.send_bytes(self.pack(msg))

    def drain(self) -> None:
        """Forget queued messages (the history in ``received`` is kept)."""
        for q in self._queues.values():
            q.clear()

    async def recv(self, mtype: str, timeout_s: float = 5.0, **match: Any) -> Any:
        """Return the next ``mtype`` message whose fields equal ``match``; TimeoutError if none."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        q = self._queues.setdefault(mtype, deque(maxlen=1000))
        ev = self._events.setdefault(mtype, asyncio.Event())
        while True:
            while q:
                msg = q.popleft()
                if all(getattr(msg, k, None) == v for k, v in match.items()):
                    return msg
            left = deadline - loop.time()
            if left <= 0:
                raise TimeoutError(f"no {mtype} {match or ''} within {timeout_s} s")
            ev.clear()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(ev.wait(), left)

    async def command(
        self,
        command: int,
        *params: float,
        target_system: int = 1,
        target_component: int = 1,
        timeout_s: float = 3.0,
    ) -> int:
        """Send COMMAND_LONG (missing params NaN, like MAVSDK); return the ACK's MAV_RESULT."""
        p = list(params) + [math.nan] * (7 - len(params))
        self.send(self.mav.command_long_encode(target_system, target_component, command, 0, *p))
        ack = await self.recv("COMMAND_ACK", timeout_s, command=command)
        return int(ack.result)

    async def collect(self, duration_s: float) -> Counter[str]:
        """Return the message counts by type received during the next ``duration_s`` seconds."""
        before = Counter(self.counts)
        await asyncio.sleep(duration_s)
        self.drain()
        return self.counts - before
