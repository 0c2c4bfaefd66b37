"""Who a simulator link talks to: senders become peers only with a frame that passed every check.

Every address (or TCP connection) that sends bytes to a link gets its own keyless parser
(``pmpc_offboard.link.reader``) sharing the link's signing state, but stays a *candidate*: nothing
is sent to it. It becomes a *peer* (telemetry streams, acks, replies) with its first frame that
passed every check the link applies: on a strict signed link a verified signature
(:meth:`SigningState.admits_peer`), on other links any accepted frame. The udpout destination is
a peer from the start (the operator configured it, as PX4 streams to its configured remote).
Candidates are bounded: the oldest is forgotten when a new sender appears beyond the limit.
"""

from __future__ import annotations

import logging
import math
from collections import OrderedDict
from collections.abc import Callable
from typing import Any, Final

from pmpc_offboard.link.reader import FrameReader
from pmpc_offboard.link.signing import Check, SigningState
from sim_bridge.mavlink.links import PeerKey
from sim_bridge.mavlink.streams import StreamScheduler

__all__ = ["MAX_CANDIDATES", "Peer", "PeerTable"]

_LOG = logging.getLogger(__name__)

#: Senders a link parses for without having admitted them (spoofed source addresses are cheap).
MAX_CANDIDATES: Final = 64


class Peer:
    """One sender of a link: its receive parser, its packer (sequence, signing) and streams."""

    def __init__(self, key: PeerKey, reader: FrameReader, mav: Any, streams: StreamScheduler,
                 fixed: bool) -> None:
        self.key = key
        self.reader = reader
        #: pymavlink ``MAVLink`` that packs (and signs) what is sent to this peer
        self.mav = mav
        self.streams = streams
        self.fixed = fixed
        self.admitted = fixed
        #: [s] event-loop time of the last accepted frame (admitted) / of any bytes (candidate)
        self.last_rx_wall_s = -math.inf
        self.client_sysid = 0
        self.client_compid = 0


class PeerTable:
    """The peers and candidates of one link (module docstring)."""

    def __init__(
        self,
        name: str,
        signing: SigningState | None,
        make_packer: Callable[[], Any],
        make_streams: Callable[[], StreamScheduler],
        count_drop: Callable[[str], None],
        max_candidates: int = MAX_CANDIDATES,
    ) -> None:
        self.name = name
        self.signing = signing
        self._make_packer = make_packer
        self._make_streams = make_streams
        self._count_drop = count_drop
        self.max_candidates = max_candidates
        #: admitted peers: the only ones anything is sent to
        self.peers: dict[PeerKey, Peer] = {}
        self._candidates: OrderedDict[PeerKey, Peer] = OrderedDict()

    @property
    def candidates(self) -> tuple[PeerKey, ...]:
        """Return the senders not (yet) admitted."""
        return tuple(self._candidates)

    def _new(self, key: PeerKey, fixed: bool) -> Peer:
        reader = FrameReader(self.signing, self._count_drop, f"link {self.name} {key}")
        return Peer(key, reader, self._make_packer(), self._make_streams(), fixed)

    def add_fixed(self, key: PeerKey) -> Peer:
        """Add a peer that exists before it talks (the udpout destination)."""
        peer = self.peers[key] = self._new(key, fixed=True)
        _LOG.info("link %s: peer %s (configured destination)", self.name, key)
        return peer

    def sender(self, key: PeerKey) -> Peer:
        """Return the peer or candidate ``key``, making a new candidate for a new sender."""
        peer = self.peers.get(key) or self._candidates.get(key)
        if peer is None:
            if len(self._candidates) >= self.max_candidates:
                self._candidates.popitem(last=False)
            peer = self._candidates[key] = self._new(key, fixed=False)
        return peer

    def admits(self, check: Check | None) -> bool:
        """Return True if a frame with this signing outcome makes its sender a peer."""
        return self.signing is None or (check is not None and self.signing.admits_peer(check))

    def admit(self, peer: Peer) -> None:
        """Make candidate ``peer`` a peer; its streams start now."""
        if peer.admitted:
            return
        self._candidates.pop(peer.key, None)
        peer.admitted = True
        peer.streams = self._make_streams()
        self.peers[peer.key] = peer
        _LOG.info("link %s: new peer %s", self.name, peer.key)

    def forget(self, key: PeerKey) -> None:
        """Drop peer or candidate ``key`` (a closed TCP connection)."""
        self.peers.pop(key, None)
        self._candidates.pop(key, None)

    def expire(self, now_s: float, timeout_s: float) -> None:
        """Forget non-fixed peers and candidates silent for more than ``timeout_s`` seconds."""
        for table in (self.peers, self._candidates):
            for key, peer in list(table.items()):
                if not peer.fixed and now_s - peer.last_rx_wall_s > timeout_s:
                    del table[key]
                    if peer.admitted:
                        _LOG.info("link %s: peer %s timed out", self.name, key)
