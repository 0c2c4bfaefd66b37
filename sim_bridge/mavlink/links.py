"""Byte links of the simulated vehicle: asyncio UDP/TCP endpoints for the URIs it serves.

A link moves raw bytes between the vehicle and its *peers* (the clients that talk to it). It knows
nothing about MAVLink. Three kinds, chosen by URI (parsed by ``pmpc_offboard.link.uri``) like PX4
SITL / MAVSDK:

- ``udpin://HOST:PORT``   bind HOST:PORT and hand up what any address sends to it;
- ``udpout://HOST:PORT``  send to HOST:PORT from a local socket (bound to ``?bind=LOCAL_PORT``,
  default an ephemeral port, as PX4 SITL sends from 14580 to 14540), and also hand up whatever
  reaches that socket;
- ``tcpin://HOST:PORT``   listen on HOST:PORT; every accepted connection is a peer.

Which senders become peers that receive telemetry is the vehicle's decision
(``sim_bridge.mavlink.peers``).
Port 0 binds an ephemeral port; the bound address is :attr:`Link.local_address` once open.
"""

from __future__ import annotations

import asyncio
import itertools
import logging
from collections.abc import Callable
from typing import Final

from pmpc_offboard.errors import LinkError
from pmpc_offboard.link.uri import Endpoint, parse_uri

_LOG = logging.getLogger(__name__)

#: The URI schemes the simulator serves.
SCHEMES: Final = ("udpin", "udpout", "tcpin")

#: (host, port) of a UDP peer, or ("tcp", n) for the n-th accepted TCP connection.
PeerKey = tuple[str, int]
#: Called with (peer, bytes) for every datagram / TCP chunk received.
ReceiveCallback = Callable[[PeerKey, bytes], None]


def parse_link_uri(uri: str) -> Endpoint:
    """Return the :class:`Endpoint` of a simulator link URI (UriError naming what is wrong)."""
    return parse_uri(uri, SCHEMES)


class Link:
    """One byte link; subclasses implement the transport. Never opens anything in __init__."""

    def __init__(self, uri: Endpoint, on_receive: ReceiveCallback) -> None:
        self.uri = uri
        self._on_receive = on_receive
        #: Bytes and datagrams in/out, and send errors (ICMP refused etc.).
        self.rx_bytes = 0
        self.tx_bytes = 0
        self.tx_errors = 0

    @property
    def local_address(self) -> tuple[str, int]:
        """Return the bound (host, port) of the link; valid after :meth:`open`."""
        raise NotImplementedError

    @property
    def fixed_peers(self) -> tuple[PeerKey, ...]:
        """Return peers that exist before anyone talks (the udpout destination)."""
        return ()

    async def open(self) -> None:
        """Bind / listen; raise LinkError if that fails."""
        raise NotImplementedError

    def send(self, peer: PeerKey, data: bytes) -> None:
        """Send ``data`` to ``peer`` (drop silently if the peer is gone)."""
        raise NotImplementedError

    async def close(self) -> None:
        """Close the transport(s)."""
        raise NotImplementedError

    def _received(self, peer: PeerKey, data: bytes) -> None:
        self.rx_bytes += len(data)
        try:
            self._on_receive(peer, data)
        except Exception:  # a bug in the handler must not kill the transport
            _LOG.exception("link %s: receive handler failed", self.uri)


class _UdpProtocol(asyncio.DatagramProtocol):
    def __init__(self, link: UdpLink) -> None:
        self._link = link

    def datagram_received(self, data: bytes, addr: tuple[str | int, ...]) -> None:
        self._link._received((str(addr[0]), int(addr[1])), data)

    def error_received(self, exc: Exception) -> None:
        # ICMP port unreachable from a client that went away: count, keep going.
        self._link.tx_errors += 1


