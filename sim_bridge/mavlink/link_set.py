"""The vehicle's links and their peers: open and close, receive, admit, send, impair, count.

Each sender's bytes go through its own keyless parser and, on a signed link, the link's
:class:`pmpc_offboard.link.signing.SigningState` (verify first, then the timestamp, then record).
A sender gets nothing back until one of its frames has passed every check (``mavlink.peers``).
SETUP_SIGNING is obeyed only in a frame whose signature verified, as PX4 does; the key it carries
is used from the next frame on, on every signed link, and is never logged. Impairments delay,
drop or duplicate frames in both directions (``mavlink.impairments``), on the event loop.
"""

from __future__ import annotations

import asyncio
import functools
import logging
from collections import Counter
from collections.abc import Callable, Sequence
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from pmpc_offboard.errors import LinkError
from pmpc_offboard.link.signing import Check, SigningState
from sim_bridge.mavlink.config import LinkConfig
from sim_bridge.mavlink.impairments import Impairment
from sim_bridge.mavlink.links import Link, PeerKey, make_link
from sim_bridge.mavlink.peers import Peer, PeerTable
from sim_bridge.mavlink.status import VehicleStats
from sim_bridge.mavlink.streams import PROFILES, StreamScheduler

__all__ = ["Handler", "LinkSet", "LinkState"]

_LOG = logging.getLogger(__name__)

#: Called with (link, peer, message, signing check) for every message a peer sent.
Handler = Callable[["LinkState", Peer, Any, Check | None], None]


class LinkState:
    """One link of the vehicle: its transport, signing state, peers, impairments and counters."""

    def __init__(
        self,
        index: int,
        config: LinkConfig,
        seed: int,
        new_packer: Callable[[SigningState | None], Any],
        sim_time_s: Callable[[], float],
        count_drop: Callable[[str], None],
    ) -> None:
        self.index = index
        self.config = config
        self.name = config.name or f"link{index}"
        self.link: Link | None = None
        #: one signing state (key, replay timestamps per stream) for the whole link, as PX4 has
        #: per MAVLink channel: a frame replayed from another address is still a replay
        self.signing = SigningState(config.signing) if config.signing is not None else None
        #: admitted peers and candidates; ``peers`` are the admitted ones (telemetry goes there)
        self.table = PeerTable(
            self.name, self.signing, functools.partial(new_packer, self.signing),
            lambda: StreamScheduler(PROFILES[config.profile], sim_time_s()), count_drop,
        )
        self.peers: dict[PeerKey, Peer] = self.table.peers
        self.rx_imp = Impairment(config.rx_impairment, seed * 1000 + 2 * index)
        self.tx_imp = Impairment(config.tx_impairment, seed * 1000 + 2 * index + 1)
        self.opened_wall_s = 0.0
        self.tx_msgs = 0
        self.tx_rate_hz = 0.0
        self._tx_msgs_prev = 0
        #: Messages sent by type, and their measured rate over the last wall second (Hz).
        self.tx_by_type: Counter[str] = Counter()
        self.rates_hz: dict[str, float] = {}
        self._tx_by_type_prev: Counter[str] = Counter()

    def roll_rates(self) -> None:
        """Turn the counts since the last call into rates (called once a wall second)."""
        self.tx_rate_hz = float(self.tx_msgs - self._tx_msgs_prev)
        self._tx_msgs_prev = self.tx_msgs
        sent = self.tx_by_type - self._tx_by_type_prev
        self.rates_hz = {k: float(v) for k, v in sent.items()}
        self._tx_by_type_prev = Counter(self.tx_by_type)


