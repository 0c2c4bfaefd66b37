"""Link URIs: the one parser of ``scheme://host:port`` and ``serial://`` (daemon and simulator).

Spellings (MAVSDK's, plus PX4 SITL's fixed source port):

- ``udpin://HOST:PORT``   listen on HOST:PORT (``udpin://:PORT`` is refused like MAVSDK does);
- ``udpout://HOST:PORT[?bind=LOCAL_PORT]`` send to HOST:PORT, from LOCAL_PORT if given (PX4
  SITL sends from 14580 to 14540);
- ``tcpin://HOST:PORT``   listen for TCP connections;
- ``tcpout://HOST:PORT``  connect over TCP;
- ``serial:///dev/ttyACM0[:BAUD]`` a POSIX tty, 57600 baud unless given.

IPv6 hosts are written in brackets: ``udpin://[::1]:14540``. Listening schemes accept port 0
(the OS picks one). Each user of the parser says which schemes it supports.
"""

from __future__ import annotations

import termios
from dataclasses import dataclass
from typing import Final, Literal

from pmpc_offboard.errors import UriError

__all__ = ["ALL_SCHEMES", "BAUDS", "DEFAULT_SERIAL_BAUD", "DEFAULT_URI", "Endpoint", "Scheme",
           "parse_uri"]

Scheme = Literal["udpin", "udpout", "tcpin", "tcpout", "serial"]
ALL_SCHEMES: Final[tuple[Scheme, ...]] = ("udpin", "udpout", "tcpin", "tcpout", "serial")
#: PX4 SITL's offboard link as the companion computer listens for it.
DEFAULT_URI: Final = "udpin://0.0.0.0:14540"
DEFAULT_SERIAL_BAUD: Final = 57600
_LISTENING: Final = ("udpin", "tcpin")

#: Supported serial baud rates -> termios speed constants.
BAUDS: Final = {
    b: getattr(termios, f"B{b}")
    for b in (
        9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000, 576000, 921600,
        1000000, 1500000, 2000000, 3000000,
    )
    if hasattr(termios, f"B{b}")
}


@dataclass(frozen=True)
class Endpoint:
    """A parsed link URI: where to listen, connect or send.

    ``host``/``port`` are set for the network schemes, ``device``/``baud`` for ``serial``;
    ``bind_port`` is the local source port of ``udpout`` (0: an ephemeral port).
    """

    scheme: Scheme
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0
    bind_port: int = 0

    @property
    def uri(self) -> str:
        """Return the canonical URI string of this endpoint (parses back to an equal one)."""
        if self.scheme == "serial":
            return f"serial://{self.device}:{self.baud}"
        host = f"[{self.host}]" if ":" in self.host else self.host
        query = f"?bind={self.bind_port}" if self.bind_port else ""
        return f"{self.scheme}://{host}:{self.port}{query}"

    def __str__(self) -> str:
        return self.uri


def _port(text: str, uri: str, what: str, *, allow_zero: bool) -> int:
    if not text.isdigit():
        raise UriError(f"link URI {uri!r}: {what} {text!r} is not a number")
    port = int(text)
    lo = 0 if allow_zero else 1
    if not lo <= port <= 65535:
        raise UriError(f"link URI {uri!r}: {what} {port} out of range {lo}..65535")
    return port


def _serial(uri: str, rest: str) -> Endpoint:
    if not rest.startswith("/"):
        raise UriError(f"link URI {uri!r}: serial device must be an absolute path, e.g. "
                       "serial:///dev/ttyACM0:921600")
    device, baud = rest, DEFAULT_SERIAL_BAUD
    head, sep, tail = rest.rpartition(":")
    if sep and tail.isdigit():
        device, baud = head, int(tail)
    elif sep:
        raise UriError(f"link URI {uri!r}: baud rate {tail!r} is not a number")
    if baud not in BAUDS:
        raise UriError(f"link URI {uri!r}: baud rate {baud} not supported (one of {sorted(BAUDS)})")
    return Endpoint("serial", device=device, baud=baud)


def _bind_port(uri: str, scheme: str, query: str) -> int:
    bind = 0
    for item in filter(None, query.split("&")):
        key, sep, value = item.partition("=")
        if key != "bind" or not sep:
            raise UriError(f"link URI {uri!r}: unknown option {item!r} (only udpout takes "
                           "?bind=LOCAL_PORT)")
        if scheme != "udpout":
            raise UriError(f"link URI {uri!r}: ?bind= is only for udpout")
        bind = _port(value, uri, "bind port", allow_zero=True)
    return bind


def parse_uri(uri: str, schemes: tuple[str, ...] = ALL_SCHEMES) -> Endpoint:
    """Return the :class:`Endpoint` of ``uri``; raise :class:`UriError` naming what is wrong.

    ``schemes``: the schemes the caller supports (others are refused with the list).
    """
    if not isinstance(uri, str) or "://" not in uri:
        raise UriError(f"link URI {uri!r} has no scheme: write e.g. {DEFAULT_URI} "
                       f"(schemes: {', '.join(schemes)})")
    scheme, rest = uri.split("://", 1)
    if scheme not in ALL_SCHEMES:
        raise UriError(f"link URI {uri!r}: unknown scheme {scheme!r} (use one of "
                       f"{', '.join(schemes)})")
    if scheme not in schemes:
        raise UriError(f"link URI {uri!r}: scheme {scheme!r} is not supported here (use one of "
                       f"{', '.join(schemes)})")
    if scheme == "serial":
        return _serial(uri, rest)
    rest, _, query = rest.partition("?")
    if rest.startswith("["):  # [IPv6]:port
        host, sep, port_text = rest[1:].partition("]:")
        if not sep:
            raise UriError(f"link URI {uri!r}: write an IPv6 address as [addr]:port")
    else:
        host, sep, port_text = rest.rpartition(":")
        if not sep:
            raise UriError(f"link URI {uri!r}: missing ':PORT', e.g. {scheme}://0.0.0.0:14540")
    if not host:
        hint = "0.0.0.0" if scheme in _LISTENING else "127.0.0.1"
        raise UriError(f"link URI {uri!r}: empty host; write {scheme}://{hint}:{port_text}")
    if "/" in host or " " in host:
        raise UriError(f"link URI {uri!r}: bad host {host!r}")
    port = _port(port_text, uri, "port", allow_zero=scheme in _LISTENING)
    bind = _bind_port(uri, scheme, query)
    return Endpoint(scheme, host=host, port=port, bind_port=bind)
