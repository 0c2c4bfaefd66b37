"""The PX4-like autopilot: its modules wired together and stepped by ``update(t, x16, dt)``.

What PX4 runs on board, reduced to what the loopback vehicle needs, one module each:
``commander`` (arming, modes, offboard rules, failsafes), ``land_detector``, ``flight_tasks``
(each mode's setpoints), ``navigator_hooks`` (the mission executor's interface),
``position_control`` (run at ``pos_loop_rate_hz``), ``attitude_control`` (at
``att_loop_rate_hz``), ``rate_control`` and ``control_allocation`` (mixer and ESC map, every
physics step). Parameters that PX4 gives in degrees stay in degrees (MC_*RATE_MAX in deg/s,
MPC_TILTMAX_AIR in deg), so that a PX4 user reads them as usual; the rate controller works in
angular-acceleration units (``rate_control``).

The autopilot sees the true state (no estimator). Everything is scalar Python on floats: it runs
at the physics rate (1 kHz) and must cost a few tens of microseconds per step.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pmpc_offboard.errors import ConfigError, InputError
from pmpc_offboard.frames import Quat, Vec3, body_rates_from_euler_rates_f, quat_from_euler_f
from pmpc_offboard.mavlink_enums import MavLandedState, MavResult
from sim_bridge.core.airframe import Airframe, TrueParams
from sim_bridge.core.autopilot.attitude_control import AttitudeControl
from sim_bridge.core.autopilot.commander import Commander
from sim_bridge.core.autopilot.control_allocation import AllocationModel, EscMap, Mixer
from sim_bridge.core.autopilot.flight_tasks import FlightTasks
from sim_bridge.core.autopilot.land_detector import LandDetector
from sim_bridge.core.autopilot.modes import FlightMode
from sim_bridge.core.autopilot.navigator_hooks import NavigatorHook
from sim_bridge.core.autopilot.offboard import OffboardKind, OffboardSetpoints
from sim_bridge.core.autopilot.params import AutopilotParams
from sim_bridge.core.autopilot.position_control import PositionControl
from sim_bridge.core.autopilot.rate_control import RateControl
from sim_bridge.core.autopilot.scalars import clamp, finite_scalar, finite_vec
from sim_bridge.core.autopilot.setpoints import (
    ATT_IGNORE_ATTITUDE,
    ATT_IGNORE_PITCH_RATE,
    ATT_IGNORE_ROLL_RATE,
    ATT_IGNORE_YAW_RATE,
    ActuatorTarget,
    AttitudeTarget,
    PositionTarget,
)
from sim_bridge.core.rotor_maps import torque_inputs_to_rotor_speeds

__all__ = ["Autopilot"]

_ON_GROUND = MavLandedState.ON_GROUND
_OFFBOARD = FlightMode.OFFBOARD


class Autopilot:
    """PX4-like commander and controllers, stepped by ``update(t_s, x16, dt_s)``.

    Every setter takes the simulation time ``t_s`` [s] at which the request arrives; the
    commander's timing rules (offboard stream, loss, auto-disarm) use these times and the ``t_s``
    of ``update``. Requests return a ``MavResult`` (an expected outcome, not an exception);
    malformed input (non-finite, wrong shape, out of range) raises ``InputError``.
    """

    def __init__(
        self,
        params: AutopilotParams | None = None,
        airframe: Airframe | None = None,
        *,
        allocation: AllocationModel | None = None,
    ) -> None:
        """Build an autopilot for ``airframe`` (default: the paper's, ``Airframe()``)."""
        self._airframe: Airframe = airframe if airframe is not None else Airframe()
        self._nominal_params: TrueParams = TrueParams.nominal(self._airframe)
        self.allocation = (
            allocation if allocation is not None else AllocationModel.from_airframe(self._airframe)
        )
        self._params = params if params is not None else AutopilotParams()
        self._act_key: ActuatorTarget | None = None
        self._act_esc: TrueParams | None = None
        self._act_omega = np.zeros(4)
        self._esc = EscMap(self._airframe)
        self._mixer = Mixer()
        self._pos_control = PositionControl(self._params)
        self._att_control = AttitudeControl(self._params)
        self._rate_control = RateControl(self._params)
        self._land = LandDetector()
        self._tasks = FlightTasks(self._land)
        self._offboard = OffboardSetpoints()
        self._commander = Commander(self._params, self._land, self._tasks, self._offboard,
                                    self._reset_integrators)
        self._apply_params()
        self.reset()

    def attach_navigator(self, navigator: NavigatorHook | None) -> None:
        """Attach the mission executor AUTO.MISSION flies (None detaches it)."""
        self._commander.navigator = navigator

    # ------------------------------------------------------------------ configuration
    @property
    def params(self) -> AutopilotParams:
        """Return the parameters in force."""
        return self._params

    @property
    def airframe(self) -> Airframe:
        """Return the airframe the autopilot was built for."""
        return self._airframe

    def set_params(self, params: AutopilotParams) -> None:
        """Replace the parameters (in flight too: integrators and modes are kept)."""
        if not isinstance(params, AutopilotParams):
            raise ConfigError(f"params: {type(params).__name__} is not AutopilotParams")
        self._params = params
        self._apply_params()

    def set_param(self, name: str, value: float | int) -> None:
        """Set one parameter by PX4 name (param server); ConfigError if unknown or invalid."""
        self.set_params(self._params.with_param(name, value))

    def _apply_params(self) -> None:
        p = self._params
        a = self.allocation
        self._pos_period_s = 1.0 / p.pos_loop_rate_hz
        self._att_period_s = 1.0 / p.att_loop_rate_hz
        self._pos_control.configure(p)
        self._att_control.configure(p)
        self._rate_control.configure(p)
        self._commander.params = p
        eff = a.torque_per_command_n_m
        # angular acceleration -> normalised differential command
        self._acc_to_cmd = tuple(a.inertia_kg_m2[i] / eff[i] for i in range(3))
        # U1..U4 -> normalised collective for the land detector
        self._u1_per_norm_n = 4.0 * (a.thrust_max_n - a.thrust_min_n)
        self._u1_min_n = 4.0 * a.thrust_min_n

    # ------------------------------------------------------------------ state
    def reset(
        self,
        t_s: float = 0.0,
        x16: ArrayLike | None = None,
        *,
        in_air: bool = False,
        home_ned_m: ArrayLike | None = None,
    ) -> None:
        """Reset to disarmed on the ground in POSCTL; with ``in_air``, armed and holding ``x16``.

        ``in_air=True`` (needs ``x16``) starts the vehicle flying in AUTO.LOITER at the position
        and heading of ``x16``, home at ``home_ned_m`` [m] (default: directly below it on the
        ground plane z = 0) — what the in-process experiments need to begin from hover without
        a take-off.
        """
        t = finite_scalar("t_s", t_s)
        self._t_s = t
        self._commander.reset(t)
        self._land.reset(t)
        self._tasks.reset()
        self._offboard.reset(t, self._params.MPC_THR_HOVER)
        # loop scheduling
        self._pos_next_t = -math.inf
        self._pos_last_t: float | None = None
        self._att_next_t = -math.inf
        # the position controller's setpoints (POSITION_TARGET_LOCAL_NED)
        self._pos_control.reset()
        self._pos_sp: Vec3 = (math.nan, math.nan, math.nan)
        self._vel_sp: Vec3 = (math.nan, math.nan, math.nan)
        self._acc_sp: Vec3 = (math.nan, math.nan, math.nan)
        # attitude / rates setpoints (what the inner loops track)
        self._q_sp: Quat = (1.0, 0.0, 0.0, 0.0)
        self._yaw_sp = 0.0
        self._yaw_rate_ff = 0.0
        self._thrust_sp = 0.0
        self._rates_sp: Vec3 = (0.0, 0.0, 0.0)
        self._rates_direct = False
        self._rate_control.reset()
        self._mixer.reset()
        # outputs
        self._u: list[float] = [0.0, 0.0, 0.0, 0.0]
        self._thrust_out = 0.0
        self._omega = np.zeros(4)
        self._last_state: list[float] | None = None
        if in_air:
            if x16 is None:
                raise InputError("x16: reset(in_air=True) needs the initial state")
            s = self._check_state(x16)
            self._last_state = s
            home = finite_vec("home_ned_m", home_ned_m, 3)
            home3 = (s[0], s[1], 0.0) if home is None else (home[0], home[1], home[2])
            self._commander.start_in_air(t, s, home3)
            self._land.landed_state = MavLandedState.IN_AIR
            self._land.ground_z = home3[2]
            self._tasks.hold_pos = (s[0], s[1], s[2])
            self._tasks.hold_yaw = s[8]
            self._thrust_sp = self._params.MPC_THR_HOVER
            self._q_sp = quat_from_euler_f(s[6], s[7], s[8])
            self._yaw_sp = s[8]

    @property
    def t_s(self) -> float:
        """Return [s] the time of the last update or request."""
        return self._t_s

    @property
    def mode(self) -> FlightMode:
        """Return the flight mode."""
        return self._commander.mode

    @property
    def armed(self) -> bool:
        """Return True when armed."""
        return self._commander.armed

    @property
    def landed_state(self) -> MavLandedState:
        """Return the land detector's state (MAV_LANDED_STATE)."""
        return self._land.landed_state

    @property
    def in_air(self) -> bool:
        """Return True unless the land detector says the vehicle is on the ground."""
        return self._land.in_air

    @property
    def failsafe(self) -> str | None:
        """Return the active failsafe reason (e.g. ``"offboard_loss"``) or None."""
        return self._commander.failsafe

    @property
    def home_ned_m(self) -> tuple[float, float, float] | None:
        """Return [m] the home position (NED, set at arming) or None before the first arming."""
        return self._commander.home

    @property
    def offboard_stream_ok(self) -> bool:
        """Return True when the setpoint stream would allow OFFBOARD at the current time."""
        return self._offboard.stream_ok(self._t_s)

    @property
    def attitude_target(self) -> AttitudeTarget:
        """Return the attitude/rates/thrust setpoint the inner loops track now (ATTITUDE_TARGET).

        In rates-only control the attitude is NaN and type_mask has bit 128 set; otherwise the
        body rates are the attitude controller's output.
        """
        if self._rates_direct:
            nan = math.nan
            return AttitudeTarget(self._t_s, (nan, nan, nan, nan), self._rates_sp,
                                  self._thrust_sp, ATT_IGNORE_ATTITUDE)
        return AttitudeTarget(self._t_s, self._q_sp, self._rates_sp, self._thrust_sp, 0)

    @property
    def position_target(self) -> PositionTarget | None:
        """Return the position-controller setpoint in use (POSITION_TARGET_LOCAL_NED) or None."""
        if self._commander.mode is FlightMode.OFFBOARD and (
            self._offboard.kind is not OffboardKind.POSITION
        ):
            return None

        def opt(v: Vec3) -> Vec3 | None:
            return None if all(math.isnan(c) for c in v) else v

        return PositionTarget(self._t_s, opt(self._pos_sp), opt(self._vel_sp), opt(self._acc_sp),
                              self._yaw_sp, self._yaw_rate_ff)

    @property
    def offboard_setpoint(self) -> PositionTarget | AttitudeTarget | ActuatorTarget | None:
        """Return the last offboard setpoint received (of the kind now in use) or None."""
        return self._offboard.current

    @property
    def rotor_commands(self) -> NDArray[np.float64]:
        """Return the normalised rotor commands u_i (0..1) of the last update (ACTUATOR_OUTPUTS)."""
        return np.array(self._u)

    @property
    def thrust_norm(self) -> float:
        """Return the collective normalised thrust (mean of u_i, 0..1) of the last update."""
        return self._thrust_out

    @property
    def omega_cmd_rad_s(self) -> NDArray[np.float64]:
        """Return [rad/s] the rotor speed commands of the last update."""
        return self._omega.copy()

    # ------------------------------------------------------------------ commander requests
    def _touch(self, t_s: float) -> float:
        t = finite_scalar("t_s", t_s)
        if t < 0.0:
            raise InputError(f"t_s: {t} must be >= 0")
        self._t_s = max(self._t_s, t)
        return t

    def arm(self, t_s: float, force: bool = False) -> MavResult:
        """Arm (MAV_CMD_COMPONENT_ARM_DISARM 1); home is set here.

        DENIED (unless ``force``) in AUTO.RTL / AUTO.LAND, in OFFBOARD without a live setpoint
        stream, in AUTO.MISSION without a valid mission, or when tilted more than 60°.
        """
        return self._commander.arm(self._touch(t_s), force, self._last_state)

    def disarm(self, t_s: float, force: bool = False) -> MavResult:
        """Disarm (MAV_CMD_COMPONENT_ARM_DISARM 0); DENIED in the air unless ``force``."""
        self._touch(t_s)
        return self._commander.disarm(self._t_s, force)

    def set_mode(self, t_s: float, mode: FlightMode | str) -> MavResult:
        """Switch flight mode (MAV_CMD_DO_SET_MODE); OFFBOARD needs a live setpoint stream."""
        t = self._touch(t_s)
        try:
            m = FlightMode(mode)
        except ValueError as exc:
            raise InputError(f"mode: {mode!r} is not a FlightMode") from exc
        return self._commander.set_mode(t, m, self._last_state)

    def takeoff(self, t_s: float, alt_m: float | None = None) -> MavResult:
        """Take off to ``alt_m`` [m] above home (None/NaN: MIS_TAKEOFF_ALT), then AUTO.LOITER.

        Disarmed, it only selects AUTO.TAKEOFF and the take-off starts at arming (as PX4).
        """
        t = self._touch(t_s)
        return self._commander.takeoff(t, alt_m, self._last_state)

    def land(self, t_s: float) -> MavResult:
        """Land where the vehicle is (MAV_CMD_NAV_LAND): descend at MPC_LAND_SPEED, disarm."""
        self._touch(t_s)
        return self._commander.land(self._last_state)

    def return_to_launch(self, t_s: float) -> MavResult:
        """Return home (MAV_CMD_NAV_RETURN_TO_LAUNCH): climb to RTL_RETURN_ALT, fly home, land.

        DENIED when disarmed or on the ground.
        """
        self._touch(t_s)
        return self._commander.return_to_launch(self._last_state)

    # ------------------------------------------------------------------ offboard setpoints
    def set_attitude_target(
        self,
        t_s: float,
        q_wxyz: ArrayLike | None,
        body_rates_frd_rad_s: ArrayLike | None,
        thrust_norm: float | None,
        type_mask: int = ATT_IGNORE_ROLL_RATE | ATT_IGNORE_PITCH_RATE | ATT_IGNORE_YAW_RATE,
    ) -> None:
        """Set an attitude or body-rate target with SET_ATTITUDE_TARGET (82) semantics.

        ``q_wxyz`` FRD->NED (normalised here; ignored with type_mask bit 128), body rates [rad/s]
        FRD (bits 1/2/4 ignore p/q/r; with an attitude, the yaw rate is a feed-forward),
        ``thrust_norm`` 0..1 (bit 64 ignores it: the last thrust is kept). Attitude and all
        rates ignored is an InputError, like a q that is not finite or far from unit norm.
        """
        t = self._touch(t_s)
        changed = self._offboard.set_attitude(t, q_wxyz, body_rates_frd_rad_s, thrust_norm,
                                              type_mask)
        self._kind_changed(changed)

    def set_position_target_ned(
        self,
        t_s: float,
        pos_ned_m: ArrayLike | None = None,
        vel_ned_m_s: ArrayLike | None = None,
        acc_ned_m_s2: ArrayLike | None = None,
        yaw_rad: float | None = None,
        yaw_rate_rad_s: float | None = None,
    ) -> None:
        """Set a local NED target (SET_POSITION_TARGET_LOCAL_NED); None = that part ignored.

        With a position, velocity and acceleration are feed-forwards; with only a velocity the
        position is free; with only an acceleration, thrust and tilt follow it directly.
        """
        t = self._touch(t_s)
        s = self._last_state
        changed = self._offboard.set_position(
            t, pos_ned_m, vel_ned_m_s, acc_ned_m_s2, yaw_rad, yaw_rate_rad_s,
            current_yaw_rad=self._tasks.hold_yaw if s is None else s[8],
            in_offboard=self._commander.mode is FlightMode.OFFBOARD,
        )
        self._kind_changed(changed)

    def set_actuator_target(self, t_s: float, u_torque: ArrayLike) -> None:
        """Set U1 [N], U2 [N], U3 [N], U4 [N m] of eq. (1) (torque interface).

        Turned into rotor speeds by ``rotor_maps.torque_inputs_to_rotor_speeds`` with the nominal
        airframe, bypassing the inner loops; only used while OFFBOARD and armed. U1 must be in
        [0, 2·4·T_max]; the allocation clips what the rotors cannot do.
        """
        t = self._touch(t_s)
        changed = self._offboard.set_actuator(t, u_torque, 8.0 * self.allocation.thrust_max_n)
        self._kind_changed(changed)

    def _kind_changed(self, changed: bool) -> None:
        if changed and self._commander.mode is FlightMode.OFFBOARD:
            self._reset_integrators(rates=False)

    def _reset_integrators(self, rates: bool = True) -> None:
        self._pos_control.reset()
        if rates:
            self._rate_control.reset()

    # ------------------------------------------------------------------ the step
    def _check_state(self, x16: ArrayLike) -> list[float]:
        arr = np.asarray(x16, dtype=float)
        if arr.shape != (16,):
            raise InputError(f"x16: expected shape (16,), got {arr.shape}")
        s: list[float] = arr.tolist()
        if not math.isfinite(sum(s)):
            raise InputError(f"x16: {s} is not finite")
        return s

    def update(
        self, t_s: float, x16: ArrayLike, dt_s: float, params: TrueParams | None = None
    ) -> NDArray[np.float64]:
        """Return [rad/s] the four rotor speed commands for plant state ``x16`` at ``t_s``.

        Runs the commander and the position loop at ``pos_loop_rate_hz``, the attitude loop at
        ``att_loop_rate_hz`` and the rate loop and the mixer every call (``dt_s`` [s] is the
        time since the last call). ``params`` are the plant's true parameters, used only by the
        ESC map from normalised commands to rotor speeds (the battery limits what a full
        command can reach); the controllers use the nominal airframe (AllocationModel).
        Disarmed: all zero (rotors stopped); armed on the ground and idle: ω_min.
        """
        t = float(t_s)
        dt = float(dt_s)
        if not (math.isfinite(t) and math.isfinite(dt) and 0.0 < dt <= 1.0):
            raise InputError(f"t_s, dt_s: {t_s!r}, {dt_s!r} must be finite with dt_s in (0, 1]")
        if type(x16) is np.ndarray and x16.shape == (16,):
            s: list[float] = x16.tolist()
            if not math.isfinite(sum(s)):
                raise InputError(f"x16: {s} is not finite")
        else:
            s = self._check_state(x16)
        self._t_s = t
        self._last_state = s
        esc = params if params is not None else self._nominal_params
        commander = self._commander

        pos_due = t >= self._pos_next_t - 1e-9
        if pos_due:
            self._pos_next_t = max(self._pos_next_t + self._pos_period_s,
                                   t + 0.5 * self._pos_period_s)
            if commander.update(t, s, self._thrust_out):
                self._reset_integrators()
            if commander.navigator is not None:
                commander.navigate(t, s)

        if not commander.armed:
            self._u = [0.0, 0.0, 0.0, 0.0]
            self._thrust_out = 0.0
            self._thrust_sp = 0.0
            self._omega = np.zeros(4)
            return self._omega

        offboard = commander.mode is _OFFBOARD
        kind = self._offboard.kind
        act = self._offboard.actuator
        if offboard and kind is OffboardKind.ACTUATOR and act is not None:
            return self._actuator_output(act, esc)

        if self._land.landed_state is _ON_GROUND and not offboard:
            # armed on the ground, not taking off: spin at idle (PX4 spool-up idle)
            self._reset_integrators()
            self._thrust_sp = 0.0
            self._q_sp = quat_from_euler_f(s[6], s[7], s[8])
            self._rates_sp = (0.0, 0.0, 0.0)
            self._att_next_t = -math.inf
            return self._mix_and_map(0.0, 0.0, 0.0, 0.0, esc)

        if offboard and (kind is OffboardKind.ATTITUDE or kind is OffboardKind.RATES):
            # attitude / rate setpoints act at once, not at the position-loop rate
            self._apply_attitude_target()
        elif pos_due:
            last = self._pos_last_t
            self._pos_last_t = t
            dt_pos = self._pos_period_s if last is None or not 0.0 < t - last < 1.0 else t - last
            self._outer_loop(t, s, dt_pos)

        roll, pitch = s[6], s[7]
        p_, q_, r_ = body_rates_from_euler_rates_f(roll, pitch, s[9], s[10], s[11])
        if not self._rates_direct and t >= self._att_next_t - 1e-9:
            self._att_next_t = max(self._att_next_t + self._att_period_s,
                                   t + 0.5 * self._att_period_s)
            q = quat_from_euler_f(roll, pitch, s[8])
            self._rates_sp = self._att_control.update(q, self._q_sp, self._yaw_rate_ff)
        mixer = self._mixer
        a_r, a_p, a_y = self._rate_control.update(
            self._rates_sp, p_, q_, r_, dt, self._land.landed_state is not _ON_GROUND,
            mixer.sat_pos, mixer.sat_neg)
        k = self._acc_to_cmd
        return self._mix_and_map(self._thrust_sp, a_r * k[0], a_p * k[1], a_y * k[2], esc)

    def _actuator_output(self, act: ActuatorTarget, esc: TrueParams) -> NDArray[np.float64]:
        """Return the rotor speeds of the torque interface's U1..U4 (inner loops bypassed)."""
        if act is not self._act_key or esc is not self._act_esc:
            # allocate once per setpoint (nominal vehicle, what a real controller knows);
            # the battery caps the reachable speed
            omega = np.asarray(torque_inputs_to_rotor_speeds(
                np.asarray(act.u_torque), self._airframe, None), dtype=float)
            np.minimum(omega, self._esc.omega_max(esc), out=omega)
            self._act_omega = omega
            self._act_key, self._act_esc = act, esc
        self._omega = self._act_omega.copy()
        self._thrust_out = clamp(
            (act.u_torque[0] - self._u1_min_n) / self._u1_per_norm_n, 0.0, 1.0
        )
        self._thrust_sp = self._thrust_out
        self._u = [self._thrust_out] * 4
        if self._rate_control.has_history:
            self._reset_integrators()
        return self._omega

    def _mix_and_map(
        self, thrust: float, m_r: float, m_p: float, m_y: float, esc: TrueParams
    ) -> NDArray[np.float64]:
        u0, u1, u2, u3 = self._mixer.mix(thrust, m_r, m_p, m_y)
        self._u = [u0, u1, u2, u3]
        self._thrust_out = 0.25 * (u0 + u1 + u2 + u3)
        self._omega = self._esc.speeds(u0, u1, u2, u3, esc)
        return self._omega

    def _outer_loop(self, t: float, s: list[float], dt: float) -> None:
        """Run the flight task of the mode and the position controller (at pos_loop_rate_hz)."""
        commander = self._commander
        self._rates_direct = False
        kind = self._offboard.kind
        if commander.mode is FlightMode.OFFBOARD and kind in (OffboardKind.ATTITUDE,
                                                             OffboardKind.RATES):
            self._apply_attitude_target()
            return
        sp = self._tasks.update(t, s, dt, commander.mode, self._params, self._offboard,
                                commander.armed, commander.home)
        if sp.takeoff_done:
            commander.takeoff_complete(t)
        self._pos_sp, self._vel_sp, self._acc_sp = sp.pos_ned_m, sp.vel_ned_m_s, sp.acc_ned_m_s2
        self._vel_sp, self._q_sp, self._thrust_sp = self._pos_control.update(
            s, sp.pos_ned_m, sp.vel_ned_m_s, sp.acc_ned_m_s2, sp.yaw_rad, dt, sp.thrust_max,
            sp.vel_xy_max_m_s)
        self._yaw_sp = sp.yaw_rad
        self._yaw_rate_ff = sp.yaw_rate_rad_s

    def _apply_attitude_target(self) -> None:
        """Track the offboard attitude or body-rate target (SET_ATTITUDE_TARGET semantics)."""
        tgt = self._offboard.attitude
        if tgt is None:
            return
        self._thrust_sp = tgt.thrust_norm
        self._pos_control.forget_velocity()
        if self._offboard.kind is OffboardKind.ATTITUDE:
            self._rates_direct = False
            self._q_sp = tgt.q_wxyz
            yr = tgt.body_rates_frd_rad_s[2]
            self._yaw_rate_ff = 0.0 if yr != yr else yr  # NaN: ignored
        else:
            self._rates_direct = True
            p, q, r = tgt.body_rates_frd_rad_s
            self._rates_sp = (0.0 if p != p else p, 0.0 if q != q else q, 0.0 if r != r else r)