class LinkSet:
    """Every link of one vehicle (sysid/compid), on the running event loop once opened.

    ``handle`` gets each message a peer sent; ``drop(reason, detail)`` counts what is dropped
    (``stats.drops``), ``stats`` also counts what is sent.
    """

    def __init__(
        self,
        configs: Sequence[LinkConfig],
        *,
        seed: int,
        sysid: int,
        compid: int,
        sim_time_s: Callable[[], float],
        stats: VehicleStats,
        handle: Handler,
        drop: Callable[[str, str], None],
    ) -> None:
        self._sysid, self._compid = sysid, compid
        self._stats = stats
        self._handle = handle
        self._drop = drop
        self.links = [
            LinkState(i, lc, seed, self._packer, sim_time_s, lambda reason: drop(reason, ""))
            for i, lc in enumerate(configs)
        ]
        self._timers: set[asyncio.TimerHandle] = set()

    def __iter__(self) -> Any:
        return iter(self.links)

    def __getitem__(self, index: int) -> LinkState:
        return self.links[index]

    # ------------------------------------------------------------------ lifecycle
    async def open(self) -> None:
        """Open every link (fixed peers become peers); LinkError closes those already open."""
        opened: list[Link] = []
        loop = asyncio.get_running_loop()
        try:
            for ls in self.links:
                ls.link = make_link(
                    ls.config.parsed,
                    functools.partial(self.receive, ls),
                    functools.partial(self._peer_gone, ls),
                )
                await ls.link.open()
                opened.append(ls.link)
                ls.opened_wall_s = loop.time()
                for key in ls.link.fixed_peers:
                    ls.table.add_fixed(key)
        except LinkError:
            for link in opened:
                await link.close()
            raise

    async def close(self) -> None:
        """Cancel pending impaired sends and close every link."""
        for h in self._timers:
            h.cancel()
        self._timers.clear()
        for ls in self.links:
            if ls.link is not None:
                await ls.link.close()

    def housekeeping(self, now_wall_s: float, peer_timeout_s: float) -> None:
        """Update the per-link rates and forget peers silent for ``peer_timeout_s`` (wall)."""
        for ls in self.links:
            ls.roll_rates()
            ls.table.expire(now_wall_s, peer_timeout_s)

    # ------------------------------------------------------------------ sending
    def send(self, ls: LinkState, peer: Peer, msg: Any) -> None:
        """Pack ``msg`` for ``peer`` (its sequence, its signing) and send it, impaired or not."""
        try:
            data = bytes(msg.pack(peer.mav))
        except Exception:  # a struct error here is a bug in an encoder: log, keep flying
            _LOG.exception("cannot pack %s", msg.get_type())
            return
        peer.mav.seq = (peer.mav.seq + 1) % 256
        self._stats.tx[msg.get_type()] += 1
        ls.tx_msgs += 1
        ls.tx_by_type[msg.get_type()] += 1
        link = ls.link
        if link is None:
            return
        if not ls.tx_imp.config.active:
            link.send(peer.key, data)
            return
        loop = asyncio.get_running_loop()
        for delay in ls.tx_imp.delays(loop.time() - ls.opened_wall_s):
            if delay <= 0.0:
                link.send(peer.key, data)
            else:
                self._later(delay, link.send, peer.key, data)

    def send_all(self, ls: LinkState, msg: Any) -> None:
        """Send ``msg`` to every peer of one link."""
        for peer in list(ls.peers.values()):
            self.send(ls, peer, msg)

    def broadcast(self, msg: Any) -> None:
        """Send ``msg`` to every peer of every link."""
        for ls in self.links:
            for peer in ls.peers.values():
                self.send(ls, peer, msg)

    def _later(self, delay_s: float, fn: Callable[..., None], *args: Any) -> None:
        loop = asyncio.get_running_loop()
        holder: list[asyncio.TimerHandle] = []

        def run() -> None:
            self._timers.discard(holder[0])
            fn(*args)

        handle = loop.call_later(delay_s, run)
        holder.append(handle)
        self._timers.add(handle)

    def _packer(self, signing: SigningState | None) -> Any:
        """Return a pymavlink MAVLink that packs (and signs) as this autopilot, for one peer."""
        mav = mavlink.MAVLink(None, srcSystem=self._sysid, srcComponent=self._compid)
        if signing is not None:
            signing.attach(mav)
        return mav

    # ------------------------------------------------------------------ receiving
    def _peer_gone(self, ls: LinkState, key: PeerKey) -> None:
        ls.table.forget(key)

    def receive(self, ls: LinkState, key: PeerKey, data: bytes) -> None:
        """Take ``data`` from ``key`` on ``ls``: impairments, then parse, check, admit, handle."""
        if not ls.rx_imp.config.active:
            self._process(ls, key, data)
            return
        loop = asyncio.get_running_loop()
        delays = ls.rx_imp.delays(loop.time() - ls.opened_wall_s)
        if not delays:
            self._stats.drops["rx_impairment"] += 1
        for delay in delays:
            if delay <= 0.0:
                self._process(ls, key, data)
            else:
                self._later(delay, self._process, ls, key, data)

    def _process(self, ls: LinkState, key: PeerKey, data: bytes) -> None:
        table = ls.table
        peer = table.sender(key)
        now = asyncio.get_running_loop().time()
        if not peer.admitted:
            peer.last_rx_wall_s = now
        # checked one by one as handled: a SETUP_SIGNING's key applies to the very next frame
        for msg, check in peer.reader.read(data, datagram=key[0] != "tcp"):
            if not peer.admitted:
                if not table.admits(check):
                    self._drop("not_a_peer", msg.get_type())
                    continue
                table.admit(peer)
            peer.last_rx_wall_s = now
            try:
                self._handle(ls, peer, msg, check)
            except Exception:
                _LOG.exception("link %s: handling %s failed", ls.name, msg.get_type())
                self._stats.drops["handler_error"] += 1

    def setup_signing(
        self, ls: LinkState, peer: Peer, msg: Any, check: Check | None, for_me: bool
    ) -> None:
        """Install the key of a SETUP_SIGNING whose own signature verified (as PX4 does).

        ``for_me``: the message targets this vehicle. A blank key (PX4: signing off) is
        refused, so a strict link stays strict.
        """
        if ls.signing is None or check is not Check.SIGNED:
            self._drop("untrusted_setup_signing", f"from {peer.key} on link {ls.name}")
            return
        if not for_me:
            self._drop("wrong_target", "SETUP_SIGNING")
            return
        key = bytes(msg.secret_key)
        timestamp = int(msg.initial_timestamp)
        if key == bytes(32) and timestamp == 0:
            self._drop("setup_signing_refused", f"blank key from {peer.key}: signing stays on")
            return
        for other in self.links:  # one key for the vehicle, as PX4 keeps one for its links
            if other.signing is not None:
                other.signing.install_key(key, timestamp)
        _LOG.info("link %s: signing key replaced by SETUP_SIGNING from %s", ls.name, peer.key)
