"""PX4's MAVLink mission manager as a pure, steppable state machine (one per MAVLink link).

Mirrors ``mavlink_mission.cpp``: states IDLE / SENDLIST (download) / GETLIST (upload), one
transfer partner (sysid, compid), item requests in float (MISSION_REQUEST) or int
(MISSION_REQUEST_INT) mode — PX4 starts in float mode and switches on the first *_INT message or
on a MISSION_ACK UNSUPPORTED from the partner —, a lost request re-sent every
``RETRY_TIMEOUT_S`` and a transfer abandoned after ``PROTOCOL_TIMEOUT_S`` without a message from
the partner (no ACK then, as PX4). Uploads fill a scratch list and commit it to the
:class:`~sim_bridge.core.mission_store.MissionStore` only when complete, so a rejected or abandoned
upload leaves the previous list in force. One upload at a time across all links
(:class:`TransferLock`, PX4's ``_transfer_in_progress``).

Every ``on_*`` method takes the time (s, any monotonic clock; the vehicle passes simulation time)
and returns the messages to send as plain :class:`Out` records; the MAVLink encoding is the edge's
(``sim_bridge.mavlink.mission_link``). :class:`ProgressReporter` is PX4's MISSION_CURRENT /
MISSION_ITEM_REACHED timing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum
from typing import Final

from sim_bridge.core.mission_store import (
    FENCE_COMMANDS,
    MAX_COUNT,
    Cmd,
    MissionItem,
    MissionResult,
    MissionStore,
    MissionType,
    WireItem,
    item_crc,
    parse_item,
)

#: [s] MAVLINK_MISSION_RETRY_TIMEOUT_DEFAULT: a request unanswered this long is sent again.
RETRY_TIMEOUT_S: Final = 0.25
#: [s] MAVLINK_MISSION_PROTOCOL_TIMEOUT_DEFAULT: a transfer silent this long is abandoned.
PROTOCOL_TIMEOUT_S: Final = 5.0
#: [s] MISSION_CURRENT is also sent at this period, ITEM_REACHED repeated up to 10 times.
SLOW_PERIOD_S: Final = 1.0
REACHED_REPEATS: Final = 10

Partner = tuple[int, int]


class State(Enum):
    """MAVLINK_WPM_STATES."""

    IDLE = "idle"
    SENDLIST = "sendlist"
    GETLIST = "getlist"


@dataclass(frozen=True)
class Out:
    """One message to send. ``kind``: count, request, item, ack, statustext, current, reached."""

    kind: str
    #: (sysid, compid) it is addressed to; (0, 0) = every peer of the link.
    to: Partner = (0, 0)
    mission_type: int = 0
    seq: int = 0
    count: int = 0
    result: int = 0
    int_mode: bool = False
    item: MissionItem | None = None
    current: bool = False
    text: str = ""
    #: MAV_SEVERITY of a statustext (2 critical, 6 info).
    severity: int = 2
    mission_state: int = 0


class TransferLock:
    """Set while an upload runs on any link (PX4's static ``_transfer_in_progress``)."""

    def __init__(self) -> None:
        self.holder: object | None = None

    @property
    def busy(self) -> bool:
        """Return True while some link uploads."""
        return self.holder is not None


def _critical(text: str) -> Out:
    return Out("statustext", text=text, severity=2)


class MissionTransfer:
    """One link's mission manager over a shared store and lock (see module docstring)."""

    def __init__(self, store: MissionStore, lock: TransferLock) -> None:
        self.store = store
        self.lock = lock
        self.state = State.IDLE
        #: MAV_MISSION_TYPE of the transfer (an int: PX4 echoes unknown types back in its ACK)
        self.mission_type: int = int(MissionType.MISSION)
        self.int_mode = False
        self.partner: Partner = (0, 0)
        self._seq = 0
        self._count = 0
        self._items: list[MissionItem] = []
        self._crc = 0
        self._current = -1
        self._t_recv = 0.0
        self._t_sent = 0.0
        self._active_timers = False

    # ------------------------------------------------------------------ helpers
    def _ack(self, to: Partner, result: MissionResult | int) -> Out:
        return Out("ack", to=to, mission_type=self.mission_type, result=int(result))

    def _known(self) -> MissionType | None:
        return MissionType(self.mission_type) if self.mission_type in MAX_COUNT else None

    def _type_count(self) -> int:
        known = self._known()
        return 0 if known is None else self.store.count(known)

    def _request(self, t: float) -> Out:
        self._t_sent = t
        self._active_timers = True
        return Out("request", to=self.partner, mission_type=int(self.mission_type),
                   seq=self._seq, int_mode=self.int_mode)

    def _idle(self) -> None:
        # the upload lock goes with the state, however an upload ends (in PX4 a download request
        # that interrupts an upload leaves the flag set and blocks every later upload)
        self.state = State.IDLE
        self._release()

    def _release(self) -> None:
        if self.lock.holder is self:
            self.lock.holder = None

    def _touch(self, t: float) -> None:
        self._t_recv = t
        self._active_timers = True

    # ------------------------------------------------------------------ upload
    def on_count(self, t: float, sender: Partner, count: int, mission_type: int) -> list[Out]:
        """Handle MISSION_COUNT: start (or restart) an upload of ``count`` items."""
        if self.state is State.IDLE:
            self._touch(t)
            if self.lock.busy:  # another link uploads
                return [self._ack(sender, MissionResult.ERROR)]
            self.lock.holder = self
            self.partner = sender
            self.mission_type = int(mission_type)
            self._crc = 0
            known = self._known()
            if known is None or count > MAX_COUNT[known]:  # an unknown type stores nothing
                self._release()
                return [self._ack(sender, MissionResult.NO_SPACE)]
            if count == 0:
                self.store.clear(known)
                self._release()
                return [self._ack(sender, MissionResult.ACCEPTED)]
            self.state = State.GETLIST
            self._seq, self._count = 0, int(count)
            self._items, self._current = [], -1
            return [self._request(t)]
        if self.state is State.GETLIST:
            self._touch(t)
            if sender != self.partner:
                return [self._ack(sender, MissionResult.ERROR)]
            if self._seq == 0:  # our first request was lost: ask again
                return [self._request(t)]
            return [_critical("WPM: REJ. CMD: Busy"), self._ack(self.partner, MissionResult.ERROR)]
        return [_critical("WPM: IGN MISSION_COUNT: Busy"), self._ack(sender, MissionResult.ERROR)]

    def on_item(self, t: float, sender: Partner, w: WireItem, int_msg: bool) -> list[Out]:
        """Handle MISSION_ITEM (``int_msg`` False) or MISSION_ITEM_INT (True)."""
        self.int_mode = int_msg
        if sender != self.partner:
            return [_critical("REJ. MIS ITEM: partner id mismatch")]
        if int(w.mission_type) != int(self.mission_type):
            return [self._ack(self.partner, MissionResult.ERROR)]
        if self.state is State.IDLE:
            if self._seq == w.seq + 1:  # our final ACK was lost and the last item came again
                return [self._ack(self.partner, MissionResult.ACCEPTED)]
            return [_critical("IGN MISSION_ITEM: No transfer"),
                    self._ack(self.partner, MissionResult.ERROR)]
        if self.state is not State.GETLIST:
            return [_critical("IGN MISSION_ITEM: Busy"),
                    self._ack(self.partner, MissionResult.ERROR)]
        self._touch(t)
        if w.seq != self._seq:
            return []  # not the one we asked for: ignored, our retry asks again
        result, item = parse_item(w, self.int_mode)
        if result is not MissionResult.ACCEPTED or item is None:
            self._idle()
            self._release()
            return [_critical("IGN MISSION_ITEM: Invalid item"), self._ack(self.partner, result)]
        self._crc = item_crc(w, self.int_mode, self._crc)
        if not self._acceptable(item):
            self._idle()
            self._release()
            return [self._ack(self.partner, MissionResult.ERROR)]
        self._items.append(item)
        if w.current:
            self._current = int(w.seq)
        self._seq = int(w.seq) + 1
        if self._seq < self._count:
            return [self._request(t)]
        # complete: commit in one step (an identical mission is left as it is, as PX4 does)
        known = MissionType(self.mission_type)
        if self._crc != self.store.crc(known) or len(self._items) != self.store.count(known):
            self.store.commit(known, self._items, self._crc, self._current)
        self._idle()
        self._release()
        return [self._ack(self.partner, MissionResult.ACCEPTED)]

    def _acceptable(self, item: MissionItem) -> bool:
        """Apply PX4's per-type checks on a parsed item."""
        if self.mission_type == MissionType.MISSION:
            return item.command not in FENCE_COMMANDS and item.command != Cmd.NAV_RALLY_POINT
        if self.mission_type == MissionType.FENCE and item.command in (
            Cmd.NAV_FENCE_POLYGON_VERTEX_INCLUSION, Cmd.NAV_FENCE_POLYGON_VERTEX_EXCLUSION
        ):
            n = item.params[0]
            return math.isfinite(n) and round(n) >= 3  # PX4: "Fence: too few vertices"
        return True

    # ------------------------------------------------------------------ download
    def on_request_list(self, t: float, sender: Partner, mission_type: int) -> list[Out]:
        """Handle MISSION_REQUEST_LIST: answer MISSION_COUNT and serve the items."""
        if self._seq == self._type_count():
            self._idle()  # all sent before and the ACK never came: a new download may start
        if self.state is State.IDLE or (
            self.state is State.SENDLIST and int(self.mission_type) == int(mission_type)
            and sender == self.partner
        ):
            self._touch(t)
            self.state = State.SENDLIST
            self.mission_type = int(mission_type)
            self._seq = 0
            self._count = self._type_count()
            self.partner = sender
            return [Out("count", to=sender, mission_type=int(mission_type), count=self._count)]
        return [Out("statustext", text="Mission download request ignored, already active",
                    severity=6)]

    def on_request(self, t: float, sender: Partner, seq: int, mission_type: int,
                   int_msg: bool) -> list[Out]:
        """Handle MISSION_REQUEST (``int_msg`` False) or MISSION_REQUEST_INT (True)."""
        self.int_mode = int_msg
        if sender != self.partner:
            return [_critical("WPM: REJ. CMD: partner id mismatch")]
        if self.state is State.IDLE:
            return []  # silently ignored (buggy OSDs), as PX4
        if self.state is not State.SENDLIST:
            return [_critical("WPM: REJ. CMD: Busy")]
        if int(mission_type) != int(self.mission_type):
            return []
        self._touch(t)
        if seq == self._seq and self._seq < self._count:
            self._seq += 1
        elif seq != self._seq - 1:
            self._idle()
            return [self._ack(self.partner, MissionResult.ERROR),
                    _critical("WPM: REJ. CMD: Req. WP was unexpected")]
        known = self._known()
        items = () if known is None else self.store.items(known)
        if 0 <= seq < len(items):
            return [Out("item", to=self.partner, mission_type=int(self.mission_type), seq=seq,
                        item=items[seq], int_mode=self.int_mode,
                        current=(known is MissionType.MISSION
                                 and seq == self.store.current_seq))]
        self._idle()
        return [self._ack(self.partner, MissionResult.ERROR),
                _critical("WPM: REJ. CMD: Req. WP was unexpected")]

    def on_ack(self, t: float, sender: Partner, result: int, mission_type: int) -> list[Out]:
        """Handle MISSION_ACK from the partner (end of a download, or an upload refusal)."""
        if sender != self.partner:
            return [_critical("REJ. WP CMD: partner id mismatch")]
        if self.state is State.SENDLIST and int(mission_type) == int(self.mission_type):
            self._touch(t)
            self._idle()
            return []
        if self.state is State.GETLIST:
            if result == MissionResult.UNSUPPORTED:  # the partner wants the other item type
                self.int_mode = not self.int_mode
                return [self._request(t)]
            if result == MissionResult.OPERATION_CANCELLED:
                self._idle()
                self._release()
        return []

    # ------------------------------------------------------------------ other commands
    def on_clear_all(self, t: float, sender: Partner, mission_type: int) -> list[Out]:
        """Handle MISSION_CLEAR_ALL (one type, or all three with MAV_MISSION_TYPE_ALL)."""
        if self.state is not State.IDLE:
            return [_critical("WPM: IGN CLEAR CMD: Busy")]
        self._touch(t)
        self.mission_type = int(mission_type)
        if self.mission_type in MAX_COUNT or self.mission_type == MissionType.ALL:
            self.store.clear(MissionType(self.mission_type))
        return [self._ack(sender, MissionResult.ACCEPTED)]

    def on_set_current(self, t: float, sender: Partner, seq: int) -> list[Out]:
        """Handle MISSION_SET_CURRENT (answered by the next MISSION_CURRENT, not an ACK)."""
        if self.state is not State.IDLE:
            return [_critical("WPM: IGN WP CURR CMD: Busy")]
        self._touch(t)
        if not self.store.set_current(int(seq)):
            return [_critical("WPM: WP CURR CMD: Not in list")]
        return []

    # ------------------------------------------------------------------ timers
    def tick(self, t: float) -> list[Out]:
        """Run the retry and timeout timers at time ``t`` (call often, e.g. every loop)."""
        if not self._active_timers:
            return []
        # the timeout is checked first (PX4 checks the retry first, which is the same at its
        # loop rate but would never time out when ticked less often than the retry period)
        if self.state is not State.IDLE and t - self._t_recv > PROTOCOL_TIMEOUT_S:
            self._idle()
            self._release()
            return [_critical("Operation timeout")]
        if self.state is State.GETLIST and t - self._t_sent > RETRY_TIMEOUT_S:
            return [self._request(t)]
        if self.state is State.IDLE:
            self._active_timers = False
        return []


@dataclass(frozen=True)
class Progress:
    """What the executor reports (PX4's ``mission_result``)."""

    seq_current: int
    seq_total: int
    #: last item reached, -1 if none since the mission (re)started
    seq_reached: int
    #: MISSION_STATE: 0 unknown, 2 not started, 3 active, 4 paused, 5 complete
    mission_state: int
    #: every item reached since start, in order, with the running count of the first one
    #: (the executor may reach several between two reports: each gets its ITEM_REACHED)
    reached_log: tuple[int, ...] = ()
    reached_log_start: int = 0


class ProgressReporter:
    """MISSION_CURRENT / MISSION_ITEM_REACHED as PX4 sends them on one link.

    On a change: MISSION_CURRENT when the current item changes (inside the list), ITEM_REACHED
    when a new item is reached. Otherwise every ``SLOW_PERIOD_S``: MISSION_CURRENT (total 65535
    without a mission), and the last ITEM_REACHED again, at most ``REACHED_REPEATS`` times.
    """

    def __init__(self) -> None:
        self._last: Progress | None = None
        self._current = 0
        self._reached = -1
        self._repeats = 0
        self._t_slow = -math.inf
        self._log_seen = 0

    def _current_msg(self, p: Progress) -> Out:
        total = p.seq_total if p.seq_total > 0 else 65535
        return Out("current", seq=self._current, count=total, mission_state=p.mission_state)

    def tick(self, t: float, p: Progress) -> list[Out]:
        """Return what is due at time ``t`` for progress ``p``."""
        out: list[Out] = []
        if p != self._last:
            self._last = p
            if p.seq_current != self._current:
                self._current = p.seq_current
                if p.seq_total > 0 and p.seq_current < p.seq_total:
                    out.append(self._current_msg(p))
            new = p.reached_log[max(0, self._log_seen - p.reached_log_start):]
            self._log_seen = p.reached_log_start + len(p.reached_log)
            if p.seq_total > 0:
                out += [Out("reached", seq=seq) for seq in new if seq != self._reached
                        or len(new) > 1]
            if p.seq_reached != self._reached:
                self._reached = p.seq_reached
                self._repeats = 0
                if p.seq_total > 0 and self._reached >= 0 and not new:
                    out.append(Out("reached", seq=self._reached))
            return out
        if t - self._t_slow >= SLOW_PERIOD_S:
            self._t_slow = t
            out.append(self._current_msg(p))
            if p.seq_total > 0 and self._reached >= 0 and self._repeats < REACHED_REPEATS:
                out.append(Out("reached", seq=self._reached))
                self._repeats += 1
        return out


__all__ = [
    "PROTOCOL_TIMEOUT_S",
    "RETRY_TIMEOUT_S",
    "MissionTransfer",
    "Out",
    "Progress",
    "ProgressReporter",
    "State",
    "TransferLock",
]
