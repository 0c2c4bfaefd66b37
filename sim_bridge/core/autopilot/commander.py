"""The commander (PX4 commander): arming, modes, offboard rules, failsafes, auto-disarm.

Modes: POSCTL-like position hold, AUTO.TAKEOFF, AUTO.LOITER, AUTO.LAND, AUTO.RTL, AUTO.MISSION
and OFFBOARD (no manual modes: there is no RC). Arming and disarming rules, auto-disarm after
landing (COM_DISARM_LAND) and before take-off (COM_DISARM_PRFLT); PX4's offboard "proof of
life" rules (``offboard``): OFFBOARD needs a setpoint stream > 2 Hz for > 1 s, and its loss for
COM_OF_LOSS_T is the failsafe COM_OBL_RC_ACT. AUTO.MISSION flies an attached navigator's
setpoints (``navigator_hooks``), whose requests (hold, RTL, land, termination) it applies.

Requests return a ``MavResult`` (an expected outcome, not an exception).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable

from pmpc_offboard.errors import InputError
from pmpc_offboard.frames import Vec3
from pmpc_offboard.mavlink_enums import MavLandedState, MavResult
from sim_bridge.core.autopilot.flight_tasks import FlightTasks
from sim_bridge.core.autopilot.land_detector import LandDetector
from sim_bridge.core.autopilot.modes import OBL_ACTIONS, FlightMode
from sim_bridge.core.autopilot.navigator_hooks import NavigatorHook, NavInput, SetpointKind
from sim_bridge.core.autopilot.offboard import OffboardKind, OffboardSetpoints
from sim_bridge.core.autopilot.params import AutopilotParams
from sim_bridge.core.autopilot.scalars import finite_scalar

__all__ = ["Commander"]

_LOG = logging.getLogger(__name__)


class Commander:
    """Arming state, flight mode, failsafe and home; stepped at the position-loop rate.

    ``s`` arguments are the last plant state x16 as a list (None before the first update);
    ``reset_controllers`` zeroes the controllers' integrators (arming, disarming, take-off).
    """

    def __init__(
        self,
        params: AutopilotParams,
        land: LandDetector,
        tasks: FlightTasks,
        offboard: OffboardSetpoints,
        reset_controllers: Callable[[], None],
    ) -> None:
        self.params = params
        self._land = land
        self._tasks = tasks
        self._offboard = offboard
        self._reset_controllers = reset_controllers
        self.navigator: NavigatorHook | None = None
        self.reset(0.0)

    def reset(self, t: float) -> None:
        """Disarmed, POSCTL, no failsafe, no home, at ``t`` [s]."""
        self.armed = False
        self.mode = FlightMode.POSCTL
        #: the active failsafe reason (e.g. ``"offboard_loss"``) or None.
        self.failsafe: str | None = None
        #: [m] NED home, set at arming (None before the first).
        self.home: Vec3 | None = None
        self.armed_t_s = t
        self._takeoff_alt_m: float | None = None

    def start_in_air(self, t: float, s: list[float], home: Vec3) -> None:
        """Armed and holding ``s`` in AUTO.LOITER, home at ``home`` (the in-air start)."""
        self.armed = True
        self.armed_t_s = t
        self.home = home
        self.mode = FlightMode.AUTO_LOITER

    def mission_available(self) -> bool:
        """Return True if a navigator is attached and has a valid mission."""
        return self.navigator is not None and self.navigator.mission_available()

    # ------------------------------------------------------------------ requests
    def arm(self, t: float, force: bool, s: list[float] | None) -> MavResult:
        """Arm at ``t`` [s]; home is set here. See ``Autopilot.arm``."""
        if self.armed:
            return MavResult.ACCEPTED
        if not force:
            if self.mode in (FlightMode.AUTO_LAND, FlightMode.AUTO_RTL):
                _LOG.info("arming denied: not in a mode that allows arming (%s)", self.mode)
                return MavResult.DENIED
            if self.mode is FlightMode.OFFBOARD and not self._offboard.stream_ok(t):
                _LOG.info("arming denied: OFFBOARD without offboard setpoints")
                return MavResult.DENIED
            if self.mode is FlightMode.AUTO_MISSION and not self.mission_available():
                _LOG.info("arming denied: AUTO.MISSION without a valid mission")
                return MavResult.DENIED
            if s is not None and math.cos(s[6]) * math.cos(s[7]) < 0.5:
                _LOG.info("arming denied: vehicle tilted")
                return MavResult.DENIED
        self.armed = True
        self.armed_t_s = t
        self.failsafe = None
        if s is not None:
            self.home = (s[0], s[1], s[2])
            self._land.ground_z = s[2]
            self._tasks.hold_pos = (s[0], s[1], s[2])
            self._tasks.hold_yaw = s[8]
        elif self.home is None:
            self.home = (0.0, 0.0, 0.0)
        self._reset_controllers()
        if self.mode is FlightMode.AUTO_TAKEOFF:
            self._start_takeoff(self._takeoff_alt_m, s)
        _LOG.info("armed at t=%.3f s in %s", t, self.mode)
        return MavResult.ACCEPTED

    def disarm(self, t: float, force: bool) -> MavResult:
        """Disarm at ``t`` [s]; DENIED in the air unless ``force``."""
        if not self.armed:
            return MavResult.ACCEPTED
        if self._land.in_air and not force:
            _LOG.info("disarm denied: vehicle in the air")
            return MavResult.DENIED
        self._disarm(t, "commanded" + (" (forced)" if force else ""))
        return MavResult.ACCEPTED

    def set_mode(self, t: float, mode: FlightMode, s: list[float] | None) -> MavResult:
        """Switch to ``mode`` at ``t`` [s]; OFFBOARD needs a live setpoint stream."""
        if mode is FlightMode.OFFBOARD:
            if not self._offboard.stream_ok(t):
                _LOG.info("OFFBOARD denied: no setpoint stream > 2 Hz for > 1 s")
                return MavResult.DENIED
            if self.mode is not FlightMode.OFFBOARD:
                self._enter_offboard(s)
            self.failsafe = None
            return MavResult.ACCEPTED
        if mode is FlightMode.AUTO_TAKEOFF:
            return self.takeoff(t, None, s)
        if mode is FlightMode.AUTO_MISSION:
            if not self.mission_available():
                _LOG.info("AUTO.MISSION denied: no valid mission")
                return MavResult.DENIED
            self.failsafe = None
            self.mode = FlightMode.AUTO_MISSION
            return MavResult.ACCEPTED
        if mode is FlightMode.AUTO_LAND:
            return self.land(s)
        if mode is FlightMode.AUTO_RTL:
            return self.return_to_launch(s)
        self._enter_hold(mode, s)
        self.failsafe = None
        return MavResult.ACCEPTED

    def takeoff(self, t: float, alt_m: float | None, s: list[float] | None) -> MavResult:
        """Select AUTO.TAKEOFF to ``alt_m`` [m] above home (None/NaN: MIS_TAKEOFF_ALT).

        Disarmed, the take-off starts at arming (as PX4).
        """
        if alt_m is not None and not (isinstance(alt_m, float) and math.isnan(alt_m)):
            a = finite_scalar("alt_m", alt_m)
            if not 0.1 <= a <= 500.0:
                raise InputError(f"alt_m: {a} m must be in [0.1, 500]")
            self._takeoff_alt_m = a
        else:
            self._takeoff_alt_m = None
        self.failsafe = None
        self.mode = FlightMode.AUTO_TAKEOFF
        if self.armed:
            self._start_takeoff(self._takeoff_alt_m, s)
        return MavResult.ACCEPTED

    def land(self, s: list[float] | None) -> MavResult:
        """Land where the vehicle is."""
        self.failsafe = None
        self._enter_land(s)
        return MavResult.ACCEPTED

    def return_to_launch(self, s: list[float] | None) -> MavResult:
        """Return home; DENIED when disarmed or on the ground."""
        if not self.armed or not self._land.in_air or self.home is None:
            return MavResult.DENIED
        self.failsafe = None
        self._enter_rtl(s)
        return MavResult.ACCEPTED

    def takeoff_complete(self, t: float) -> None:
        """The take-off height is reached: hold there (AUTO.LOITER)."""
        self.mode = FlightMode.AUTO_LOITER
        if self._land.landed_state is MavLandedState.TAKEOFF:
            self._land.landed_state = MavLandedState.IN_AIR
        _LOG.info("take-off complete at t=%.3f s, loiter", t)

    # ------------------------------------------------------------------ the step
    def update(self, t: float, s: list[float], thrust_norm: float) -> bool:
        """Run offboard-loss failsafe, auto-disarm and the land detector at ``t`` [s].

        ``thrust_norm`` is the collective of the last mix (the land detector's "low thrust").
        Returns True when a landing was detected (the controllers are to be reset).
        """
        p = self.params
        # offboard loss -> failsafe (COM_OF_LOSS_T, COM_OBL_RC_ACT)
        if self.mode is FlightMode.OFFBOARD and self._offboard.lost(t, p.COM_OF_LOSS_T):
            action = OBL_ACTIONS[p.COM_OBL_RC_ACT]
            _LOG.warning("offboard setpoints lost for > %.2f s at t=%.3f s: failsafe %s",
                         p.COM_OF_LOSS_T, t, action)
            if action is FlightMode.AUTO_LAND:
                self._enter_land(s)
            elif action is FlightMode.AUTO_RTL and self.armed and self._land.in_air:
                self._enter_rtl(s)
            elif action is FlightMode.AUTO_RTL:
                self._enter_land(s)
            else:
                self._enter_hold(action, s)
            self.failsafe = "offboard_loss"
        if not self.armed:
            return self._detect_land(t, s, thrust_norm)
        land = self._land
        # auto-disarm before take-off
        if (
            p.COM_DISARM_PRFLT > 0.0
            and land.landed_state is MavLandedState.ON_GROUND
            and self.mode is not FlightMode.AUTO_TAKEOFF
            and t - max(self.armed_t_s, land.landed_t_s) > p.COM_DISARM_PRFLT
            and land.landed_t_s <= self.armed_t_s
        ):
            self._disarm(t, "no take-off within COM_DISARM_PRFLT")
            return False
        # auto-disarm after landing
        if (
            p.COM_DISARM_LAND > 0.0
            and land.landed_state is MavLandedState.ON_GROUND
            and land.landed_t_s > self.armed_t_s
            and t - land.landed_t_s > p.COM_DISARM_LAND
        ):
            self._disarm(t, "landed (COM_DISARM_LAND)")
            return False
        return self._detect_land(t, s, thrust_norm)

    def _detect_land(self, t: float, s: list[float], thrust_norm: float) -> bool:
        mode, tasks = self.mode, self._tasks
        mission = mode is FlightMode.AUTO_MISSION
        descending = mode is FlightMode.AUTO_LAND or (
            mode is FlightMode.AUTO_RTL and tasks.rtl_phase == 2
        ) or (mission and tasks.nav_kind(SetpointKind.LAND))
        return self._land.update(t, s, self.params, self.armed, mode is FlightMode.AUTO_TAKEOFF,
                                 mission and tasks.nav_kind(SetpointKind.TAKEOFF), descending,
                                 thrust_norm)

    def navigate(self, t: float, s: list[float]) -> None:
        """Step the navigator at ``t`` [s]; start a mission take-off; apply its request."""
        nav = self.navigator
        assert nav is not None
        land, tasks = self._land, self._tasks
        out = nav.update(t, NavInput(s, self.armed, not land.in_air, self.mode, self.home,
                                     self.params))
        was_landing = tasks.nav_kind(SetpointKind.LAND)
        tasks.nav_sp = out.setpoint if self.mode is FlightMode.AUTO_MISSION else None
        if tasks.nav_kind(SetpointKind.LAND) and not was_landing:
            land.reset_ground_contact()
            tasks.land_thrust_scale = 1.0
        if (tasks.nav_kind(SetpointKind.TAKEOFF) and self.armed
                and land.landed_state is MavLandedState.ON_GROUND):
            land.landed_state = MavLandedState.TAKEOFF
            tasks.z_sp_ramp = s[2]
            tasks.hold_yaw = s[8]
            self._reset_controllers()
        elif (land.landed_state is MavLandedState.TAKEOFF and self.mode is FlightMode.AUTO_MISSION
              and not tasks.nav_kind(SetpointKind.TAKEOFF)):
            land.landed_state = MavLandedState.IN_AIR
        req = out.request
        if req is None:
            return
        if req.terminate:
            self._disarm(t, "flight termination")
        elif (req.mode is FlightMode.AUTO_RTL and self.armed and land.in_air
              and self.home is not None):
            self._enter_rtl(s)
        elif req.mode is FlightMode.AUTO_LAND or req.mode is FlightMode.AUTO_RTL:
            if self.armed and land.in_air:
                self._enter_land(s)
        elif req.mode is not None:
            self._enter_hold(req.mode, s)
        if req.failsafe is not None:
            self.failsafe = req.failsafe

    # ------------------------------------------------------------------ mode entry
    def _enter_hold(self, mode: FlightMode, s: list[float] | None) -> None:
        self._tasks.hold_here(s)
        self.mode = mode

    def _enter_offboard(self, s: list[float] | None) -> None:
        self.mode = FlightMode.OFFBOARD
        if s is not None:
            self._tasks.hold_yaw = s[8]
            ob = self._offboard
            if ob.kind is OffboardKind.POSITION and (
                ob.position is None or ob.position.yaw_rad is None
            ):
                ob.yaw_rad = s[8]

    def _start_takeoff(self, alt_m: float | None, s: list[float] | None) -> None:
        alt = self.params.MIS_TAKEOFF_ALT if alt_m is None else alt_m
        home = self.home if self.home is not None else (0.0, 0.0, 0.0)
        if s is None:
            s = [home[0], home[1], home[2]] + [0.0] * 13
        self._tasks.start_takeoff(s, home, alt)
        self.mode = FlightMode.AUTO_TAKEOFF
        if not self._land.in_air:
            self._land.landed_state = MavLandedState.TAKEOFF
            self._reset_controllers()

    def _enter_land(self, s: list[float] | None) -> None:
        self._tasks.start_land(s)
        self.mode = FlightMode.AUTO_LAND
        if self.armed and self._land.in_air:
            self._land.landed_state = MavLandedState.LANDING

    def _enter_rtl(self, s: list[float] | None) -> None:
        assert s is not None and self.home is not None
        self.mode = FlightMode.AUTO_RTL
        self._tasks.start_rtl(s, self.home, self.params)

    def _disarm(self, t: float, why: str) -> None:
        self.armed = False
        self._tasks.takeoff_target = None
        if self.mode in (FlightMode.AUTO_LAND, FlightMode.AUTO_RTL, FlightMode.AUTO_TAKEOFF):
            # PX4 ends up in a mode that allows re-arming after an auto-disarm
            self.mode = FlightMode.AUTO_LOITER
        self._reset_controllers()
        _LOG.info("disarmed at t=%.3f s: %s", t, why)
