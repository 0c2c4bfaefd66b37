"""The mission executor (PX4's navigator: Mission, MissionBlock, geofence checks), pure.

Stepped by the autopilot at its commander rate (``Autopilot.attach_navigator``); reads the
:class:`~sim_bridge.core.mission_store.MissionStore` the MAVLink mission protocol fills. In
AUTO.MISSION it flies the current item as PX4 does for a multicopter:

- **take-off** (NAV_TAKEOFF): climb at the current position to the item's height, at least
  MIS_TAKEOFF_ALT above home; reached when the altitude is within NAV_MC_ALT_RAD (half the take-off
  height if that is smaller). Started on the ground with another position item current, the same
  climb comes first (PX4's climb work item) and is not reported as reached;
- **waypoints** (NAV_WAYPOINT, NAV_LOITER_TIME, NAV_LOITER_UNLIM, NAV_LOITER_TO_ALT): a straight
  leg at the cruise speed (MPC_XY_CRUISE, or the DO_CHANGE_SPEED ground speed, at most
  MPC_XY_VEL_MAX), braking to stop at the item; reached inside the acceptance radius (param2 if
  > 0, else NAV_ACC_RAD) and NAV_MC_ALT_RAD vertically, then the heading is awaited when the item
  gives one (param4, within MIS_YAW_ERR; MIS_YAW_TMT >= 0 gives up after that long unless the
  heading is forced), then the hold time (param1 of waypoints and loiter-time items). Without a
  heading the nose points along the leg (MPC_YAW_MODE 0). A loiter-unlimited item is never left;
- **land** (NAV_LAND): fly to the item at the current height if it is farther than the acceptance
  radius, then descend; reached once landed (the commander disarms after COM_DISARM_LAND);
- **return** (NAV_RETURN_TO_LAUNCH): the commander switches to AUTO.RTL; **delay** (NAV_DELAY,
  CONDITION_DELAY): hold for param1 s; **DO_JUMP**: jump to param1 param2 times;
  **DO_CHANGE_SPEED**: param2 > 0 sets the cruise speed, otherwise restores the default; other
  commands pass at once;
- at the end: "Mission finished, loitering" (hold the last setpoint) or "..., landed" (idle).
  An item without autocontinue is held once reached.

Entering AUTO.MISSION needs a valid mission (every position item finite and inside the geofence).
A mission that had finished restarts from its first item when re-entered after a disarm.
The geofence (``sim_bridge.core.geofence``) is checked in every mode while armed; a breach makes the
commander carry out GF_ACTION. Status texts PX4 would send are queued for the MAVLink edge
(:meth:`Navigator.pop_events`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, Final

from pmpc_offboard.geodesy import LocalFrame
from sim_bridge.core.autopilot.modes import FlightMode
from sim_bridge.core.autopilot.navigator_hooks import (
    NavInput,
    NavOutput,
    NavRequest,
    NavSetpoint,
    SetpointKind,
)
from sim_bridge.core.geofence import (
    BreachMonitor,
    FenceLimits,
    GeofenceAction,
    inside_fence,
    zones_from_items,
)
from sim_bridge.core.mission_store import (
    POSITION_COMMANDS,
    Cmd,
    MissionItem,
    MissionStore,
    MissionType,
)
from sim_bridge.core.mission_transfer import Progress
from sim_bridge.core.navigator_params import NavigatorParams

#: [m/s²] acceleration of the leg's speed profile (below PX4's MPC_ACC_HOR 3, which PX4 reaches
#: through a jerk-limited generator this simple profile does not have).
_ACC_HOR_M_S2: Final = 1.5
#: [s], [m] how far ahead of the vehicle the moving setpoint may be: _LEAD_S·speed + _LEAD_M.
_LEAD_S: Final = 0.3
_LEAD_M: Final = 0.3
#: [m] beyond this horizontal distance to the target the nose points along the leg.
_YAW_ALONG_MIN_M: Final = 1.0
_DEG: Final = math.pi / 180.0

# MAV_SEVERITY
_CRITICAL: Final = 2
_WARNING: Final = 4
_INFO: Final = 6

# MISSION_STATE
_UNKNOWN, _NOT_STARTED, _ACTIVE, _PAUSED, _COMPLETE = 0, 2, 3, 4, 5

_GF_MODES: Final = {
    GeofenceAction.HOLD: FlightMode.AUTO_LOITER,
    GeofenceAction.RETURN: FlightMode.AUTO_RTL,
    GeofenceAction.LAND: FlightMode.AUTO_LAND,
}
_V = tuple[float, float, float]


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


class Navigator:
    """Executes the stored mission in AUTO.MISSION and watches the geofence (module docstring)."""

    def __init__(self, store: MissionStore, frame: LocalFrame,
                 params: NavigatorParams | None = None) -> None:
        self.store = store
        self.frame = frame
        self.params = params if params is not None else NavigatorParams()
        self.fence = BreachMonitor()
        self._events: list[tuple[int, str]] = []
        self._home: _V | None = None
        self._pos: _V | None = None
        self._flying = False
        self._fence_dirty = True
        self._valid = False
        self._valid_for: tuple[Any, ...] | None = None
        self._active = False
        self._mode = FlightMode.POSCTL
        self._finished = False
        self._activated_once = False
        self._disarmed_inactive = False
        self._seq_reached = -1
        #: the last items reached, in order; ``_log_start`` counts those dropped before them
        self._reached_log: list[int] = []
        self._log_start = 0
        self._jumps: dict[int, int] = {}
        self._cruise_m_s: float | None = None
        self._reset_item()
        self._sp: NavSetpoint | None = None
        self._last_wp: _V | None = None
        self._yaw_sp = 0.0
        store.observe(self._on_store)

    # ------------------------------------------------------------------ parameters, events
    def set_param(self, name: str, value: float | int) -> None:
        """Set one parameter (ConfigError if unknown or invalid)."""
        self.params = self.params.with_param(name, value)

    def pop_events(self) -> list[tuple[int, str]]:
        """Return and forget the (MAV_SEVERITY, text) status messages queued since last call."""
        out, self._events = self._events, []
        return out

    def _say(self, severity: int, text: str) -> None:
        self._events.append((severity, text))

    def _on_store(self, mission_type: MissionType) -> None:
        if mission_type is MissionType.FENCE:
            self._fence_dirty = True
        self._valid_for = None
        if mission_type is MissionType.MISSION and self._active:
            self._begin_item(self.store.current_seq, new_mission=True)

    # ------------------------------------------------------------------ status
    @property
    def items(self) -> tuple[MissionItem, ...]:
        """Return the stored mission."""
        return self.store.items(MissionType.MISSION)

    def mission_available(self) -> bool:
        """Return True if the stored mission is valid (non-empty, feasible)."""
        self._refresh()
        return self._valid

    def progress(self) -> Progress:
        """Return PX4's mission result: current, total, last reached, MISSION_STATE."""
        self._refresh()
        total = len(self.items)
        if not self._valid or total == 0:
            state = _UNKNOWN
        elif self._seq_reached < 0:
            state = _NOT_STARTED
        elif self._finished:
            state = _COMPLETE
        elif self._mode is FlightMode.AUTO_MISSION:
            state = _ACTIVE
        elif self._mode is FlightMode.AUTO_LOITER:
            state = _PAUSED
        else:
            state = _UNKNOWN
        return Progress(self.store.current_seq, total, self._seq_reached, state,
                        tuple(self._reached_log), self._log_start)

    @property
    def geofence_present(self) -> bool:
        """Return True when a geofence is in force (zones or distance limits)."""
        self._refresh()
        p = self.params
        return self.fence.present or p.GF_MAX_HOR_DIST > 0.0 or p.GF_MAX_VER_DIST > 0.0

    # ------------------------------------------------------------------ geometry
    def item_ned(self, item: MissionItem) -> _V:
        """Return [m] the local NED position of a position item (relative altitudes from home)."""
        n, e, _ = self.frame.ned_from_geodetic(item.x, item.y, self.frame.alt_m)
        if item.relative_alt:
            home_d = self._home[2] if self._home is not None else 0.0
            return n, e, home_d - item.z
        return n, e, self.frame.alt_m - item.z

    def _refresh(self) -> None:
        """Rebuild the fence and the mission's validity when their inputs changed."""
        if self._fence_dirty:
            self._fence_dirty = False
            zones, problems = zones_from_items(self.store.items(MissionType.FENCE), self.frame)
            for text in problems:
                self._say(_WARNING, text)
            flying = self._flying and self.params.GF_ACTION != GeofenceAction.NONE
            for text in self.fence.load(zones, self._home, self._pos, flying):
                self._say(_CRITICAL, text)
        p = self.params
        key = (self.store.crc(MissionType.MISSION), len(self.items),
               tuple(self.fence.zones), self._home, p.GF_MAX_HOR_DIST, p.GF_MAX_VER_DIST)
        if self._valid_for != key:
            self._valid_for = key
            self._valid = self._feasible()

    def _feasible(self) -> bool:
        items = self.items
        if not items:
            return False
        limits = FenceLimits(self.params.GF_MAX_HOR_DIST, self.params.GF_MAX_VER_DIST)
        for i, it in enumerate(items):
            if it.command in POSITION_COMMANDS and it.has_position:
                p = self.item_ned(it)
                if not all(math.isfinite(c) for c in p):
                    self._say(_CRITICAL, f"Mission rejected: item {i} has no finite position")
                    return False
                if not inside_fence(p, self.fence.zones, self._home, limits):
                    self._say(_CRITICAL, f"Geofence violation for waypoint {i}")
                    return False
            if it.command == Cmd.DO_JUMP:
                target = it.params[0]
                if not (math.isfinite(target) and 0 <= round(target) < len(items)
                        and round(target) != i):
                    self._say(_CRITICAL, f"Mission rejected: DO_JUMP {i} to {target!r}")
                    return False
        return True

    # ------------------------------------------------------------------ the step
    def update(self, t_s: float, inp: NavInput) -> NavOutput:
        """Advance to ``t_s``: geofence, mode changes, the current item; see module docstring."""
        s = inp.state
        self._pos = (s[0], s[1], s[2])
        self._flying = inp.armed and not inp.landed
        home = inp.home_ned_m
        if home != self._home:
            self._home = None if home is None else (home[0], home[1], home[2])
            self._fence_dirty = True
        self._refresh()
        if not inp.armed and not self._active:
            self._disarmed_inactive = True
        request = self._geofence(t_s, inp)
        active = inp.mode is FlightMode.AUTO_MISSION
        self._mode = inp.mode
        if active and not self._active:
            self._activate(inp)
        elif not active and self._active:
            self._active = False
            self._seq_reached = -1  # PX4 stops reporting the last reached item
        if not active:
            self._sp = None
            return NavOutput(None, request)
        sp, item_request = self._step(t_s, inp)
        self._sp = sp
        return NavOutput(sp, request or item_request)

    def _geofence(self, t: float, inp: NavInput) -> NavRequest | None:
        p = self.params
        limits = FenceLimits(p.GF_MAX_HOR_DIST, p.GF_MAX_VER_DIST)
        pos = (inp.state[0], inp.state[1], inp.state[2])
        if not self.fence.check(t, pos, self._home, limits, inp.armed):
            return None
        action = GeofenceAction(int(p.GF_ACTION))
        if action is GeofenceAction.NONE:
            return None
        self._say(_CRITICAL, f"Geofence breached: {action.name.lower()}")
        if action is GeofenceAction.WARNING:
            return None
        if action is GeofenceAction.TERMINATE:
            return NavRequest(terminate=True, failsafe="geofence_breach")
        if inp.landed:
            return None
        return NavRequest(mode=_GF_MODES[action], failsafe="geofence_breach")

    def _activate(self, inp: NavInput) -> None:
        self._active = True
        count = len(self.items)
        if (self._finished and self._disarmed_inactive and self._activated_once
                and count and self.store.current_seq + 1 >= count):
            self.store.current_seq = 0  # a finished mission restarts after a disarm
            self._jumps.clear()
        self._activated_once = True
        self._disarmed_inactive = False
        self._finished = False
        self._cruise_m_s = None
        self._seq_reached = -1
        s = inp.state
        self._yaw_sp = s[8]
        self._last_wp = None
        if not self._valid:
            self._say(_CRITICAL, "No valid mission available, refusing takeoff" if inp.landed
                      else "No valid mission available, loitering")
        else:
            self._say(_INFO, "Executing Mission")
        self._begin_item(self.store.current_seq)

    def _reset_item(self) -> None:
        self._leg_start: _V | None = None
        self._carrot: _V | None = None
        self._speed = 0.0
        self._pos_reached = False
        self._yaw_reached = False
        self._t_reached = 0.0
        self._climb_first = False
        self._takeoff_xy: tuple[float, float] | None = None
        self._move_to_land = True
        self._need_climb = False
        self._delay_end: float | None = None

    def _begin_item(self, seq: int, new_mission: bool = False) -> None:
        self._reset_item()
        if new_mission:
            self._finished = False
        self._climb_first = True  # decided at the first step of the item (needs the state)

    # ------------------------------------------------------------------ items
    def _step(self, t: float, inp: NavInput) -> tuple[NavSetpoint, NavRequest | None]:
        s = inp.state
        pos = (s[0], s[1], s[2])
        items = self.items
        if self._finished or not self._valid or not items:
            return self._hold_or_idle(inp, pos), None
        seq = self.store.current_seq
        if not 0 <= seq < len(items):
            self._end(inp)
            return self._hold_or_idle(inp, pos), None
        it = items[seq]
        cmd = it.command
        if not inp.armed:
            return NavSetpoint(SetpointKind.IDLE, pos, yaw_rad=s[8]), None
        if self._climb_first:
            self._climb_first = False
            self._need_climb = inp.landed and cmd in POSITION_COMMANDS and cmd not in (
                Cmd.NAV_TAKEOFF, Cmd.NAV_LAND)
        if self._need_climb:
            target_z = self._takeoff_z(self.item_ned(it)[2], inp)
            sp = self._takeoff(pos, target_z, s[8])
            if self._climbed(pos, target_z):
                self._need_climb = False  # PX4's climb work item: not reported as reached
                self._last_wp = sp.pos_ned_m
            return sp, None
        if cmd == Cmd.NAV_TAKEOFF:
            return self._do_takeoff(t, inp, it, pos), None
        if cmd in (Cmd.NAV_WAYPOINT, Cmd.NAV_LOITER_TIME, Cmd.NAV_LOITER_UNLIM,
                   Cmd.NAV_LOITER_TO_ALT):
            return self._do_waypoint(t, inp, it, pos), None
        if cmd == Cmd.NAV_LAND:
            return self._do_land(t, inp, it, pos), None
        if cmd == Cmd.NAV_RETURN_TO_LAUNCH:
            self._reached(t, inp)
            return self._hold(pos), NavRequest(mode=FlightMode.AUTO_RTL)
        if cmd in (Cmd.NAV_DELAY, Cmd.CONDITION_DELAY):
            if self._delay_end is None:
                d = it.params[0]
                self._delay_end = t + (d if math.isfinite(d) and d > 0.0 else 0.0)
            sp = self._hold(self._carrot or pos)
            self._carrot = sp.pos_ned_m
            if t >= self._delay_end:
                self._reached(t, inp)
            return sp, None
        if cmd == Cmd.DO_CHANGE_SPEED:
            v = it.params[1]
            self._cruise_m_s = float(v) if math.isfinite(v) and v > 0.0 else None
        sp = self._hold(self._last_target(pos))
        self._reached(t, inp)
        return sp, None

    def _last_target(self, pos: _V) -> _V:
        """Return the last position item's target (PX4's current triplet point), else ``pos``."""
        return self._last_wp if self._last_wp is not None else pos

    def _hold(self, pos: Sequence[float]) -> NavSetpoint:
        return NavSetpoint(SetpointKind.POSITION, (pos[0], pos[1], pos[2]), yaw_rad=self._yaw_sp)

    def _hold_or_idle(self, inp: NavInput, pos: _V) -> NavSetpoint:
        if inp.landed or not inp.armed:
            return NavSetpoint(SetpointKind.IDLE, pos, yaw_rad=inp.state[8])
        return self._hold(self._last_target(pos))

    def _takeoff_z(self, item_z: float, inp: NavInput) -> float:
        """Return the take-off height (NED z): the item's, at least MIS_TAKEOFF_ALT up."""
        home_d = self._home[2] if self._home is not None else 0.0
        return min(item_z, home_d - inp.params.MIS_TAKEOFF_ALT)

    def _climbed(self, pos: _V, target_z: float) -> bool:
        home_d = self._home[2] if self._home is not None else 0.0
        acc = self.params.NAV_MC_ALT_RAD
        height = home_d - target_z
        if 0.0 < height < acc:
            acc = height / 2.0
        return pos[2] < target_z + acc

    def _takeoff(self, pos: _V, target_z: float, yaw: float) -> NavSetpoint:
        if self._takeoff_xy is None:
            self._takeoff_xy = (pos[0], pos[1])
        x, y = self._takeoff_xy
        return NavSetpoint(SetpointKind.TAKEOFF, (x, y, target_z), yaw_rad=self._yaw_sp)

    def _do_takeoff(self, t: float, inp: NavInput, it: MissionItem, pos: _V) -> NavSetpoint:
        target_z = self._takeoff_z(self.item_ned(it)[2], inp)
        yaw = it.params[3]
        if math.isfinite(yaw):
            self._yaw_sp = _wrap(yaw * _DEG)
        if inp.landed or (self._sp is not None and self._sp.kind is SetpointKind.TAKEOFF):
            sp = self._takeoff(pos, target_z, self._yaw_sp)
        else:  # already flying: a position setpoint at the take-off height
            sp = self._hold((pos[0], pos[1], target_z)) if self._takeoff_xy is None else \
                self._hold((self._takeoff_xy[0], self._takeoff_xy[1], target_z))
            self._takeoff_xy = (sp.pos_ned_m[0], sp.pos_ned_m[1])
        if not inp.landed and self._climbed(pos, target_z):
            self._last_wp = sp.pos_ned_m
            self._reached(t, inp)
            sp = self._hold(sp.pos_ned_m)
        return sp

    def _acceptance_m(self, it: MissionItem, p: Any) -> float:
        r = it.params[1] if it.command == Cmd.NAV_WAYPOINT else math.nan
        return float(r) if math.isfinite(r) and r > 0.0 else float(p.NAV_ACC_RAD)

    def _do_waypoint(self, t: float, inp: NavInput, it: MissionItem, pos: _V) -> NavSetpoint:
        target = self.item_ned(it)
        sp = self._leg(inp, pos, target)
        if it.command == Cmd.NAV_LOITER_UNLIM:
            return sp
        ap = inp.params
        if not self._pos_reached:
            dxy = math.hypot(pos[0] - target[0], pos[1] - target[1])
            if dxy <= self._acceptance_m(it, ap) and abs(pos[2] - target[2]) <= \
                    self.params.NAV_MC_ALT_RAD:
                self._pos_reached = True
                self._t_reached = t
        if not self._pos_reached:
            return sp
        yaw_item = it.params[3] if it.command in (Cmd.NAV_WAYPOINT, Cmd.NAV_LOITER_TIME) \
            else math.nan
        if not self._yaw_reached:
            if not math.isfinite(yaw_item):
                self._yaw_reached = True
            else:
                err = abs(_wrap(yaw_item * _DEG - inp.state[8]))
                forced = it.command == Cmd.NAV_LOITER_TIME and it.params[1] > 0
                timeout = self.params.MIS_YAW_TMT
                if err < self.params.MIS_YAW_ERR * _DEG or (timeout >= 0.0 and not forced):
                    self._yaw_reached = True
                elif timeout >= 0.0 and t - self._t_reached >= timeout:
                    self._say(_CRITICAL, "Mission failure: heading not reached")
                    self._yaw_reached = True
                if self._yaw_reached:
                    self._t_reached = t
        if not self._yaw_reached:
            return sp
        hold = it.params[0] if it.command in (Cmd.NAV_WAYPOINT, Cmd.NAV_LOITER_TIME) else 0.0
        hold = max(0.0, hold) if math.isfinite(hold) else 0.0
        if t - self._t_reached >= hold:
            self._reached(t, inp)
        return sp

    def _do_land(self, t: float, inp: NavInput, it: MissionItem, pos: _V) -> NavSetpoint:
        n, e, _ = self.item_ned(it)
        if self._move_to_land:
            far = math.hypot(pos[0] - n, pos[1] - e) > inp.params.NAV_ACC_RAD
            if far and not inp.landed:
                return self._leg(inp, pos, (n, e, self._last_target(pos)[2]))
            self._move_to_land = False
        if inp.landed:
            self._reached(t, inp)
            return NavSetpoint(SetpointKind.IDLE, pos, yaw_rad=inp.state[8])
        return NavSetpoint(SetpointKind.LAND, (n, e, math.nan), yaw_rad=self._yaw_sp)

    def _leg(self, inp: NavInput, pos: _V, target: _V) -> NavSetpoint:
        """Return the moving setpoint of a straight leg to ``target`` (cruise speed, braking)."""
        ap = inp.params
        dt = 1.0 / ap.pos_loop_rate_hz
        if self._leg_start is None:
            self._leg_start = self._last_target(pos)
            self._carrot = self._leg_start
            self._speed = 0.0
        c = self._carrot
        assert c is not None
        d = (target[0] - c[0], target[1] - c[1], target[2] - c[2])
        dist = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
        vel: _V = (0.0, 0.0, 0.0)
        if dist > 1e-6:
            u = (d[0] / dist, d[1] / dist, d[2] / dist)
            v_xy = min(self._cruise_m_s or ap.MPC_XY_CRUISE, ap.MPC_XY_VEL_MAX)
            h = math.hypot(u[0], u[1])
            v_max = v_xy / h if h > 1e-9 else math.inf
            v_z = ap.MPC_Z_VEL_MAX_DN if u[2] > 0 else ap.MPC_Z_VEL_MAX_UP
            if abs(u[2]) > 1e-9:
                v_max = min(v_max, v_z / abs(u[2]))
            v = min(v_max, self._speed + _ACC_HOR_M_S2 * dt,
                    math.sqrt(2.0 * _ACC_HOR_M_S2 * dist))
            # the setpoint may not run away from a vehicle that lags (PX4's trajectory generator
            # keeps its setpoint close to the vehicle): past the lead, it waits
            lead = (c[0] - pos[0]) * u[0] + (c[1] - pos[1]) * u[1] + (c[2] - pos[2]) * u[2]
            if lead > _LEAD_S * v + _LEAD_M:
                v = min(v, max(0.0, self._speed))
                step_ok = False
            else:
                step_ok = True
            self._speed = v
            step = min(dist, v * dt) if step_ok else 0.0
            c = (c[0] + u[0] * step, c[1] + u[1] * step, c[2] + u[2] * step)
            self._carrot = c
            vel = (u[0] * v, u[1] * v, u[2] * v) if step < dist else (0.0, 0.0, 0.0)
        cruise = min(self._cruise_m_s or ap.MPC_XY_CRUISE, ap.MPC_XY_VEL_MAX)
        # heading: the item's, or along the leg while far from the target (MPC_YAW_MODE 0)
        desired = self._yaw_sp
        item = self.items[self.store.current_seq] if self.items else None
        yaw_item = item.params[3] if item is not None and item.command in (
            Cmd.NAV_WAYPOINT, Cmd.NAV_LOITER_TIME, Cmd.NAV_TAKEOFF, Cmd.NAV_LOITER_UNLIM
        ) else math.nan
        if math.isfinite(yaw_item):
            desired = _wrap(yaw_item * _DEG)
        elif math.hypot(target[0] - pos[0], target[1] - pos[1]) > _YAW_ALONG_MIN_M:
            desired = math.atan2(target[1] - pos[1], target[0] - pos[0])
        step_yaw = self.params.MPC_YAWRAUTO_MAX * _DEG * dt
        dy = _wrap(desired - self._yaw_sp)
        self._yaw_sp = _wrap(self._yaw_sp + max(-step_yaw, min(step_yaw, dy)))
        self._last_wp = target
        return NavSetpoint(SetpointKind.POSITION, c, vel, self._yaw_sp, cruise)

    # ------------------------------------------------------------------ progress
    def _reached(self, t: float, inp: NavInput) -> None:
        seq = self.store.current_seq
        if self._seq_reached != seq:
            self._reached_log.append(seq)
            if len(self._reached_log) > 64:
                del self._reached_log[:32]
                self._log_start += 32
        self._seq_reached = seq
        if self.items[seq].autocontinue:
            self._advance(inp)  # otherwise PX4 holds at the reached item

    def _advance(self, inp: NavInput) -> None:
        items = self.items
        nxt = self.store.current_seq + 1
        guard = 0
        while nxt < len(items) and items[nxt].command == Cmd.DO_JUMP and guard < len(items):
            guard += 1
            jump = items[nxt]
            done = self._jumps.get(nxt, 0)
            repeats = jump.params[1]
            if math.isfinite(repeats) and done < round(repeats):
                self._jumps[nxt] = done + 1
                nxt = round(jump.params[0])
            else:
                nxt += 1
        if nxt >= len(items):
            self._end(inp)
            return
        self.store.current_seq = nxt
        self._reset_item()

    def _end(self, inp: NavInput) -> None:
        self._finished = True
        self._say(_INFO, "Mission finished, landed" if inp.landed
                  else "Mission finished, loitering")


__all__ = ["Navigator", "NavigatorParams"]
