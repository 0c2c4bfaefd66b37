"""An impairing UDP relay between the simulator and the daemon: loss, latency, reordering, outages.

``fly(..., sim_hooks=SimHooks(relay=relay.start))`` makes the built-in simulator send to the
relay, which forwards to the daemon's port (and the daemon's replies back) through a seeded
impairment in *both* directions: packet loss, latency with jitter, reordering (a datagram held
back by ``reorder_delay_s``) and outages (everything dropped both ways) started on demand with
:meth:`ImpairedRelay.outage`. Only 127.0.0.1; ports are ephemeral.
"""

from __future__ import annotations

import asyncio
import logging
import math
import random
import time
from collections import Counter
from dataclasses import dataclass
from typing import Any

from pmpc_offboard.errors import ConfigError

log = logging.getLogger(__name__)

LOCALHOST = "127.0.0.1"


@dataclass(frozen=True)
class LinkImpairment:
    """Impairment applied to each datagram, in each direction."""

    #: fraction of datagrams dropped, 0..1
    loss: float = 0.0
    #: [s] constant one-way delay
    latency_s: float = 0.0
    #: [s] uniform extra delay in [0, jitter_s)
    jitter_s: float = 0.0
    #: fraction of datagrams held back by ``reorder_delay_s`` (overtaken by later ones)
    reorder: float = 0.0
    #: [s] hold-back of a reordered datagram
    reorder_delay_s: float = 0.03

    def __post_init__(self) -> None:
        for name in ("loss", "reorder"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.0 <= v <= 1.0):
                raise ConfigError(f"{name} must be in [0, 1], got {v!r}")
        for name in ("latency_s", "jitter_s", "reorder_delay_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.0 <= v <= 10.0):
                raise ConfigError(f"{name} must be in [0, 10] s, got {v!r}")


class _Side(asyncio.DatagramProtocol):
    def __init__(self, relay: ImpairedRelay, from_sim: bool) -> None:
        self.relay = relay
        self.from_sim = from_sim
        self.transport: Any = None

    def connection_made(self, transport: Any) -> None:
        self.transport = transport

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self.relay._on_datagram(data, addr, self.from_sim)


class ImpairedRelay:
    """Simulator <-> daemon UDP relay with :class:`LinkImpairment` and outages (see module)."""

    def __init__(self, impairment: LinkImpairment | None = None, seed: int = 0) -> None:
        """Seeded; nothing opens before :meth:`start`."""
        self.impairment = impairment or LinkImpairment()
        self._rng = random.Random(seed)
        self._sim_side: _Side | None = None
        self._daemon_side: _Side | None = None
        self._sim_addr: tuple[str, int] | None = None
        self._daemon_port = 0
        self._outage_until = -math.inf
        #: (wall start, wall end) of every outage started
        self.outages: list[tuple[float, float]] = []
        #: datagram counts: forwarded / lost / outage / reordered / delayed, by direction
        self.counts: Counter[str] = Counter()

    async def start(self, daemon_port: int) -> int:
        """Relay to ``daemon_port``; return the port the simulator must send to (SimHooks.relay)."""
        loop = asyncio.get_running_loop()
        self._daemon_port = int(daemon_port)
        _, sim_side = await loop.create_datagram_endpoint(
            lambda: _Side(self, True), local_addr=(LOCALHOST, 0))
        _, daemon_side = await loop.create_datagram_endpoint(
            lambda: _Side(self, False), local_addr=(LOCALHOST, 0))
        self._sim_side, self._daemon_side = sim_side, daemon_side
        return int(sim_side.transport.get_extra_info("sockname")[1])

    def close(self) -> None:
        """Close both sockets (idempotent)."""
        for side in (self._sim_side, self._daemon_side):
            if side is not None and side.transport is not None:
                side.transport.close()
        self._sim_side = self._daemon_side = None

    def outage(self, duration_s: float) -> None:
        """Drop everything, both ways, for ``duration_s`` of wall time from now."""
        if not (math.isfinite(duration_s) and duration_s > 0):
            raise ConfigError(f"duration_s must be > 0, got {duration_s!r}")
        now = time.monotonic()
        self._outage_until = now + duration_s
        self.outages.append((now, self._outage_until))
        log.info("relay: outage of %.2f s", duration_s)

    @property
    def in_outage(self) -> bool:
        """Return True while an outage is in force."""
        return time.monotonic() < self._outage_until

    def _on_datagram(self, data: bytes, addr: Any, from_sim: bool) -> None:
        d = "up" if from_sim else "down"  # up: vehicle -> daemon
        if from_sim:
            self._sim_addr = (str(addr[0]), int(addr[1]))
        if self.in_outage:
            self.counts[f"{d}_outage"] += 1
            return
        imp = self.impairment
        if imp.loss > 0 and self._rng.random() < imp.loss:
            self.counts[f"{d}_lost"] += 1
            return
        delay = imp.latency_s + (self._rng.random() * imp.jitter_s if imp.jitter_s else 0.0)
        if imp.reorder > 0 and self._rng.random() < imp.reorder:
            delay += imp.reorder_delay_s
            self.counts[f"{d}_reordered"] += 1
        if delay <= 0.0:
            self._forward(data, from_sim)
        else:
            self.counts[f"{d}_delayed"] += 1
            asyncio.get_running_loop().call_later(delay, self._forward, data, from_sim)

    def _forward(self, data: bytes, from_sim: bool) -> None:
        dest: tuple[str, int] | None
        if from_sim:
            side, dest = self._daemon_side, (LOCALHOST, self._daemon_port)
        else:
            side, dest = self._sim_side, self._sim_addr
        if side is None or side.transport is None or dest is None:
            return
        side.transport.sendto(data, dest)
        self.counts["up_forwarded" if from_sim else "down_forwarded"] += 1