class UdpLink(Link):
    """``udpin`` / ``udpout`` link on one UDP socket: replies go out from the receiving socket."""

    def __init__(self, uri: Endpoint, on_receive: ReceiveCallback) -> None:
        super().__init__(uri, on_receive)
        self._transport: asyncio.DatagramTransport | None = None
        self._local: tuple[str, int] = ("", 0)

    @property
    def local_address(self) -> tuple[str, int]:
        """Return the bound (host, port)."""
        return self._local

    @property
    def fixed_peers(self) -> tuple[PeerKey, ...]:
        """Return the udpout destination, if any."""
        if self.uri.scheme == "udpout":
            return ((self.uri.host, self.uri.port),)
        return ()

    async def open(self) -> None:
        """Bind the UDP socket."""
        loop = asyncio.get_running_loop()
        if self.uri.scheme == "udpin":
            local = (self.uri.host, self.uri.port)
        else:
            loopback = self.uri.host in ("127.0.0.1", "localhost")
            local = ("127.0.0.1" if loopback else "0.0.0.0", self.uri.bind_port)
        try:
            transport, _ = await loop.create_datagram_endpoint(
                lambda: _UdpProtocol(self), local_addr=local
            )
        except OSError as exc:
            raise LinkError(f"link {self.uri}: cannot bind UDP {local}: {exc}") from exc
        self._transport = transport
        sock = transport.get_extra_info("sockname")
        self._local = (str(sock[0]), int(sock[1]))
        _LOG.info("link %s bound to %s:%d", self.uri, *self._local)

    def send(self, peer: PeerKey, data: bytes) -> None:
        """Send one datagram to ``peer``."""
        if self._transport is None or self._transport.is_closing():
            return
        try:
            self._transport.sendto(data, peer)
        except OSError:
            self.tx_errors += 1
            return
        self.tx_bytes += len(data)

    async def close(self) -> None:
        """Close the socket."""
        if self._transport is not None:
            self._transport.close()
            self._transport = None


class TcpServerLink(Link):
    """``tcpin`` link: every accepted connection is a peer ("tcp", n)."""

    def __init__(
        self,
        uri: Endpoint,
        on_receive: ReceiveCallback,
        on_disconnect: Callable[[PeerKey], None] | None = None,
    ) -> None:
        super().__init__(uri, on_receive)
        self._server: asyncio.Server | None = None
        self._writers: dict[PeerKey, asyncio.StreamWriter] = {}
        self._readers: set[asyncio.Task[None]] = set()
        self._ids = itertools.count(1)
        self._on_disconnect = on_disconnect
        self._local: tuple[str, int] = ("", 0)

    @property
    def local_address(self) -> tuple[str, int]:
        """Return the listening (host, port)."""
        return self._local

    async def open(self) -> None:
        """Start listening."""
        try:
            self._server = await asyncio.start_server(self._serve, self.uri.host, self.uri.port)
        except OSError as exc:
            raise LinkError(f"link {self.uri}: cannot listen: {exc}") from exc
        sock = self._server.sockets[0].getsockname()
        self._local = (str(sock[0]), int(sock[1]))
        _LOG.info("link %s listening on %s:%d", self.uri, *self._local)

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        peer: PeerKey = ("tcp", next(self._ids))
        self._writers[peer] = writer
        task = asyncio.current_task()
        if task is not None:
            self._readers.add(task)
        try:
            while True:
                data = await reader.read(4096)
                if not data:
                    break
                self._received(peer, data)
        except (ConnectionError, asyncio.IncompleteReadError):
            pass
        finally:
            self._writers.pop(peer, None)
            if task is not None:
                self._readers.discard(task)
            writer.close()
            if self._on_disconnect is not None:
                self._on_disconnect(peer)

    def send(self, peer: PeerKey, data: bytes) -> None:
        """Write ``data`` to the connection ``peer`` (drop if gone or backed up > 1 MB)."""
        writer = self._writers.get(peer)
        if writer is None or writer.is_closing():
            return
        transport = writer.transport
        if transport.get_write_buffer_size() > 1_000_000:  # slow client: drop, like a full UART
            self.tx_errors += 1
            return
        writer.write(data)
        self.tx_bytes += len(data)

    async def close(self) -> None:
        """Stop listening and close every connection."""
        if self._server is not None:
            self._server.close()
        for writer in list(self._writers.values()):
            writer.close()
        for task in list(self._readers):
            task.cancel()
        if self._server is not None:
            await self._server.wait_closed()
            self._server = None


def make_link(
    uri: Endpoint | str,
    on_receive: ReceiveCallback,
    on_disconnect: Callable[[PeerKey], None] | None = None,
) -> Link:
    """Return an unopened link for ``uri`` (a string is parsed with :func:`parse_link_uri`)."""
    parsed = parse_link_uri(uri) if isinstance(uri, str) else uri
    if parsed.scheme == "tcpin":
        return TcpServerLink(parsed, on_receive, on_disconnect)
    return UdpLink(parsed, on_receive)
