"""Loopback helpers for the daemon integration tests: a cuttable UDP relay and a pymavlink GCS."""

from __future__ import annotations

import asyncio
import time
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from pmpc_offboard.px4_modes import px4_mode_name

LOCALHOST = "127.0.0.1"


class _Side(asyncio.DatagramProtocol):
    def __init__(self, on_datagram) -> None:
        self.on_datagram = on_datagram
        self.transport: Any = None

    def connection_made(self, transport) -> None:
        self.transport = transport

    def datagram_received(self, data: bytes, addr) -> None:
        self.on_datagram(data, addr)


class CutRelay:
    """UDP relay between the simulator and the daemon that can drop vehicle -> daemon traffic.

    The simulator sends to ``sim_port``; the relay forwards to the daemon's port from its own
    socket, and the daemon's replies go back to the simulator's last source address.
    ``cut(duration_s)`` drops everything the vehicle sends for that long (a telemetry outage).
    """

    def __init__(self) -> None:
        self._sim_side: _Side | None = None
        self._daemon_side: _Side | None = None
        self._sim_addr: tuple[str, int] | None = None
        self._daemon_port = 0
        self.cut_until = -1.0
        self.dropped = 0
        self.cuts: list[tuple[float, float]] = []

    async def start(self, daemon_port: int) -> int:
        """Start relaying to ``daemon_port``; return the port the simulator must send to."""
        loop = asyncio.get_running_loop()
        self._daemon_port = daemon_port
        _, self._sim_side = await loop.create_datagram_endpoint(
            lambda: _Side(self._from_sim), local_addr=(LOCALHOST, 0))
        _, self._daemon_side = await loop.create_datagram_endpoint(
            lambda: _Side(self._from_daemon), local_addr=(LOCALHOST, 0))
        return int(self._sim_side.transport.get_extra_info("sockname")[1])

    def cut(self, duration_s: float) -> None:
        """Drop vehicle -> daemon datagrams for ``duration_s`` of wall time from now."""
        now = time.monotonic()
        self.cut_until = now + duration_s
        self.cuts.append((now, self.cut_until))

    @property
    def cutting(self) -> bool:
        """Return True while a cut is active."""
        return time.monotonic() < self.cut_until

    def _from_sim(self, data: bytes, addr) -> None:
        self._sim_addr = addr
        if self.cutting:
            self.dropped += 1
            return
        assert self._daemon_side is not None
        self._daemon_side.transport.sendto(data, (LOCALHOST, self._daemon_port))

    def _from_daemon(self, data: bytes, addr) -> None:
        if self._sim_addr is not None and self._sim_side is not None:
            self._sim_side.transport.sendto(data, self._sim_addr)

    def close(self) -> None:
        """Close both sockets."""
        for side in (self._sim_side, self._daemon_side):
            if side is not None and side.transport is not None:
                side.transport.close()


class GroundStation:
    """A pymavlink ground station on the simulator's GCS link (sysid 255, compid 190)."""

    def __init__(self) -> None:
        self.mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        self.mav.robust_parsing = True
        self.rx = mavlink.MAVLink(None)
        self.rx.robust_parsing = True
        self._side: _Side | None = None
        self._vehicle_addr: tuple[str, int] | None = None
        self.mode = "UNKNOWN"
        self.armed = False
        self.acks: list[tuple[int, int]] = []
        self.port = 0

    async def start(self) -> int:
        """Bind a free port; return it (the simulator's GCS link sends there)."""
        loop = asyncio.get_running_loop()
        _, self._side = await loop.create_datagram_endpoint(
            lambda: _Side(self._on), local_addr=(LOCALHOST, 0))
        self.port = int(self._side.transport.get_extra_info("sockname")[1])
        return self.port

    def _on(self, data: bytes, addr) -> None:
        self._vehicle_addr = addr
        for msg in self.rx.parse_buffer(data) or []:
            t = msg.get_type()
            if t == "HEARTBEAT" and msg.get_srcComponent() == 1:
                self.mode = px4_mode_name(msg.base_mode, msg.custom_mode)
                self.armed = bool(msg.base_mode & 128)
            elif t == "COMMAND_ACK":
                self.acks.append((msg.command, msg.result))

    def _send(self, msg: Any) -> None:
        assert self._side is not None and self._vehicle_addr is not None, "no vehicle seen yet"
        self._side.transport.sendto(msg.pack(self.mav), self._vehicle_addr)

    def heartbeat(self) -> None:
        """Send a GCS heartbeat."""
        self._send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))

    def command(self, command: int, *params: float) -> None:
        """Send COMMAND_LONG to the autopilot (sysid 1, compid 1)."""
        p = list(params) + [0.0] * (7 - len(params))
        self._send(mavlink.MAVLink_command_long_message(1, 1, command, 0, *p))

    def set_mode_hold(self) -> None:
        """Switch the vehicle to AUTO.LOITER (PX4 'Hold'), as QGroundControl's mode menu does."""
        self.command(176, 1 | 128, 4, 3)

    def land(self) -> None:
        """Command NAV_LAND."""
        nan = float("nan")
        self.command(21, 0.0, 0.0, 0.0, nan, nan, nan, nan)

    def close(self) -> None:
        """Close the socket."""
        if self._side is not None and self._side.transport is not None:
            self._side.transport.close()
