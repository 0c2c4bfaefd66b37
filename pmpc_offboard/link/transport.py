"""MAVLink transport: a URI becomes an asyncio link that moves whole, checked MAVLink 2 frames.

Supported URIs (MAVSDK spelling, DESIGN.md "Layout"):

- ``udpin://HOST:PORT``  listen on HOST:PORT, reply to the last peer that sent a *valid* frame
  (PX4 SITL's offboard link: ``udpin://0.0.0.0:14540``). ``udpin://:PORT`` is refused like MAVSDK.
- ``udpout://HOST:PORT`` send to HOST:PORT, receive only that peer's replies.
- ``tcpin://HOST:PORT``  listen; the newest accepted connection is the peer.
- ``tcpout://HOST:PORT`` connect once; losing the connection closes the link (no automatic
  reconnect: the caller's supervisor decides).
- ``serial:///dev/ttyACM0:921600`` a POSIX tty (termios, raw 8N1), baud optional (57600).

Bytes from the asyncio protocols feed one robust pymavlink parser (``robust_parsing = True``):
garbage, bad CRCs, bad signatures and truncated datagrams are *counted by reason* in
:class:`LinkStats`, never raised (STYLE.md principle 4). Decoded frames go to a bounded queue; a
full queue drops the new frame and counts ``queue_full``. A frame hook sees every valid frame in
and out (raw bytes and a wall-clock µs timestamp) for the ``.tlog`` recorder.

MAVLink 2 signing (:class:`SigningConfig`): the key comes from a 0600 file or an environment
variable and is never logged or shown in ``repr``.
"""

from __future__ import annotations

import asyncio
import contextlib
import hashlib
import logging
import os
import stat
import termios
import time
import tty
from collections import Counter
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any, Final, Literal

from pymavlink.dialects.v20 import common as mavlink

from pmpc_offboard.errors import LinkError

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

#: PX4 SITL's offboard link (PX4_MAVLINK.md).
DEFAULT_URI: Final = "udpin://0.0.0.0:14540"
#: MAV_COMP_ID_ONBOARD_COMPUTER.
DEFAULT_SRC_COMPONENT: Final = 191
DEFAULT_SERIAL_BAUD: Final = 57600
#: Seconds between the Unix epoch and 2015-01-01, the MAVLink 2 signing epoch.
_SIGNING_EPOCH_UNIX_S: Final = 1_420_070_400

Scheme = Literal["udpin", "udpout", "tcpin", "tcpout", "serial"]
_SCHEMES: Final = ("udpin", "udpout", "tcpin", "tcpout", "serial")
Direction = Literal["in", "out"]
#: Called with (direction, raw frame bytes, wall-clock time in µs since the Unix epoch).
FrameHook = Callable[[Direction, bytes, int], None]

_BAUDS: Final = {
    b: getattr(termios, f"B{b}")
    for b in (
        9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000, 576000, 921600,
        1000000, 1500000, 2000000, 3000000,
    )
    if hasattr(termios, f"B{b}")
}


class DropReason(StrEnum):
    """Why a frame (or a decoded message) was dropped; the key of :attr:`LinkStats.drops`."""

    BAD_DATA = "bad_data"  # bytes that are not a MAVLink frame (bad prefix, garbage)
    BAD_HEADER = "bad_header"  # unknown incompat flags
    BAD_LENGTH = "bad_length"  # payload length inconsistent with the header
    BAD_CRC = "bad_crc"
    BAD_SIGNATURE = "bad_signature"  # wrong key, replayed timestamp, or unsigned on a strict link
    TRUNCATED = "truncated"  # a datagram ended inside a frame
    UNKNOWN_MESSAGE = "unknown_message"  # message id not in the common dialect
    QUEUE_FULL = "queue_full"  # receiver too slow: new frame dropped
    NOT_CONNECTED = "not_connected"  # send with no peer yet (udpin, tcpin) or after a TCP loss
    SEND_ERROR = "send_error"  # the OS refused the write
    CLOSED = "closed"  # send after close()
    # Counted by the codec / PX4 layers into the same stats:
    NON_FINITE = "non_finite"
    OUT_OF_RANGE = "out_of_range"
    UNSUPPORTED_FRAME = "unsupported_frame"  # e.g. ODOMETRY in a frame the codec does not convert
    FOREIGN_SOURCE = "foreign_source"  # telemetry from a sysid/compid other than the autopilot
    DUPLICATE = "duplicate"  # timestamped telemetry with the same time as the last one
    REORDERED = "reordered"  # timestamped telemetry older than the last one (UDP reordering)
    SUBSCRIBER_FULL = "subscriber_full"


