"""The mission protocol's MAVLink edge: decode, route to one state machine per link, encode.

The vehicle (``mavlink.vehicle``) hands every MISSION_* message here with the link it came on
and the peer that sent it; :class:`MissionLink` checks the target as PX4 does (system = ours,
component = ours, MAV_COMP_ID_MISSIONPLANNER 190 or 0 — a broadcast system id is not accepted),
turns it into the plain values of ``sim_bridge.core.mission_transfer`` and encodes what comes back.
:meth:`MissionLink.tick` runs the retry/timeout timers and PX4's MISSION_CURRENT /
MISSION_ITEM_REACHED reporting on every link. Peers are opaque handles of the vehicle.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any, Final

from sim_bridge.core.mission_store import MissionStore, WireItem, wire_fields
from sim_bridge.core.mission_transfer import (
    MissionTransfer,
    Out,
    Partner,
    Progress,
    ProgressReporter,
    TransferLock,
)

#: MAV_COMP_ID_MISSIONPLANNER: PX4 also accepts mission messages addressed to it.
_COMP_MISSIONPLANNER: Final = 190

#: (link index, peer or None for every peer of the link, message) to send.
Send = tuple[int, Any, Any]


@dataclass
class _PerLink:
    transfer: MissionTransfer
    reporter: ProgressReporter = field(default_factory=ProgressReporter)
    #: the peer each (sysid, compid) partner last sent from: where its answers go
    peers: dict[Partner, Any] = field(default_factory=dict)


class MissionLink:
    """Mission, fence and rally transfers of every link over one store (see module docstring)."""

    MESSAGES: Final = frozenset({
        "MISSION_COUNT", "MISSION_ITEM", "MISSION_ITEM_INT", "MISSION_REQUEST",
        "MISSION_REQUEST_INT", "MISSION_REQUEST_LIST", "MISSION_ACK", "MISSION_CLEAR_ALL",
        "MISSION_SET_CURRENT",
    })

    def __init__(self, mav: Any, sysid: int, compid: int, store: MissionStore,
                 progress: Callable[[], Progress], statustext: Callable[[int, str], Any]) -> None:
        self._mav = mav
        self._sysid = sysid
        self._compid = compid
        self.store = store
        self._progress = progress
        self._statustext = statustext
        self._lock = TransferLock()
        self._links: dict[int, _PerLink] = {}

    def _link(self, index: int) -> _PerLink:
        pl = self._links.get(index)
        if pl is None:
            pl = self._links[index] = _PerLink(MissionTransfer(self.store, self._lock))
        return pl

    def transfer(self, index: int) -> MissionTransfer:
        """Return the state machine of link ``index`` (for tests and status)."""
        return self._link(index).transfer

    def targets_me(self, msg: Any) -> bool:
        """Return True if a mission message is addressed to this vehicle (PX4's check)."""
        return int(msg.target_system) == self._sysid and int(msg.target_component) in (
            self._compid, _COMP_MISSIONPLANNER, 0)

    def handle(self, t_s: float, index: int, peer: Any, msg: Any) -> list[Send] | None:
        """Process one mission message; return what to send (None: not addressed to us)."""
        if not self.targets_me(msg):
            return None
        pl = self._link(index)
        sender: Partner = (int(msg.get_srcSystem()), int(msg.get_srcComponent()))
        pl.peers[sender] = peer
        tr = pl.transfer
        kind = msg.get_type()
        mtype = int(getattr(msg, "mission_type", 0))
        if kind == "MISSION_COUNT":
            outs = tr.on_count(t_s, sender, int(msg.count), mtype)
        elif kind in ("MISSION_ITEM", "MISSION_ITEM_INT"):
            w = WireItem(int(msg.seq), int(msg.frame), int(msg.command), int(msg.current),
                         int(msg.autocontinue), float(msg.param1), float(msg.param2),
                         float(msg.param3), float(msg.param4), msg.x, msg.y, float(msg.z), mtype)
            outs = tr.on_item(t_s, sender, w, kind == "MISSION_ITEM_INT")
        elif kind in ("MISSION_REQUEST", "MISSION_REQUEST_INT"):
            outs = tr.on_request(t_s, sender, int(msg.seq), mtype, kind == "MISSION_REQUEST_INT")
        elif kind == "MISSION_REQUEST_LIST":
            outs = tr.on_request_list(t_s, sender, mtype)
        elif kind == "MISSION_ACK":
            outs = tr.on_ack(t_s, sender, int(msg.type), mtype)
        elif kind == "MISSION_CLEAR_ALL":
            outs = tr.on_clear_all(t_s, sender, mtype)
        else:  # MISSION_SET_CURRENT
            outs = tr.on_set_current(t_s, sender, int(msg.seq))
        return self._encode(index, pl, outs)

    def tick(self, t_s: float, indices: Iterable[int]) -> list[Send]:
        """Run every link's timers and progress reports at time ``t_s``."""
        progress = self._progress()
        sends: list[Send] = []
        for index in indices:
            pl = self._link(index)
            sends += self._encode(index, pl, pl.transfer.tick(t_s))
            sends += self._encode(index, pl, pl.reporter.tick(t_s, progress))
        return sends

    # ------------------------------------------------------------------ encoding
    def _encode(self, index: int, pl: _PerLink, outs: list[Out]) -> list[Send]:
        sends: list[Send] = []
        for o in outs:
            msg = self._message(o)
            peer = None if o.to == (0, 0) else pl.peers.get(o.to)
            if o.to != (0, 0) and peer is None:
                continue  # never heard from that partner on this link
            sends.append((index, peer, msg))
        return sends

    def _message(self, o: Out) -> Any:
        m = self._mav
        ts, tc = o.to
        if o.kind == "count":
            return m.mission_count_encode(ts, tc, o.count, o.mission_type)
        if o.kind == "request":
            enc = m.mission_request_int_encode if o.int_mode else m.mission_request_encode
            return enc(ts, tc, o.seq, o.mission_type)
        if o.kind == "item":
            it = o.item
            assert it is not None
            frame, x, y = wire_fields(it, o.int_mode)
            enc = m.mission_item_int_encode if o.int_mode else m.mission_item_encode
            p1, p2, p3, p4 = it.params
            return enc(ts, tc, o.seq, int(frame), it.command, int(o.current),
                       int(it.autocontinue), p1, p2, p3, p4, x, y, it.z, o.mission_type)
        if o.kind == "ack":
            return m.mission_ack_encode(ts, tc, o.result, o.mission_type)
        if o.kind == "current":
            return m.mission_current_encode(o.seq, o.count, o.mission_state, 0)
        if o.kind == "reached":
            return m.mission_item_reached_encode(o.seq)
        return self._statustext(o.severity, o.text)


__all__ = ["MissionLink", "Send"]
