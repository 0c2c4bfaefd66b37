"""MAVLink transport: a URI becomes an asyncio link that moves whole, checked MAVLink 2 frames.

URIs (``pmpc_offboard.link.uri``): ``udpin://HOST:PORT`` listens and replies to the peer it has
admitted (PX4 SITL's offboard link: ``udpin://0.0.0.0:14540``); ``udpout://HOST:PORT[?bind=P]``
sends to HOST:PORT and receives only that peer's replies; ``tcpin://HOST:PORT`` listens (the
newest accepted connection is the peer); ``tcpout://HOST:PORT`` connects once (losing the
connection closes the link: the caller's supervisor decides); ``serial:///dev/ttyACM0:921600``
is a POSIX tty (termios, raw 8N1).

Bytes from the asyncio protocols feed one :class:`~pmpc_offboard.link.reader.FrameReader`:
garbage, bad CRCs, truncated datagrams and frames that fail MAVLink 2 signing
(``pmpc_offboard.link.signing``: unsigned, bad signature, replay, old timestamp, too many
streams) are *counted by reason* in :class:`LinkStats`, never raised. A udpin sender becomes the
peer only with a frame that passed every check (on a signed link: a verified signature).
Decoded frames go to a bounded queue; a full queue drops the new frame and counts
``queue_full``. A frame hook sees every valid frame in and out (raw bytes and a wall-clock µs
timestamp) for the ``.tlog`` recorder, except SETUP_SIGNING, which carries a key.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import termios
import time
import tty
from collections import Counter
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass, field
from typing import Any, Final, Literal

from pymavlink.dialects.v20 import common as mavlink

from pmpc_offboard.errors import LinkError
from pmpc_offboard.link.drops import DropReason
from pmpc_offboard.link.reader import FrameReader
from pmpc_offboard.link.signing import SETUP_SIGNING_ID, SigningConfig, SigningState
from pmpc_offboard.link.uri import BAUDS, DEFAULT_URI, Endpoint, parse_uri

__all__ = [
    "DEFAULT_URI",
    "Direction",
    "DropReason",
    "Endpoint",
    "FrameHook",
    "LinkClosed",
    "LinkStats",
    "MavlinkLink",
    "SigningConfig",
    "open_link",
    "parse_uri",
]

_log = logging.getLogger(__name__)

#: MAV_COMP_ID_ONBOARD_COMPUTER.
DEFAULT_SRC_COMPONENT: Final = 191

Direction = Literal["in", "out"]
#: Called with (direction, raw frame bytes, wall-clock time in µs since the Unix epoch).
FrameHook = Callable[[Direction, bytes, int], None]


class LinkClosed(LinkError):
    """The link was closed while (or before) receiving."""


@dataclass
class LinkStats:
    """Counters of one link: frames and bytes each way, drops by :class:`DropReason`."""

    frames_in: int = 0
    frames_out: int = 0
    bytes_in: int = 0
    bytes_out: int = 0
    drops: Counter[str] = field(default_factory=Counter)

    def count_drop(self, reason: DropReason | str, n: int = 1) -> None:
        """Add ``n`` drops for ``reason``."""
        self.drops[str(reason)] += n

    @property
    def dropped(self) -> int:
        """Return the total number of drops of every reason."""
        return sum(self.drops.values())

    def as_dict(self) -> dict[str, Any]:
        """Return a plain-dict snapshot (for logs and status output)."""
        return {
            "frames_in": self.frames_in, "frames_out": self.frames_out,
            "bytes_in": self.bytes_in, "bytes_out": self.bytes_out,
            "drops": dict(self.drops),
        }


_CLOSED: Final = object()


class _Datagram(asyncio.DatagramProtocol):
    def __init__(self, link: MavlinkLink) -> None:
        self._link = link

    def datagram_received(self, data: bytes, addr: Any) -> None:
        link = self._link
        link.feed(data, datagram=True)
        admitting = link._admitting_systems
        if admitting and (link.peer_system is None or link.peer_system in admitting):
            # udpin replies to the sender of a frame that passed every check (signed link: a
            # verified signature); with ``peer_system`` only to one that speaks for that system,
            # so a stray (or hostile) frame from elsewhere cannot redirect setpoints
            link._peer = addr

    def error_received(self, exc: Exception) -> None:
        # ICMP port unreachable etc.: the peer is not (yet) listening. Count, never raise.
        self._link.stats.count_drop(DropReason.SEND_ERROR)
        _log.debug("udp error on %s: %s", self._link.endpoint.uri, exc)


class _Stream(asyncio.Protocol):
    def __init__(self, link: MavlinkLink) -> None:
        self._link = link
        self.transport: asyncio.Transport | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        assert isinstance(transport, asyncio.Transport)
        old = self._link._stream
        self.transport = transport
        self._link._stream = self
        self._link._reader.reset()
        if old is not None and old is not self and old.transport is not None:
            _log.info("%s: new TCP peer replaces the previous one", self._link.endpoint.uri)
            old.transport.close()

    def data_received(self, data: bytes) -> None:
        if self._link._stream is self:
            self._link.feed(data, datagram=False)

    def connection_lost(self, exc: Exception | None) -> None:
        if self._link._stream is self:
            self._link._stream = None
            if not self._link.closed:
                _log.warning("%s: TCP connection lost (%s)", self._link.endpoint.uri, exc)
                if self._link.endpoint.scheme == "tcpout":
                    # No reconnect here: close, so receivers (Px4Client.run) end and the
                    # caller's supervisor sees the loss. tcpin waits for the next client.
                    self._link.close()


class MavlinkLink:
    """One MAVLink 2 link (see module docstring).

    Construct, then ``await open()``, or use :func:`open_link`; nothing opens in the constructor.

    ``recv()`` / ``async for msg in link`` yield decoded pymavlink messages (valid CRC and, when
    signing is configured, valid signature or allowed unsigned). ``send(msg)`` packs with this
    link's sysid/compid/sequence (and signs) and writes at once; it never blocks.
    """

    def __init__(
        self,
        endpoint: Endpoint,
        *,
        src_system: int = 1,
        src_component: int = DEFAULT_SRC_COMPONENT,
        signing: SigningConfig | None = None,
        queue_size: int = 512,
        frame_hook: FrameHook | None = None,
    ) -> None:
        if not 1 <= src_system <= 255:
            raise LinkError(f"src_system {src_system} out of range 1..255")
        if not 0 <= src_component <= 255:
            raise LinkError(f"src_component {src_component} out of range 0..255")
        if queue_size < 1:
            raise LinkError(f"queue_size {queue_size} must be >= 1")
        self.endpoint = endpoint
        self.stats = LinkStats()
        self.frame_hook = frame_hook
        #: the link's signing state (None: unsigned link); its counts go to summary.json
        self.signing = SigningState(signing) if signing is not None else None
        # packs (and signs) what we send; the reader parses keyless and checks signatures itself
        self._mav = mavlink.MAVLink(None, srcSystem=src_system, srcComponent=src_component)
        if self.signing is not None:
            self.signing.attach(self._mav)
        self._reader = FrameReader(self.signing, self.stats.count_drop, endpoint.uri)
        self._queue: asyncio.Queue[Any] = asyncio.Queue(maxsize=queue_size)
        self._closed = False
        self._opened = False
        self._peer: Any = None
        #: udpin: only a datagram carrying a valid frame from this MAVLink system id may become
        #: the peer (None: any sender). ``Px4Client`` sets it to its target system.
        self.peer_system: int | None = None
        #: system ids whose frames in the last fed bytes may make their sender the udpin peer
        self._admitting_systems: set[int] = set()
        self._udp: asyncio.DatagramTransport | None = None
        self._stream: _Stream | None = None
        self._server: asyncio.Server | None = None
        self._serial_fd: int | None = None
        self._local: tuple[str, int] | None = None

    # -- properties -------------------------------------------------------------------------
    @property
    def src_system(self) -> int:
        """Return this link's own MAVLink system id."""
        return int(self._mav.srcSystem)

    @property
    def src_component(self) -> int:
        """Return this link's own MAVLink component id."""
        return int(self._mav.srcComponent)

    @property
    def closed(self) -> bool:
        """Return True once :meth:`close` was called."""
        return self._closed

    @property
    def local_address(self) -> tuple[str, int] | None:
        """Return the bound (host, port) of a network link (useful with port 0)."""
        return self._local

    @property
    def peer(self) -> Any:
        """Return the current peer address (udpin: last valid sender; None before any)."""
        if self._stream is not None and self._stream.transport is not None:
            return self._stream.transport.get_extra_info("peername")
        return self._peer

    @property
    def connected(self) -> bool:
        """Return True when :meth:`send` has somewhere to write."""
        if self._closed or not self._opened:
            return False
        if self.endpoint.scheme == "udpin":
            return self._peer is not None
        if self.endpoint.scheme in ("tcpin", "tcpout"):
            return self._stream is not None
        return True

    # -- open / close -----------------------------------------------------------------------
    async def open(self) -> MavlinkLink:
        """Open the endpoint; raise :class:`LinkError` if the OS refuses (port in use, ...)."""
        if self._opened:
            return self
        ep = self.endpoint
        loop = asyncio.get_running_loop()
        try:
            if ep.scheme == "udpin":
                tr, _ = await loop.create_datagram_endpoint(
                    lambda: _Datagram(self), local_addr=(ep.host, ep.port))
                self._udp = tr
            elif ep.scheme == "udpout":
                local = None
                if ep.bind_port:
                    loopback = ep.host in ("127.0.0.1", "localhost", "::1")
                    local = ("127.0.0.1" if loopback else "0.0.0.0", ep.bind_port)
                tr, _ = await loop.create_datagram_endpoint(
                    lambda: _Datagram(self), local_addr=local, remote_addr=(ep.host, ep.port))
                self._udp = tr
                self._peer = (ep.host, ep.port)
            elif ep.scheme == "tcpin":
                self._server = await loop.create_server(lambda: _Stream(self), ep.host, ep.port)
            elif ep.scheme == "tcpout":
                await loop.create_connection(lambda: _Stream(self), ep.host, ep.port)
            else:
                self._open_serial(loop)
        except OSError as exc:
            raise LinkError(f"cannot open {ep.uri}: {exc.strerror or exc}") from exc
        if self._udp is not None:
            self._local = self._udp.get_extra_info("sockname")[:2]
        elif self._server is not None and self._server.sockets:
            self._local = self._server.sockets[0].getsockname()[:2]
        elif self._stream is not None and self._stream.transport is not None:
            self._local = self._stream.transport.get_extra_info("sockname")[:2]
        self._opened = True
        _log.info("opened MAVLink link %s (local %s)", ep.uri, self._local)
        return self

    def _open_serial(self, loop: asyncio.AbstractEventLoop) -> None:
        ep = self.endpoint
        fd = os.open(ep.device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        try:
            if not os.isatty(fd):
                raise LinkError(f"cannot open {ep.uri}: {ep.device} is not a tty")
            tty.setraw(fd)
            attrs = termios.tcgetattr(fd)
            speed = BAUDS[ep.baud]
            attrs[4] = attrs[5] = speed  # ispeed, ospeed
            attrs[2] = (attrs[2] | termios.CLOCAL | termios.CREAD) & ~termios.CRTSCTS
            termios.tcsetattr(fd, termios.TCSANOW, attrs)
        except BaseException:
            os.close(fd)
            raise
        self._serial_fd = fd
        loop.add_reader(fd, self._on_serial_readable)

    def _on_serial_readable(self) -> None:
        if self._serial_fd is None:
            return
        try:
            data = os.read(self._serial_fd, 4096)
        except BlockingIOError:
            return
        except OSError as exc:  # device unplugged: stop reading, keep the process alive
            _log.warning("%s: serial read failed: %s; closing the link", self.endpoint.uri, exc)
            self.close()
            return
        if data:
            self.feed(data, datagram=False)

    def _close_serial(self) -> None:
        if self._serial_fd is not None:
            with contextlib.suppress(Exception):
                asyncio.get_running_loop().remove_reader(self._serial_fd)
            with contextlib.suppress(OSError):
                os.close(self._serial_fd)
            self._serial_fd = None

    def close(self) -> None:
        """Close the endpoint; pending and future ``recv()`` calls raise :class:`LinkClosed`."""
        if self._closed:
            return
        self._closed = True
        if self._udp is not None:
            self._udp.close()
        if self._stream is not None and self._stream.transport is not None:
            self._stream.transport.close()
        if self._server is not None:
            self._server.close()
        self._close_serial()
        if self._queue.full():
            self._queue.get_nowait()
        self._queue.put_nowait(_CLOSED)
        _log.info("closed MAVLink link %s: %s", self.endpoint.uri, self.stats.as_dict())

    async def __aenter__(self) -> MavlinkLink:
        return await self.open()

    async def __aexit__(self, *exc: object) -> None:
        self.close()
        await asyncio.sleep(0)  # let the transports run their close callbacks

    # -- receive ----------------------------------------------------------------------------
    def feed(self, data: bytes, *, datagram: bool = False) -> int:
        """Parse bytes as if received; queue valid frames, count the rest by reason.

        Return the number of valid frames. ``datagram=True``: ``data`` is one whole datagram, so
        a trailing partial frame is counted ``truncated`` and discarded. Public so that a log
        replay (``.tlog``) or a test can push bytes through the same parser.
        """
        if self._closed:
            return 0
        self.stats.bytes_in += len(data)
        valid = 0
        self._admitting_systems.clear()
        for msg, check in self._reader.read(data, datagram=datagram):
            if msg.get_msgId() == SETUP_SIGNING_ID:
                # a key sent over the link: the daemon takes its key only from its configuration
                self.stats.count_drop(DropReason.SETUP_SIGNING)
                continue
            valid += 1
            if check is None or (self.signing is not None and self.signing.admits_peer(check)):
                self._admitting_systems.add(int(msg.get_srcSystem()))
            self.stats.frames_in += 1
            if self.frame_hook is not None:
                self._call_hook("in", bytes(msg.get_msgbuf()))
            try:
                self._queue.put_nowait(msg)
            except asyncio.QueueFull:
                self.stats.count_drop(DropReason.QUEUE_FULL)
        return valid

    def _call_hook(self, direction: Direction, frame: bytes) -> None:
        assert self.frame_hook is not None
        try:
            self.frame_hook(direction, frame, time.time_ns() // 1000)
        except Exception:  # a broken recorder must not stop the link
            _log.exception("frame hook failed; disabling it")
            self.frame_hook = None

    async def recv(self, timeout_s: float | None = None) -> Any:
        """Return the next decoded message (a pymavlink ``MAVLink_message``).

        Raise :class:`LinkClosed` once the link is closed and :class:`TimeoutError` after
        ``timeout_s`` seconds without a frame.
        """
        if timeout_s is None:
            item = await self._queue.get()
        else:
            async with asyncio.timeout(timeout_s):
                item = await self._queue.get()
        if item is _CLOSED:
            self._queue.put_nowait(_CLOSED)  # wake the next waiter too
            raise LinkClosed(f"link {self.endpoint.uri} is closed")
        return item

    def recv_nowait(self) -> Any | None:
        """Return the next queued message, or None if none is waiting (or the link is closed)."""
        try:
            item = self._queue.get_nowait()
        except asyncio.QueueEmpty:
            return None
        if item is _CLOSED:
            self._queue.put_nowait(_CLOSED)
            return None
        return item

    def __aiter__(self) -> AsyncIterator[Any]:
        return self._iterate()

    async def _iterate(self) -> AsyncIterator[Any]:
        while True:
            try:
                msg = await self.recv()
            except LinkClosed:
                return
            yield msg

    # -- send -------------------------------------------------------------------------------
    def send(self, msg: Any) -> bool:
        """Pack ``msg`` (sysid/compid/seq of this link, signed if configured) and write it.

        Return True if written; False (and a counted drop) when closed or without a peer.
        """
        if self._closed:
            self.stats.count_drop(DropReason.CLOSED)
            return False
        if not self.connected:
            self.stats.count_drop(DropReason.NOT_CONNECTED)
            return False
        buf = bytes(msg.pack(self._mav))
        self._mav.seq = (self._mav.seq + 1) % 256
        try:
            if self._udp is not None:
                if self.endpoint.scheme == "udpin":
                    self._udp.sendto(buf, self._peer)
                else:
                    self._udp.sendto(buf)
            elif self._stream is not None and self._stream.transport is not None:
                self._stream.transport.write(buf)
            elif self._serial_fd is not None:
                n = os.write(self._serial_fd, buf)
                if n != len(buf):
                    raise BlockingIOError("partial serial write")
            else:
                self.stats.count_drop(DropReason.NOT_CONNECTED)
                return False
        except OSError as exc:
            self.stats.count_drop(DropReason.SEND_ERROR)
            _log.debug("%s: send failed: %s", self.endpoint.uri, exc)
            return False
        self.stats.frames_out += 1
        self.stats.bytes_out += len(buf)
        if self.frame_hook is not None and msg.get_msgId() != SETUP_SIGNING_ID:
            self._call_hook("out", buf)
        return True


async def open_link(
    uri: str,
    *,
    signing: SigningConfig | None = None,
    src_system: int = 1,
    src_component: int = DEFAULT_SRC_COMPONENT,
    queue_size: int = 512,
    frame_hook: FrameHook | None = None,
) -> MavlinkLink:
    """Return an open :class:`MavlinkLink` for ``uri``; raise :class:`LinkError` on failure."""
    link = MavlinkLink(parse_uri(uri), src_system=src_system, src_component=src_component,
                       signing=signing, queue_size=queue_size, frame_hook=frame_hook)
    return await link.open()