class LinkClosed(LinkError):
    """The link was closed while (or before) receiving."""


@dataclass(frozen=True)
class Endpoint:
    """A parsed link URI: where to listen or connect.

    ``host``/``port`` are set for the network schemes, ``device``/``baud`` for ``serial``.
    """

    scheme: Scheme
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0

    @property
    def uri(self) -> str:
        """Return the canonical URI string of this endpoint."""
        if self.scheme == "serial":
            return f"serial://{self.device}:{self.baud}"
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"{self.scheme}://{host}:{self.port}"


def _parse_port(text: str, uri: str, *, allow_zero: bool) -> int:
    if not text.isdigit():
        raise LinkError(f"link URI {uri!r}: port {text!r} is not a number")
    port = int(text)
    lo = 0 if allow_zero else 1
    if not lo <= port <= 65535:
        raise LinkError(f"link URI {uri!r}: port {port} out of range {lo}..65535")
    return port


def parse_uri(uri: str) -> Endpoint:
    """Return the :class:`Endpoint` of a link URI; raise :class:`LinkError` naming what is wrong.

    Listening schemes accept port 0 (the OS picks one; read :attr:`MavlinkLink.local_address`).
    """
    if not isinstance(uri, str) or "://" not in uri:
        raise LinkError(
            f"link URI {uri!r} has no scheme: write e.g. {DEFAULT_URI} "
            f"(schemes: {', '.join(_SCHEMES)})"
        )
    scheme, rest = uri.split("://", 1)
    if scheme not in _SCHEMES:
        raise LinkError(
            f"link URI {uri!r}: unknown scheme {scheme!r} (use one of {', '.join(_SCHEMES)})"
        )
    if scheme == "serial":
        if not rest.startswith("/"):
            raise LinkError(f"link URI {uri!r}: serial device must be an absolute path, e.g. "
                            "serial:///dev/ttyACM0:921600")
        device, baud = rest, DEFAULT_SERIAL_BAUD
        head, sep, tail = rest.rpartition(":")
        if sep and tail.isdigit():
            device, baud = head, int(tail)
        elif sep:
            raise LinkError(f"link URI {uri!r}: baud rate {tail!r} is not a number")
        if baud not in _BAUDS:
            raise LinkError(f"link URI {uri!r}: baud rate {baud} not supported "
                            f"(one of {sorted(_BAUDS)})")
        return Endpoint("serial", device=device, baud=baud)
    if rest.startswith("["):  # [IPv6]:port
        host, sep, port_text = rest[1:].partition("]:")
        if not sep:
            raise LinkError(f"link URI {uri!r}: write an IPv6 address as [addr]:port")
    else:
        host, sep, port_text = rest.rpartition(":")
        if not sep:
            raise LinkError(f"link URI {uri!r}: missing ':PORT', e.g. {scheme}://0.0.0.0:14540")
    if not host:
        hint = "0.0.0.0" if scheme in ("udpin", "tcpin") else "127.0.0.1"
        raise LinkError(f"link URI {uri!r}: empty host; write {scheme}://{hint}:{port_text}")
    if "/" in host or " " in host:
        raise LinkError(f"link URI {uri!r}: bad host {host!r}")
    port = _parse_port(port_text, uri, allow_zero=scheme in ("udpin", "tcpin"))
    return Endpoint(scheme, host=host, port=port)  # type: ignore[arg-type]


