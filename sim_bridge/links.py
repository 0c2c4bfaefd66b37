"""Byte links of the simulated vehicle: URI parsing and asyncio UDP/TCP endpoints.

A link moves raw bytes between the vehicle and its *peers* (the clients that talk to it). It knows
nothing about MAVLink. Three kinds, chosen by URI like PX4 SITL / MAVSDK:

- ``udpin://HOST:PORT``   bind HOST:PORT and reply to every address that sends to it;
- ``udpout://HOST:PORT``  send to HOST:PORT from a local socket (bound to ``?bind=LOCAL_PORT``,
  default an ephemeral port, as PX4 SITL sends from 14580 to 14540), and also reply to whoever
  talks to that socket;
- ``tcpin://HOST:PORT``   listen on HOST:PORT; every accepted connection is a peer.

Port 0 binds an ephemeral port; the bound address is :attr:`Link.local_address` once open.
"""

from __future__ import annotations

import asyncio
import itertools
import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import Final
from urllib.parse import parse_qs, urlsplit

from pmpc_offboard.errors import ConfigError, LinkError

_LOG = logging.getLogger(__name__)

SCHEMES: Final = ("udpin", "udpout", "tcpin")

#: (host, port) of a UDP peer, or ("tcp", n) for the n-th accepted TCP connection.
PeerKey = tuple[str, int]
#: Called with (peer, bytes) for every datagram / TCP chunk received.
ReceiveCallback = Callable[[PeerKey, bytes], None]


@dataclass(frozen=True)
class LinkUri:
    """A parsed link URI (``scheme://host:port[?bind=P]``)."""

    scheme: str
    host: str
    port: int
    #: Local port for ``udpout`` (0 = ephemeral); ignored by the other schemes.
    bind_port: int = 0

    def __post_init__(self) -> None:
        if self.scheme not in SCHEMES:
            raise ConfigError(f"link uri: scheme {self.scheme!r} is not one of {SCHEMES}")
        if not self.host:
            raise ConfigError("link uri: host is empty")
        if not 0 <= self.port <= 65535:
            raise ConfigError(f"link uri: port {self.port} out of range 0..65535")
        if not 0 <= self.bind_port <= 65535:
            raise ConfigError(f"link uri: bind port {self.bind_port} out of range 0..65535")
        if self.scheme == "udpout" and self.port == 0:
            raise ConfigError("link uri: udpout needs a destination port")

    def __str__(self) -> str:
        q = f"?bind={self.bind_port}" if self.scheme == "udpout" and self.bind_port else ""
        return f"{self.scheme}://{self.host}:{self.port}{q}"


def parse_link_uri(uri: str) -> LinkUri:
    """Return the :class:`LinkUri` of ``uri``; raise ConfigError naming what is wrong."""
    if not isinstance(uri, str) or "://" not in uri:
        raise ConfigError(f"link uri: {uri!r} is not of the form scheme://host:port")
    parts = urlsplit(uri)
    try:
        port = parts.port
    except ValueError as exc:
        raise ConfigError(f"link uri: {uri!r} has a bad port") from exc
    if port is None:
        raise ConfigError(f"link uri: {uri!r} has no port")
    bind = 0
    query = parse_qs(parts.query)
    if "bind" in query:
        try:
            bind = int(query["bind"][-1])
        except ValueError as exc:
            raise ConfigError(f"link uri: {uri!r} has a bad bind port") from exc
    return LinkUri(parts.scheme, parts.hostname or "", port, bind)


class Link:
    """One byte link; subclasses implement the transport. Never opens anything in __init__."""

    def __init__(self, uri: LinkUri, on_receive: ReceiveCallback) -> None:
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

    def __init__(self, uri: LinkUri, on_receive: ReceiveCallback) -> None:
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
        uri: LinkUri,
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
    uri: LinkUri | str,
    on_receive: ReceiveCallback,
    on_disconnect: Callable[[PeerKey], None] | None = None,
) -> Link:
    """Return an unopened link for ``uri`` (a string is parsed with :func:`parse_link_uri`)."""
    parsed = parse_link_uri(uri) if isinstance(uri, str) else uri
    if parsed.scheme == "tcpin":
        return TcpServerLink(parsed, on_receive, on_disconnect)
    return UdpLink(parsed, on_receive)