@dataclass(frozen=True)
class SigningConfig:
    """MAVLink 2 signing of one link: a 32-byte secret key (never shown), link id, policy.

    ``allow_unsigned``: ``False`` drops every unsigned or badly signed frame (strict), ``True``
    accepts them (needed for MAVSDK peers, which cannot sign), or a set of message ids accepted
    unsigned (e.g. ``{0}`` for HEARTBEAT only).
    """

    key: bytes = field(repr=False)
    link_id: int = 0
    sign_outgoing: bool = True
    allow_unsigned: bool | frozenset[int] = False

    def __post_init__(self) -> None:
        if not isinstance(self.key, bytes) or len(self.key) != 32:
            raise LinkError("SigningConfig.key must be 32 bytes")
        if not 0 <= self.link_id <= 255:
            raise LinkError(f"SigningConfig.link_id {self.link_id} out of range 0..255")
        if not isinstance(self.allow_unsigned, bool):
            object.__setattr__(self, "allow_unsigned", frozenset(self.allow_unsigned))

    def __repr__(self) -> str:
        return (f"SigningConfig(key=<32 bytes hidden>, link_id={self.link_id}, "
                f"sign_outgoing={self.sign_outgoing}, allow_unsigned={self.allow_unsigned!r})")

    @staticmethod
    def key_from_text(text: str) -> bytes:
        """Return the 32-byte key of a text: 64 hex digits as is, else SHA-256 of the passphrase.

        The passphrase rule is MAVProxy's ``signing setup``, so keys agree with it.
        """
        s = text.strip()
        if not s:
            raise LinkError("signing key is empty")
        if len(s) == 64:
            with contextlib.suppress(ValueError):
                return bytes.fromhex(s)
        return hashlib.sha256(s.encode("utf-8")).digest()

    @classmethod
    def from_file(cls, path: str | os.PathLike[str], **kw: Any) -> SigningConfig:
        """Return a config with the key read from a file that only its owner may read (0600)."""
        try:
            st = os.stat(path)
        except OSError as exc:
            raise LinkError(f"signing key file {os.fspath(path)!r}: {exc.strerror}") from exc
        if stat.S_IMODE(st.st_mode) & 0o077:
            raise LinkError(f"signing key file {os.fspath(path)!r} is readable by group/others "
                            f"(mode {stat.S_IMODE(st.st_mode):04o}); chmod 600 it")
        with open(path, "rb") as fh:
            raw = fh.read()
        key = raw if len(raw) == 32 else cls.key_from_text(raw.decode("utf-8", errors="strict"))
        return cls(key=key, **kw)

    @classmethod
    def from_env(cls, var: str = "PMPC_MAVLINK_KEY", **kw: Any) -> SigningConfig:
        """Return a config with the key from environment variable ``var`` (hex or passphrase)."""
        text = os.environ.get(var)
        if text is None:
            raise LinkError(f"signing key environment variable {var} is not set")
        return cls(key=cls.key_from_text(text), **kw)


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


def _classify_bad_data(reason: str) -> DropReason:
    r = reason.lower()
    if "crc" in r:
        return DropReason.BAD_CRC
    if "signature" in r:
        return DropReason.BAD_SIGNATURE
    if "length" in r or "bad message of type" in r:
        return DropReason.BAD_LENGTH
    if "incompat" in r:
        return DropReason.BAD_HEADER
    return DropReason.BAD_DATA


_CLOSED: Final = object()


class _Datagram(asyncio.DatagramProtocol):
    def __init__(self, link: MavlinkLink) -> None:
        self._link = link

    def datagram_received(self, data: bytes, addr: Any) -> None:
        link = self._link
        if link.feed(data, datagram=True) and (
            link.peer_system is None or link.peer_system in link._fed_systems
        ):
            # udpin replies to the sender; with ``peer_system`` only to one that speaks for
            # that system, so a stray (or hostile) frame from elsewhere cannot redirect setpoints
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
        self._link._reset_parser()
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
        self._signing = signing
        self._mav = mavlink.MAVLink(None, srcSystem=src_system, srcComponent=src_component)
        self._mav.robust_parsing = True
        if signing is not None:
            self._setup_signing(signing)
        self._queue: asyncio.Queue[Any] = asyncio.Queue(maxsize=queue_size)
        self._closed = False
        self._opened = False
        self._peer: Any = None
        #: udpin: only a datagram carrying a valid frame from this MAVLink system id may become
        #: the peer (None: any sender). ``Px4Client`` sets it to its target system.
        self.peer_system: int | None = None
        self._fed_systems: set[int] = set()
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
                tr, _ = await loop.create_datagram_endpoint(
                    lambda: _Datagram(self), remote_addr=(ep.host, ep.port))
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
            speed = _BAUDS[ep.baud]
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
    def _setup_signing(self, cfg: SigningConfig) -> None:
        s = self._mav.signing
        s.secret_key = cfg.key
        s.link_id = cfg.link_id
        s.sign_outgoing = cfg.sign_outgoing
        # 10 µs units since 2015-01-01 (MAVLink 2 signing); must not go backwards across restarts.
        s.timestamp = int((time.time() - _SIGNING_EPOCH_UNIX_S) * 100_000)
        allow = cfg.allow_unsigned
        if allow is True:
            s.allow_unsigned_callback = lambda _mav, _msg_id: True
        elif allow is False:
            s.allow_unsigned_callback = None
        else:
            ids = frozenset(allow)
            s.allow_unsigned_callback = lambda _mav, msg_id: msg_id in ids

    def _reset_parser(self) -> None:
        self._mav.buf = bytearray()
        self._mav.buf_index = 0
        self._mav.expected_length = mavlink.HEADER_LEN_V1 + 2

    def feed(self, data: bytes, *, datagram: bool = False) -> int:
        """Parse bytes as if received; queue valid frames, count the rest by reason.

        Return the number of valid frames. ``datagram=True``: ``data`` is one whole datagram, so
        a trailing partial frame is counted ``truncated`` and discarded. Public so that a log
        replay (``.tlog``) or a test can push bytes through the same parser.
        """
        if self._closed:
            return 0
        self.stats.bytes_in += len(data)
        try:
            msgs = self._mav.parse_buffer(data) or []
        except Exception as exc:  # robust parsing should never raise; never let it kill the loop
            _log.warning("%s: parser raised %r; resynchronising", self.endpoint.uri, exc)
            self.stats.count_drop(DropReason.BAD_DATA)
            self._reset_parser()
            return 0
        valid = 0
        self._fed_systems.clear()
        for msg in msgs:
            msg_id = msg.get_msgId()
            if msg_id == mavlink.MAVLINK_MSG_ID_BAD_DATA:
                self.stats.count_drop(_classify_bad_data(str(getattr(msg, "reason", ""))))
                continue
            if isinstance(msg, mavlink.MAVLink_unknown):
                self.stats.count_drop(DropReason.UNKNOWN_MESSAGE)
                continue
            if self._signing is not None and self._forged(msg):
                self.stats.count_drop(DropReason.BAD_SIGNATURE)
                continue
            valid += 1
            self._fed_systems.add(int(msg.get_srcSystem()))
            self.stats.frames_in += 1
            if self.frame_hook is not None:
                self._call_hook("in", bytes(msg.get_msgbuf()))
            try:
                self._queue.put_nowait(msg)
            except asyncio.QueueFull:
                self.stats.count_drop(DropReason.QUEUE_FULL)
        if datagram and self._mav.buf_len() > 0:
            # A datagram carries whole frames; a tail is a truncated frame that must not swallow
            # the start of the next datagram.
            self.stats.count_drop(DropReason.TRUNCATED)
            self._reset_parser()
        return valid

    @staticmethod
    def _forged(msg: Any) -> bool:
        """Return True for a frame that carries a signature which did not verify.

        pymavlink asks ``allow_unsigned_callback`` for badly *signed* frames too, so a link that
        accepts unsigned frames would otherwise accept forged ones.
        """
        buf = msg.get_msgbuf()
        signed = (len(buf) > 2 and buf[0] == mavlink.PROTOCOL_MARKER_V2
                  and bool(buf[2] & mavlink.MAVLINK_IFLAG_SIGNED))
        return signed and not getattr(msg, "_signed", False)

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
        if self.frame_hook is not None:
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

