"""A PX4-like autopilot, pure and steppable: commander, offboard rules, cascade, mixer.

What PX4 runs on board, reduced to what the loopback vehicle needs (DESIGN.md, ``sim_bridge``):

- **commander**: disarmed / armed, landed states (MAV_LANDED_STATE), modes POSCTL-like position
  hold, AUTO.TAKEOFF, AUTO.LOITER, AUTO.LAND, AUTO.RTL, AUTO.MISSION and OFFBOARD (no manual
  modes: there is no RC); AUTO.MISSION flies the setpoints of an attached navigator
  (:class:`NavigatorHook`, ``sim_bridge.navigator``), which also reports geofence breaches;
  arming and disarming rules, auto-disarm after landing (COM_DISARM_LAND) and before
  take-off
  (COM_DISARM_PRFLT); the offboard "proof of life" rules of PX4_MAVLINK.md (stream > 2 Hz for
  > 1 s before OFFBOARD, no setpoint in the last 0.5 s = denied, loss for COM_OF_LOSS_T = failsafe
  COM_OBL_RC_ACT);
- **position controller** (PX4 ``mc_pos_control/PositionControl``): position P -> velocity PID ->
  acceleration -> body-z direction + collective thrust (hover-thrust scaling, tilt limit,
  anti-windup), run at ``pos_loop_rate_hz``;
- **attitude controller** (PX4 ``AttitudeControl``): P on the quaternion error with reduced yaw
  priority -> body-rate setpoints, limited to MC_*RATE_MAX;
- **rate controller** (PX4 ``RateControl``): PID with anti-windup against mixer saturation;
- **mixer**: quad-X in normalised rotor commands ``u_i = thrust_norm + roll/pitch/yaw mix``
  (docs/INTERFACES.md "Normalised thrust"), desaturated PX4 airmode-off style (reduce collective
  first, then roll/pitch, yaw last), mapped to rotor speeds by the physics helper.

The rate controller works in angular-acceleration units (rad/s² per rad/s), not PX4's normalised
torque: the gains then do not depend on the airframe, and the controller turns the acceleration
into torque with the nominal inertia and into normalised differential commands with the torque per
unit command of the nominal airframe (``AllocationModel``). This is the one deliberate deviation
from PX4's parameter units; parameters that PX4 gives in degrees stay in degrees (MC_*RATE_MAX in
deg/s, MPC_TILTMAX_AIR in deg), so that a PX4 user reads them as usual.

The autopilot sees the true state (no estimator). Everything is scalar Python on floats: it runs
at the physics rate (1 kHz) and must cost a few tens of microseconds per step.

Motor order and geometry (PX4 quad-X, INTERFACES.md): 1 front-right CCW, 2 rear-left CCW,
3 front-left CW, 4 rear-right CW; roll torque τ_x = L·U2, pitch τ_y = L·U3, yaw τ_z = U4 (eq. 1).
"""

from __future__ import annotations

import dataclasses
import logging
import math
from dataclasses import dataclass
from enum import IntEnum, StrEnum
from typing import TYPE_CHECKING, Any, Final, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pmpc_offboard.errors import ConfigError, InputError

if TYPE_CHECKING:
    from sim_bridge.physics import Airframe, TrueParams

__all__ = [
    "ATT_IGNORE_ATTITUDE",
    "ATT_IGNORE_PITCH_RATE",
    "ATT_IGNORE_ROLL_RATE",
    "ATT_IGNORE_THRUST",
    "ATT_IGNORE_YAW_RATE",
    "OFFBOARD_STREAM_MIN_DURATION_S",
    "OFFBOARD_STREAM_TIMEOUT_S",
    "ActuatorTarget",
    "AllocationModel",
    "AttitudeTarget",
    "Autopilot",
    "AutopilotParams",
    "CommandResult",
    "FlightMode",
    "LandedState",
    "NavInput",
    "NavOutput",
    "NavRequest",
    "NavSetpoint",
    "NavigatorHook",
    "PositionTarget",
    "SetpointKind",
]

_LOG = logging.getLogger(__name__)

G_M_S2: Final = 9.8  #: [m/s²] gravity of the paper (Sec. 4)

#: SET_ATTITUDE_TARGET type_mask bits (MAVLink ATTITUDE_TARGET_TYPEMASK).
ATT_IGNORE_ROLL_RATE: Final = 1
ATT_IGNORE_PITCH_RATE: Final = 2
ATT_IGNORE_YAW_RATE: Final = 4
ATT_IGNORE_THRUST: Final = 64
ATT_IGNORE_ATTITUDE: Final = 128
_ATT_KNOWN_BITS: Final = 1 | 2 | 4 | 32 | 64 | 128  # 32 = THRUST_BODY_SET, accepted and unused

#: [s] a setpoint stream with a gap longer than this is not "> 2 Hz" (PX4_MAVLINK.md).
OFFBOARD_STREAM_TIMEOUT_S: Final = 0.5
#: [s] the stream must already run for more than this before OFFBOARD is accepted.
OFFBOARD_STREAM_MIN_DURATION_S: Final = 1.0

#: Most the mixer may lower the collective to make room for yaw (PX4 mixYaw: 15 %).
_MIX_YAW_THRUST_REDUCTION_MAX: Final = 0.15

_DEG: Final = math.pi / 180.0
#: [m/s²] deceleration of the take-off climb profile before the take-off height.
_TKO_DECEL_M_S2: Final = 1.0


class FlightMode(StrEnum):
    """Flight modes of the simulated vehicle, named like PX4's (no manual modes: there is no RC)."""

    POSCTL = "POSCTL"
    AUTO_TAKEOFF = "AUTO.TAKEOFF"
    AUTO_LOITER = "AUTO.LOITER"
    AUTO_LAND = "AUTO.LAND"
    AUTO_RTL = "AUTO.RTL"
    AUTO_MISSION = "AUTO.MISSION"
    OFFBOARD = "OFFBOARD"

    @property
    def px4_main_mode(self) -> int:
        """Return PX4's main mode number (POSCTL 3, AUTO 4, OFFBOARD 6)."""
        return _PX4_MODES[self][0]

    @property
    def px4_sub_mode(self) -> int:
        """Return PX4's AUTO sub mode (TAKEOFF 2, LOITER 3, MISSION 4, RTL 5, LAND 6; else 0)."""
        return _PX4_MODES[self][1]

    @property
    def px4_custom_mode(self) -> int:
        """Return HEARTBEAT.custom_mode = (main_mode << 16) | (sub_mode << 24)."""
        main, sub = _PX4_MODES[self]
        return (main << 16) | (sub << 24)

    @classmethod
    def from_px4(cls, main_mode: int, sub_mode: int = 0) -> FlightMode:
        """Return the mode of PX4's (main, sub) numbers; InputError if this vehicle lacks it."""
        main, sub = int(main_mode), int(sub_mode)
        if main == 4:
            for mode, (m, s) in _PX4_MODES.items():
                if m == 4 and s == sub:
                    return mode
        else:
            for mode, (m, _) in _PX4_MODES.items():
                if m == main:
                    return mode
        raise InputError(f"PX4 mode main={main} sub={sub}: not supported by this vehicle")

    @classmethod
    def from_custom_mode(cls, custom_mode: int) -> FlightMode:
        """Return the mode of a HEARTBEAT ``custom_mode``; InputError if unsupported."""
        c = int(custom_mode)
        return cls.from_px4((c >> 16) & 0xFF, (c >> 24) & 0xFF)


_PX4_MODES: Final[dict[FlightMode, tuple[int, int]]] = {
    FlightMode.POSCTL: (3, 0),
    FlightMode.AUTO_TAKEOFF: (4, 2),
    FlightMode.AUTO_LOITER: (4, 3),
    FlightMode.AUTO_MISSION: (4, 4),
    FlightMode.AUTO_RTL: (4, 5),
    FlightMode.AUTO_LAND: (4, 6),
    FlightMode.OFFBOARD: (6, 0),
}


class CommandResult(IntEnum):
    """Outcome of a commander request, with MAV_RESULT values (for COMMAND_ACK)."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4
    IN_PROGRESS = 5


class LandedState(IntEnum):
    """MAV_LANDED_STATE values (EXTENDED_SYS_STATE.landed_state)."""

    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


#: COM_OBL_RC_ACT values (PX4) -> the mode this vehicle falls back to. There is no altitude or
#: manual mode here: 1 (altitude) and 2 (manual) fall back to position hold, like 0.
_OBL_ACTIONS: Final[dict[int, FlightMode]] = {
    0: FlightMode.POSCTL,
    1: FlightMode.POSCTL,
    2: FlightMode.POSCTL,
    3: FlightMode.AUTO_RTL,
    4: FlightMode.AUTO_LAND,
    5: FlightMode.AUTO_LOITER,
}


def _f(default: float, doc: str) -> Any:
    return dataclasses.field(default=default, metadata={"doc": doc})


@dataclass(frozen=True)
class AutopilotParams:
    """PX4-named autopilot parameters, tuned for the paper's airframe (Sec. 4).

    The airframe is unusual: 70 g with I = 3.4e-3 kg m² per axis gives slow attitude dynamics
    (about 20 rad/s² of roll acceleration at hover). Gains were tuned in this simulator for a 10°
    attitude step that settles within 0.5 s and position hold in a 2 m/s wind
    (tests/sim_bridge/test_autopilot.py). Rate gains are in angular-acceleration units
    ([rad/s² per rad/s], [rad/s² per rad], [rad/s² per rad/s²]); see the module docstring.
    Upper-case fields are PX4 parameters (``as_dict`` serves them to a MAVLink param server);
    lower-case fields configure this simulator only.
    """

    # attitude P (PX4 AttitudeControl) [1/s]
    MC_ROLL_P: float = _f(7.0, "[1/s] roll attitude error -> roll rate setpoint")
    MC_PITCH_P: float = _f(7.0, "[1/s] pitch attitude error -> pitch rate setpoint")
    MC_YAW_P: float = _f(3.0, "[1/s] yaw attitude error -> yaw rate setpoint")
    MC_ROLLRATE_MAX: float = _f(220.0, "[deg/s] roll rate setpoint limit")
    MC_PITCHRATE_MAX: float = _f(220.0, "[deg/s] pitch rate setpoint limit")
    MC_YAWRATE_MAX: float = _f(100.0, "[deg/s] yaw rate setpoint limit")
    # rate PID (PX4 RateControl), in angular-acceleration units
    MC_ROLLRATE_P: float = _f(28.0, "[rad/s² / (rad/s)] roll rate P")
    MC_ROLLRATE_I: float = _f(20.0, "[rad/s² / rad] roll rate I")
    MC_ROLLRATE_D: float = _f(0.3, "[rad/s² / (rad/s²)] roll rate D")
    MC_PITCHRATE_P: float = _f(28.0, "[rad/s² / (rad/s)] pitch rate P")
    MC_PITCHRATE_I: float = _f(20.0, "[rad/s² / rad] pitch rate I")
    MC_PITCHRATE_D: float = _f(0.3, "[rad/s² / (rad/s²)] pitch rate D")
    MC_YAWRATE_P: float = _f(12.0, "[rad/s² / (rad/s)] yaw rate P")
    MC_YAWRATE_I: float = _f(5.0, "[rad/s² / rad] yaw rate I")
    MC_YAWRATE_D: float = _f(0.0, "[rad/s² / (rad/s²)] yaw rate D")
    MC_RR_INT_LIM: float = _f(10.0, "[rad/s²] roll rate integrator limit")
    MC_PR_INT_LIM: float = _f(10.0, "[rad/s²] pitch rate integrator limit")
    MC_YR_INT_LIM: float = _f(5.0, "[rad/s²] yaw rate integrator limit")
    MC_DTERM_CUTOFF: float = _f(30.0, "[Hz] low-pass cutoff of the rate derivative")
    # position controller (PX4 PositionControl)
    MPC_XY_P: float = _f(1.0, "[1/s] horizontal position error -> velocity setpoint")
    MPC_XY_VEL_P_ACC: float = _f(3.0, "[m/s² / (m/s)] horizontal velocity P")
    MPC_XY_VEL_I_ACC: float = _f(2.0, "[m/s² / m] horizontal velocity I")
    MPC_XY_VEL_D_ACC: float = _f(0.1, "[m/s² / (m/s²)] horizontal velocity D")
    MPC_Z_P: float = _f(1.2, "[1/s] vertical position error -> velocity setpoint")
    MPC_Z_VEL_P_ACC: float = _f(6.0, "[m/s² / (m/s)] vertical velocity P")
    MPC_Z_VEL_I_ACC: float = _f(3.0, "[m/s² / m] vertical velocity I")
    MPC_Z_VEL_D_ACC: float = _f(0.0, "[m/s² / (m/s²)] vertical velocity D")
    MPC_THR_HOVER: float = _f(0.33, "[0..1] hover thrust (collective normalised thrust)")
    MPC_THR_MIN: float = _f(0.08, "[0..1] minimum collective thrust in the air")
    MPC_THR_MAX: float = _f(1.0, "[0..1] maximum collective thrust")
    MPC_TILTMAX_AIR: float = _f(35.0, "[deg] maximum tilt in position-controlled flight")
    MPC_XY_VEL_MAX: float = _f(3.0, "[m/s] maximum horizontal velocity setpoint")
    MPC_XY_CRUISE: float = _f(2.0, "[m/s] horizontal speed of AUTO modes (RTL)")
    MPC_Z_VEL_MAX_UP: float = _f(2.0, "[m/s] maximum climb rate setpoint")
    MPC_Z_VEL_MAX_DN: float = _f(1.5, "[m/s] maximum descent rate setpoint")
    MPC_TKO_SPEED: float = _f(1.5, "[m/s] take-off climb rate")
    MPC_LAND_SPEED: float = _f(0.7, "[m/s] landing descent rate")
    MIS_TAKEOFF_ALT: float = _f(2.5, "[m] default take-off height above home")
    RTL_RETURN_ALT: float = _f(5.0, "[m] minimum height above home for the return leg of RTL")
    NAV_ACC_RAD: float = _f(0.5, "[m] horizontal acceptance radius (RTL home reached)")
    # commander
    COM_OF_LOSS_T: float = _f(1.0, "[s] offboard setpoint loss timeout")
    COM_OBL_RC_ACT: int = _f(0, "offboard loss action: 0 position, 1 altitude, 2 manual, "
                                "3 RTL, 4 land, 5 hold (1 and 2 fall back to position here)")
    COM_DISARM_LAND: float = _f(2.0, "[s] auto-disarm delay after landing (<= 0: never)")
    COM_DISARM_PRFLT: float = _f(10.0, "[s] auto-disarm if no take-off after arming (<= 0: never)")
    # land detector (PX4 land_detector)
    LNDMC_Z_VEL_MAX: float = _f(0.25, "[m/s] vertical speed below which the vehicle may be landed")
    LNDMC_XY_VEL_MAX: float = _f(1.5, "[m/s] horizontal speed below which it may be landed")
    LNDMC_ROT_MAX: float = _f(20.0, "[deg/s] body rate below which it may be landed")
    LNDMC_TRIG_TIME: float = _f(1.0, "[s] time 'maybe landed' must hold before 'landed'")
    # simulator only (not PX4 parameters)
    pos_loop_rate_hz: float = _f(100.0, "[Hz] rate of the position controller and commander")
    att_loop_rate_hz: float = _f(250.0, "[Hz] rate of the attitude controller (rates: every step)")

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name == "COM_OBL_RC_ACT":
                if isinstance(v, bool) or not isinstance(v, int | np.integer) or (
                    v not in _OBL_ACTIONS
                ):
                    raise ConfigError(f"COM_OBL_RC_ACT: {v!r} is not one of {sorted(_OBL_ACTIONS)}")
                continue
            if isinstance(v, bool) or not isinstance(v, int | float | np.floating | np.integer):
                raise ConfigError(f"{f.name}: {v!r} is not a number")
            if not math.isfinite(float(v)):
                raise ConfigError(f"{f.name}: {v!r} is not finite")
            if f.name in ("COM_DISARM_LAND", "COM_DISARM_PRFLT"):
                continue  # <= 0 disables, as in PX4
            if f.name.endswith(("_I", "_D", "_D_ACC", "_I_ACC")):
                if v < 0.0:
                    raise ConfigError(f"{f.name}: {v!r} must be >= 0")
            elif not v > 0.0:
                raise ConfigError(f"{f.name}: {v!r} must be > 0")
        for name in ("MPC_THR_HOVER", "MPC_THR_MIN", "MPC_THR_MAX"):
            if not 0.0 < getattr(self, name) <= 1.0:
                raise ConfigError(f"{name}: {getattr(self, name)!r} must be in (0, 1]")
        if not self.MPC_THR_MIN < self.MPC_THR_HOVER < self.MPC_THR_MAX:
            raise ConfigError(
                f"MPC_THR_HOVER: {self.MPC_THR_HOVER} must lie between MPC_THR_MIN "
                f"{self.MPC_THR_MIN} and MPC_THR_MAX {self.MPC_THR_MAX}"
            )
        if not self.MPC_TILTMAX_AIR < 89.0:
            raise ConfigError(f"MPC_TILTMAX_AIR: {self.MPC_TILTMAX_AIR} deg must be < 89")
        for name in ("pos_loop_rate_hz", "att_loop_rate_hz"):
            if not 1.0 <= getattr(self, name) <= 10_000.0:
                raise ConfigError(f"{name}: {getattr(self, name)} must be in [1, 10000]")

    def as_dict(self) -> dict[str, float | int]:
        """Return the PX4 parameters by name (ints for integer parameters), for a param server."""
        out: dict[str, float | int] = {}
        for f in dataclasses.fields(self):
            if f.name.isupper():
                v = getattr(self, f.name)
                out[f.name] = int(v) if f.name == "COM_OBL_RC_ACT" else float(v)
        return out

    def with_param(self, name: str, value: float | int) -> AutopilotParams:
        """Return a copy with one parameter changed; ConfigError if unknown or out of range."""
        names = {f.name for f in dataclasses.fields(self)}
        if name not in names:
            raise ConfigError(f"{name}: no such autopilot parameter")
        try:
            fv = float(value)
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"{name}: {value!r} is not a number") from exc
        if name == "COM_OBL_RC_ACT":
            if not math.isfinite(fv) or fv != int(fv):
                raise ConfigError(f"COM_OBL_RC_ACT: {value!r} is not an integer")
            return dataclasses.replace(self, COM_OBL_RC_ACT=int(fv))
        kwargs: dict[str, Any] = {name: fv}
        return dataclasses.replace(self, **kwargs)

    @staticmethod
    def describe(name: str) -> str:
        """Return the documentation (unit and meaning) of a parameter; ConfigError if unknown."""
        for f in dataclasses.fields(AutopilotParams):
            if f.name == name:
                return str(f.metadata.get("doc", ""))
        raise ConfigError(f"{name}: no such autopilot parameter")


@dataclass(frozen=True)
class AllocationModel:
    """What the controllers know of the airframe: nominal constants of the mixer and allocation.

    Rotor thrust is affine in the normalised command, ``T_i = thrust_min_n + u_i (thrust_max_n -
    thrust_min_n)`` (INTERFACES.md); the torque of a unit differential command follows from the
    quad-X geometry: ``τ_x = 4 · arm_roll_m · ΔT · m_roll`` and so on, with ΔT = T_max - T_min.
    """

    mass_kg: float  #: [kg] nominal mass
    inertia_kg_m2: tuple[float, float, float]  #: [kg m²] nominal principal inertia Ix, Iy, Iz
    arm_roll_m: float  #: [m] lateral distance of each rotor from the x axis (roll moment arm)
    arm_pitch_m: float  #: [m] longitudinal distance of each rotor from the y axis
    yaw_moment_per_thrust_m: float  #: [m] rotor drag torque per newton of its thrust (k_m / k_f)
    thrust_min_n: float  #: [N] one rotor's thrust at u = 0 (ω_min)
    thrust_max_n: float  #: [N] one rotor's thrust at u = 1 (ω_max, nominal battery)

    def __post_init__(self) -> None:
        for name in ("mass_kg", "arm_roll_m", "arm_pitch_m", "yaw_moment_per_thrust_m",
                     "thrust_max_n"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ConfigError(f"AllocationModel.{name}: {v!r} must be finite and > 0")
        if not (math.isfinite(self.thrust_min_n) and 0.0 <= self.thrust_min_n < self.thrust_max_n):
            raise ConfigError(f"AllocationModel.thrust_min_n: {self.thrust_min_n!r} must be in "
                              f"[0, thrust_max_n)")
        if len(self.inertia_kg_m2) != 3 or not all(
            math.isfinite(v) and v > 0.0 for v in self.inertia_kg_m2
        ):
            raise ConfigError(f"AllocationModel.inertia_kg_m2: {self.inertia_kg_m2!r} must be "
                              f"three finite values > 0")

    @property
    def hover_thrust_norm(self) -> float:
        """Return the normalised collective thrust that holds the nominal mass (0..1)."""
        t_rotor = self.mass_kg * G_M_S2 / 4.0
        return (t_rotor - self.thrust_min_n) / (self.thrust_max_n - self.thrust_min_n)

    @property
    def torque_per_command_n_m(self) -> tuple[float, float, float]:
        """Return [N m] roll, pitch, yaw torque of a unit normalised differential command."""
        dt = 4.0 * (self.thrust_max_n - self.thrust_min_n)
        return (dt * self.arm_roll_m, dt * self.arm_pitch_m, dt * self.yaw_moment_per_thrust_m)

    @staticmethod
    def from_airframe(airframe: Airframe) -> AllocationModel:
        """Return the nominal allocation model of a ``sim_bridge.physics.Airframe``.

        Rotors sit at (±L/√2, ±L/√2) in FRD (physics module docstring), so both moment arms are
        L/√2; the drag torque per newton is κ = ``torque_thrust_ratio_m``.
        """
        k_f = float(airframe.k_thrust)
        d = float(airframe.arm_length_m) / math.sqrt(2.0)
        ix, iy, iz = (float(v) for v in airframe.inertia_kg_m2)
        return AllocationModel(
            mass_kg=float(airframe.mass_kg),
            inertia_kg_m2=(ix, iy, iz),
            arm_roll_m=d,
            arm_pitch_m=d,
            yaw_moment_per_thrust_m=float(airframe.torque_thrust_ratio_m),
            thrust_min_n=k_f * float(airframe.omega_min_rad_s) ** 2,
            thrust_max_n=k_f * float(airframe.omega_max_rad_s) ** 2,
        )


@dataclass(frozen=True)
class AttitudeTarget:
    """An attitude / body-rate / thrust target with SET_ATTITUDE_TARGET semantics."""

    t_s: float  #: [s] simulation time it was set
    q_wxyz: tuple[float, float, float, float]  #: attitude FRD->NED; NaN when ignored
    body_rates_frd_rad_s: tuple[float, float, float]  #: [rad/s] FRD; NaN per ignored axis
    thrust_norm: float  #: [0..1] collective normalised thrust
    type_mask: int  #: SET_ATTITUDE_TARGET type_mask (1/2/4 rates, 64 thrust, 128 attitude ignored)


@dataclass(frozen=True)
class PositionTarget:
    """A local NED position / velocity / acceleration target; None = not controlled."""

    t_s: float  #: [s] simulation time it was set
    pos_ned_m: tuple[float, float, float] | None  #: [m] NED position
    vel_ned_m_s: tuple[float, float, float] | None  #: [m/s] NED velocity (feed-forward with pos)
    acc_ned_m_s2: tuple[float, float, float] | None  #: [m/s²] NED acceleration feed-forward
    yaw_rad: float | None  #: [rad] heading; None holds the current heading
    yaw_rate_rad_s: float | None  #: [rad/s] heading rate (used when yaw_rad is None)


@dataclass(frozen=True)
class ActuatorTarget:
    """Direct forces and torques of eq. (1) for the paper-faithful torque interface."""

    t_s: float  #: [s] simulation time it was set
    u_torque: tuple[float, float, float, float]  #: [U1 N, U2 N, U3 N, U4 N m]


class SetpointKind(IntEnum):
    """What a navigator setpoint asks of the controllers (PX4 position_setpoint.type)."""

    POSITION = 0
    TAKEOFF = 1
    LAND = 2
    IDLE = 3


@dataclass(frozen=True)
class NavSetpoint:
    """A navigator's setpoint in local NED: position (TAKEOFF: target height; LAND: x, y)."""

    kind: SetpointKind
    pos_ned_m: tuple[float, float, float]
    vel_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw_rad: float = 0.0
    #: [m/s] horizontal speed limit of the position controller (PX4: the cruise speed in AUTO).
    speed_xy_m_s: float = math.inf


@dataclass(frozen=True)
class NavRequest:
    """A mode change or a flight termination the navigator asks the commander for.

    ``mode``: AUTO_LOITER, AUTO_RTL or AUTO_LAND; ``failsafe``: the reason reported (None: none).
    """

    mode: FlightMode | None = None
    terminate: bool = False
    failsafe: str | None = None


@dataclass(frozen=True)
class NavInput:
    """What the navigator sees each commander step."""

    state: list[float]
    armed: bool
    landed: bool
    mode: FlightMode
    home_ned_m: tuple[float, float, float] | None
    params: AutopilotParams


@dataclass(frozen=True)
class NavOutput:
    """The navigator's answer: the AUTO.MISSION setpoint (None outside it) and a request."""

    setpoint: NavSetpoint | None = None
    request: NavRequest | None = None


class NavigatorHook(Protocol):
    """The mission executor the autopilot steps at the commander rate (``sim_bridge.navigator``)."""

    def mission_available(self) -> bool:
        """Return True if a valid mission may start (AUTO.MISSION is refused otherwise)."""
        ...

    def update(self, t_s: float, inp: NavInput) -> NavOutput:
        """Advance to ``t_s`` and return the setpoint and any request."""
        ...


# --- scalar quaternion helpers (floats only: they run at 1 kHz) ---------------------------------

_Q = tuple[float, float, float, float]
_V = tuple[float, float, float]


def _qmul(a: _Q, b: _Q) -> _Q:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def _qconj(q: _Q) -> _Q:
    return (q[0], -q[1], -q[2], -q[3])


def _qnormalize(q: _Q) -> _Q:
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


def _q_dcm_z(q: _Q) -> _V:
    """Return the third column of R(q) (body z axis in the world frame)."""
    w, x, y, z = q
    return (2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y))


def _q_from_euler(roll: float, pitch: float, yaw: float) -> _Q:
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def _q_between(src: _V, dst: _V) -> _Q:
    """Return the shortest rotation taking unit ``src`` to ``dst`` (PX4 Quaternion(v1, v2))."""
    cx = src[1] * dst[2] - src[2] * dst[1]
    cy = src[2] * dst[0] - src[0] * dst[2]
    cz = src[0] * dst[1] - src[1] * dst[0]
    dot = src[0] * dst[0] + src[1] * dst[1] + src[2] * dst[2]
    if cx * cx + cy * cy + cz * cz < 1e-10 and dot < 0.0:
        # 180°: rotate about the axis most orthogonal to src
        ax, ay, az = abs(src[0]), abs(src[1]), abs(src[2])
        if ax < ay:
            o = (1.0, 0.0, 0.0) if ax < az else (0.0, 0.0, 1.0)
        else:
            o = (0.0, 1.0, 0.0) if ay < az else (0.0, 0.0, 1.0)
        cx = src[1] * o[2] - src[2] * o[1]
        cy = src[2] * o[0] - src[0] * o[2]
        cz = src[0] * o[1] - src[1] * o[0]
        return _qnormalize((0.0, cx, cy, cz))
    return _qnormalize((dot + 1.0, cx, cy, cz))


def _q_from_body_z_yaw(bz: _V, yaw: float) -> _Q:
    """Return the attitude with body z axis ``bz`` (unit, NED) and heading ``yaw`` [rad].

    PX4 ``ControlMath::bodyzToAttitude``.
    """
    # y_C: the horizontal axis perpendicular to the heading
    ycx, ycy = -math.sin(yaw), math.cos(yaw)
    # body_x = y_C x body_z
    bx = (ycy * bz[2], -ycx * bz[2], ycx * bz[1] - ycy * bz[0])
    if bz[2] < 0.0:
        bx = (-bx[0], -bx[1], -bx[2])
    n = math.sqrt(bx[0] * bx[0] + bx[1] * bx[1] + bx[2] * bx[2])
    if n < 1e-8:  # thrust horizontal: any x axis in the vertical plane
        bx = (0.0, 0.0, 1.0)
        n = 1.0
    bx = (bx[0] / n, bx[1] / n, bx[2] / n)
    # body_y = body_z x body_x
    by = (
        bz[1] * bx[2] - bz[2] * bx[1],
        bz[2] * bx[0] - bz[0] * bx[2],
        bz[0] * bx[1] - bz[1] * bx[0],
    )
    # R = [bx by bz] (columns) -> quaternion (Shepperd)
    r00, r10, r20 = bx
    r01, r11, r21 = by
    r02, r12, r22 = bz
    tr = r00 + r11 + r22
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = (0.25 * s, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s)
    elif r00 > r11 and r00 > r22:
        s = 2.0 * math.sqrt(1.0 + r00 - r11 - r22)
        q = ((r21 - r12) / s, 0.25 * s, (r01 + r10) / s, (r02 + r20) / s)
    elif r11 > r22:
        s = 2.0 * math.sqrt(1.0 + r11 - r00 - r22)
        q = ((r02 - r20) / s, (r01 + r10) / s, 0.25 * s, (r12 + r21) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + r22 - r00 - r11)
        q = ((r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, 0.25 * s)
    q = _qnormalize(q)
    return q if q[0] >= 0.0 else (-q[0], -q[1], -q[2], -q[3])


def _clamp(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else hi if v > hi else v


def _finite_vec(name: str, value: ArrayLike | None, n: int) -> tuple[float, ...] | None:
    if value is None:
        return None
    try:
        arr = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name}: {value!r} is not a vector of {n} numbers") from exc
    if arr.shape != (n,):
        raise InputError(f"{name}: expected {n} values, got shape {np.shape(value)}")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{name}: {arr.tolist()} is not finite")
    return tuple(float(v) for v in arr)


def _finite_scalar(name: str, value: float) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name}: {value!r} is not a number") from exc
    if not math.isfinite(v):
        raise InputError(f"{name}: {value!r} is not finite")
    return v


_ON_GROUND: Final = LandedState.ON_GROUND
_OFFBOARD: Final = FlightMode.OFFBOARD
_INV_400_DEG: Final = 1.0 / (400.0 * _DEG)


class _Kind(StrEnum):
    """Which offboard setpoint type drives the vehicle (the last one set wins, like PX4)."""

    POSITION = "position"
    ATTITUDE = "attitude"
    RATES = "rates"
    ACTUATOR = "actuator"


class Autopilot:
    """PX4-like commander and controllers, stepped by ``update(t_s, x16, dt_s)``.

    Every setter takes the simulation time ``t_s`` [s] at which the request arrives; the
    commander's timing rules (offboard stream, loss, auto-disarm) use these times and the ``t_s``
    of ``update``. Requests return a ``CommandResult`` (an expected outcome, not an exception);
    malformed input (non-finite, wrong shape, out of range) raises ``InputError``.
    """

    def __init__(
        self,
        params: AutopilotParams | None = None,
        airframe: Airframe | None = None,
        *,
        allocation: AllocationModel | None = None,
    ) -> None:
        """Build an autopilot for ``airframe`` (default: the paper's, ``physics.Airframe()``)."""
        from sim_bridge import physics

        self._physics = physics
        self._airframe: Airframe = airframe if airframe is not None else physics.Airframe()
        self._nominal_params: TrueParams = physics.TrueParams.nominal(self._airframe)
        self.allocation = (
            allocation if allocation is not None else AllocationModel.from_airframe(self._airframe)
        )
        self._params = params if params is not None else AutopilotParams()
        self._esc_key: TrueParams | None = None
        self._act_key: ActuatorTarget | None = None
        self._act_esc: TrueParams | None = None
        self._act_omega = np.zeros(4)
        self._esc_cache = (0.0, 0.0)
        self._navigator: NavigatorHook | None = None
        self._apply_params()
        self.reset()

    def attach_navigator(self, navigator: NavigatorHook | None) -> None:
        """Attach the mission executor AUTO.MISSION flies (None detaches it)."""
        self._navigator = navigator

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
        rp = 0.5 * (p.MC_ROLL_P + p.MC_PITCH_P)
        self._att_gain = (p.MC_ROLL_P, p.MC_PITCH_P, rp)
        self._yaw_w = _clamp(p.MC_YAW_P / rp, 0.0, 1.0)
        self._rate_max = (p.MC_ROLLRATE_MAX * _DEG, p.MC_PITCHRATE_MAX * _DEG,
                          p.MC_YAWRATE_MAX * _DEG)
        self._rate_p = (p.MC_ROLLRATE_P, p.MC_PITCHRATE_P, p.MC_YAWRATE_P)
        self._rate_i = (p.MC_ROLLRATE_I, p.MC_PITCHRATE_I, p.MC_YAWRATE_I)
        self._rate_d = (p.MC_ROLLRATE_D, p.MC_PITCHRATE_D, p.MC_YAWRATE_D)
        self._rate_int_lim = (p.MC_RR_INT_LIM, p.MC_PR_INT_LIM, p.MC_YR_INT_LIM)
        self._dterm_tau_s = 1.0 / (2.0 * math.pi * p.MC_DTERM_CUTOFF)
        eff = a.torque_per_command_n_m
        # angular acceleration -> normalised differential command
        self._acc_to_cmd = tuple(a.inertia_kg_m2[i] / eff[i] for i in range(3))
        tilt = p.MPC_TILTMAX_AIR * _DEG
        self._cos_tilt_max, self._sin_tilt_max, self._tan_tilt_max = (
            math.cos(tilt), math.sin(tilt), math.tan(tilt))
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
        t = _finite_scalar("t_s", t_s)
        self._t_s = t
        self._armed = False
        self._mode = FlightMode.POSCTL
        self._landed_state = LandedState.ON_GROUND
        self._failsafe: str | None = None
        self._home: _V | None = None
        self._ground_z = 0.0
        self._armed_t_s = t
        self._landed_t_s = t
        self._maybe_landed_since: float | None = None
        self._ground_contact_since: float | None = None
        self._land_thrust_scale = 1.0
        self._takeoff_alt_m: float | None = None
        self._nav_sp: NavSetpoint | None = None
        self._takeoff_target: _V | None = None
        self._z_sp_ramp = 0.0
        self._rtl_phase = 0
        self._rtl_sp: _V = (0.0, 0.0, 0.0)
        self._hold_pos: _V = (0.0, 0.0, 0.0)
        self._hold_yaw = 0.0
        # offboard stream
        self._kind: _Kind | None = None
        self._sp_last_t: float | None = None
        self._sp_stream_start_t = t
        self._pos_target: PositionTarget | None = None
        self._att_target: AttitudeTarget | None = None
        self._act_target: ActuatorTarget | None = None
        self._offb_yaw = 0.0
        self._offb_thrust = self._params.MPC_THR_HOVER
        # position controller
        self._pos_next_t = -math.inf
        self._pos_last_t: float | None = None
        self._att_next_t = -math.inf
        self._vel_int = [0.0, 0.0, 0.0]
        self._vel_prev: _V | None = None
        self._vel_dot = [0.0, 0.0, 0.0]
        self._pos_sp: _V = (math.nan, math.nan, math.nan)
        self._vel_sp: _V = (math.nan, math.nan, math.nan)
        self._acc_sp: _V = (math.nan, math.nan, math.nan)
        # attitude / rates setpoints (what the inner loops track)
        self._q_sp: _Q = (1.0, 0.0, 0.0, 0.0)
        self._yaw_sp = 0.0
        self._yaw_rate_ff = 0.0
        self._thrust_sp = 0.0
        self._rates_sp: _V = (0.0, 0.0, 0.0)
        self._rates_direct = False
        # rate controller
        self._rate_int = [0.0, 0.0, 0.0]
        self._rates_prev: _V | None = None
        self._ang_acc_f = [0.0, 0.0, 0.0]
        self._sat_pos = [False, False, False]
        self._sat_neg = [False, False, False]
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
            self._armed = True
            self._armed_t_s = t
            self._landed_state = LandedState.IN_AIR
            home = _finite_vec("home_ned_m", home_ned_m, 3)
            self._home = (s[0], s[1], 0.0) if home is None else (home[0], home[1], home[2])
            self._ground_z = self._home[2]
            self._mode = FlightMode.AUTO_LOITER
            self._hold_pos = (s[0], s[1], s[2])
            self._hold_yaw = s[8]
            self._thrust_sp = self._params.MPC_THR_HOVER
            self._q_sp = _q_from_euler(s[6], s[7], s[8])
            self._yaw_sp = s[8]

    @property
    def t_s(self) -> float:
        """Return [s] the time of the last update or request."""
        return self._t_s

    @property
    def mode(self) -> FlightMode:
        """Return the flight mode."""
        return self._mode

    @property
    def armed(self) -> bool:
        """Return True when armed."""
        return self._armed

    @property
    def landed_state(self) -> LandedState:
        """Return the land detector's state (MAV_LANDED_STATE)."""
        return self._landed_state

    @property
    def in_air(self) -> bool:
        """Return True unless the land detector says the vehicle is on the ground."""
        return self._landed_state is not LandedState.ON_GROUND

    @property
    def failsafe(self) -> str | None:
        """Return the active failsafe reason (e.g. ``"offboard_loss"``) or None."""
        return self._failsafe

    @property
    def home_ned_m(self) -> tuple[float, float, float] | None:
        """Return [m] the home position (NED, set at arming) or None before the first arming."""
        return self._home

    @property
    def offboard_stream_ok(self) -> bool:
        """Return True when the setpoint stream would allow OFFBOARD at the current time."""
        return self._stream_ok(self._t_s)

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
        if not self._position_controlled():
            return None

        def opt(v: _V) -> tuple[float, float, float] | None:
            return None if all(math.isnan(c) for c in v) else v

        return PositionTarget(self._t_s, opt(self._pos_sp), opt(self._vel_sp), opt(self._acc_sp),
                              self._yaw_sp, self._yaw_rate_ff)

    @property
    def offboard_setpoint(self) -> PositionTarget | AttitudeTarget | ActuatorTarget | None:
        """Return the last offboard setpoint received (of the kind now in use) or None."""
        if self._kind is _Kind.POSITION:
            return self._pos_target
        if self._kind in (_Kind.ATTITUDE, _Kind.RATES):
            return self._att_target
        if self._kind is _Kind.ACTUATOR:
            return self._act_target
        return None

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
        t = _finite_scalar("t_s", t_s)
        if t < 0.0:
            raise InputError(f"t_s: {t} must be >= 0")
        self._t_s = max(self._t_s, t)
        return t

    def arm(self, t_s: float, force: bool = False) -> CommandResult:
        """Arm (MAV_CMD_COMPONENT_ARM_DISARM 1); home is set here.

        DENIED (unless ``force``) in AUTO.RTL / AUTO.LAND, in OFFBOARD without a live setpoint
        stream, or when tilted more than 60°.
        """
        t = self._touch(t_s)
        if self._armed:
            return CommandResult.ACCEPTED
        if not force:
            if self._mode in (FlightMode.AUTO_LAND, FlightMode.AUTO_RTL):
                _LOG.info("arming denied: not in a mode that allows arming (%s)", self._mode)
                return CommandResult.DENIED
            if self._mode is FlightMode.OFFBOARD and not self._stream_ok(t):
                _LOG.info("arming denied: OFFBOARD without offboard setpoints")
                return CommandResult.DENIED
            if self._mode is FlightMode.AUTO_MISSION and not self._mission_available():
                _LOG.info("arming denied: AUTO.MISSION without a valid mission")
                return CommandResult.DENIED
            s = self._last_state
            if s is not None and math.cos(s[6]) * math.cos(s[7]) < 0.5:
                _LOG.info("arming denied: vehicle tilted")
                return CommandResult.DENIED
        self._armed = True
        self._armed_t_s = t
        self._failsafe = None
        s = self._last_state
        if s is not None:
            self._home = (s[0], s[1], s[2])
            self._ground_z = s[2]
            self._hold_pos = (s[0], s[1], s[2])
            self._hold_yaw = s[8]
        elif self._home is None:
            self._home = (0.0, 0.0, 0.0)
        self._reset_integrators()
        if self._mode is FlightMode.AUTO_TAKEOFF:
            self._start_takeoff(self._takeoff_alt_m)
        _LOG.info("armed at t=%.3f s in %s", t, self._mode)
        return CommandResult.ACCEPTED

    def disarm(self, t_s: float, force: bool = False) -> CommandResult:
        """Disarm (MAV_CMD_COMPONENT_ARM_DISARM 0); DENIED in the air unless ``force``."""
        self._touch(t_s)
        if not self._armed:
            return CommandResult.ACCEPTED
        if self.in_air and not force:
            _LOG.info("disarm denied: vehicle in the air")
            return CommandResult.DENIED
        self._do_disarm("commanded" + (" (forced)" if force else ""))
        return CommandResult.ACCEPTED

    def set_mode(self, t_s: float, mode: FlightMode | str) -> CommandResult:
        """Switch flight mode (MAV_CMD_DO_SET_MODE); OFFBOARD needs a live setpoint stream."""
        t = self._touch(t_s)
        try:
            m = FlightMode(mode)
        except ValueError as exc:
            raise InputError(f"mode: {mode!r} is not a FlightMode") from exc
        if m is FlightMode.OFFBOARD:
            if not self._stream_ok(t):
                _LOG.info("OFFBOARD denied: no setpoint stream > 2 Hz for > 1 s")
                return CommandResult.DENIED
            if self._mode is not FlightMode.OFFBOARD:
                self._enter_offboard()
            self._failsafe = None
            return CommandResult.ACCEPTED
        if m is FlightMode.AUTO_TAKEOFF:
            return self.takeoff(t)
        if m is FlightMode.AUTO_MISSION:
            if not self._mission_available():
                _LOG.info("AUTO.MISSION denied: no valid mission")
                return CommandResult.DENIED
            self._failsafe = None
            self._mode = FlightMode.AUTO_MISSION
            return CommandResult.ACCEPTED
        if m is FlightMode.AUTO_LAND:
            return self.land(t)
        if m is FlightMode.AUTO_RTL:
            return self.return_to_launch(t)
        self._enter_hold(m)
        self._failsafe = None
        return CommandResult.ACCEPTED

    def takeoff(self, t_s: float, alt_m: float | None = None) -> CommandResult:
        """Take off to ``alt_m`` [m] above home (None/NaN: MIS_TAKEOFF_ALT), then AUTO.LOITER.

        Disarmed, it only selects AUTO.TAKEOFF and the take-off starts at arming (as PX4).
        """
        self._touch(t_s)
        if alt_m is not None and not (isinstance(alt_m, float) and math.isnan(alt_m)):
            a = _finite_scalar("alt_m", alt_m)
            if not 0.1 <= a <= 500.0:
                raise InputError(f"alt_m: {a} m must be in [0.1, 500]")
            self._takeoff_alt_m = a
        else:
            self._takeoff_alt_m = None
        self._failsafe = None
        self._mode = FlightMode.AUTO_TAKEOFF
        if self._armed:
            self._start_takeoff(self._takeoff_alt_m)
        return CommandResult.ACCEPTED

    def land(self, t_s: float) -> CommandResult:
        """Land where the vehicle is (MAV_CMD_NAV_LAND): descend at MPC_LAND_SPEED, disarm."""
        self._touch(t_s)
        self._failsafe = None
        self._enter_land()
        return CommandResult.ACCEPTED

    def return_to_launch(self, t_s: float) -> CommandResult:
        """Return home (MAV_CMD_NAV_RETURN_TO_LAUNCH): climb to RTL_RETURN_ALT, fly home, land.

        DENIED when disarmed or on the ground.
        """
        self._touch(t_s)
        if not self._armed or not self.in_air or self._home is None:
            return CommandResult.DENIED
        self._failsafe = None
        self._enter_rtl()
        return CommandResult.ACCEPTED

    # ------------------------------------------------------------------ offboard setpoints
    def _note_setpoint(self, t: float) -> None:
        if self._sp_last_t is None or t - self._sp_last_t > OFFBOARD_STREAM_TIMEOUT_S:
            self._sp_stream_start_t = t
        self._sp_last_t = max(t, self._sp_last_t) if self._sp_last_t is not None else t

    def _stream_ok(self, t: float) -> bool:
        last = self._sp_last_t
        return (
            last is not None
            and t - last <= OFFBOARD_STREAM_TIMEOUT_S
            and last - self._sp_stream_start_t > OFFBOARD_STREAM_MIN_DURATION_S
        )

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
        try:
            mask = int(type_mask)
        except (TypeError, ValueError) as exc:
            raise InputError(f"type_mask: {type_mask!r} is not an integer") from exc
        if mask < 0 or mask & ~_ATT_KNOWN_BITS & 0xFF:
            raise InputError(f"type_mask: {type_mask!r} has unknown bits")
        use_att = not mask & ATT_IGNORE_ATTITUDE
        rate_used = (not mask & 1, not mask & 2, not mask & 4)
        if not use_att and not any(rate_used):
            raise InputError(f"type_mask: {mask} ignores both attitude and every body rate")
        nan = math.nan
        q: _Q = (nan, nan, nan, nan)
        if use_att:
            qv = _finite_vec("q_wxyz", q_wxyz, 4)
            if qv is None:
                raise InputError("q_wxyz: required unless type_mask ignores the attitude")
            n = math.sqrt(sum(c * c for c in qv))
            if not 0.5 < n < 1.5:
                raise InputError(f"q_wxyz: {qv} is not a unit quaternion (norm {n:.3g})")
            q = _qnormalize((qv[0], qv[1], qv[2], qv[3]))
        rates: _V = (nan, nan, nan)
        if any(rate_used):
            rv = _finite_vec("body_rates_frd_rad_s", body_rates_frd_rad_s, 3)
            if rv is None:
                raise InputError("body_rates_frd_rad_s: required unless type_mask ignores them")
            for i, name in enumerate(("roll", "pitch", "yaw")):
                if rate_used[i] and abs(rv[i]) > 50.0:
                    raise InputError(
                        f"body_rates_frd_rad_s: {name} rate {rv[i]} rad/s out of range"
                    )
            rates = (rv[0] if rate_used[0] else nan, rv[1] if rate_used[1] else nan,
                     rv[2] if rate_used[2] else nan)
        if mask & ATT_IGNORE_THRUST:
            thrust = self._offb_thrust
        else:
            if thrust_norm is None:
                raise InputError("thrust_norm: required unless type_mask ignores it")
            thrust = _finite_scalar("thrust_norm", thrust_norm)
            if not 0.0 <= thrust <= 1.0:
                raise InputError(f"thrust_norm: {thrust} must be in [0, 1]")
        self._offb_thrust = thrust
        self._att_target = AttitudeTarget(t, q, rates, thrust, mask)
        self._set_kind(_Kind.ATTITUDE if use_att else _Kind.RATES)
        self._note_setpoint(t)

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
        pos = _finite_vec("pos_ned_m", pos_ned_m, 3)
        vel = _finite_vec("vel_ned_m_s", vel_ned_m_s, 3)
        acc = _finite_vec("acc_ned_m_s2", acc_ned_m_s2, 3)
        if pos is None and vel is None and acc is None:
            raise InputError("pos_ned_m, vel_ned_m_s, acc_ned_m_s2: all ignored")
        if pos is not None and max(abs(c) for c in pos) > 1e5:
            raise InputError(f"pos_ned_m: {pos} out of range (|value| <= 1e5 m)")
        if vel is not None and max(abs(c) for c in vel) > 100.0:
            raise InputError(f"vel_ned_m_s: {vel} out of range (|value| <= 100 m/s)")
        if acc is not None and max(abs(c) for c in acc) > 100.0:
            raise InputError(f"acc_ned_m_s2: {acc} out of range (|value| <= 100 m/s²)")
        yaw = None if yaw_rad is None else _finite_scalar("yaw_rad", yaw_rad)
        yaw_rate = None if yaw_rate_rad_s is None else _finite_scalar("yaw_rate_rad_s",
                                                                      yaw_rate_rad_s)
        if yaw_rate is not None and abs(yaw_rate) > 50.0:
            raise InputError(f"yaw_rate_rad_s: {yaw_rate} out of range")
        if self._kind is not _Kind.POSITION or self._mode is not FlightMode.OFFBOARD:
            self._offb_yaw = self._hold_yaw if self._last_state is None else self._last_state[8]
        if yaw is not None:
            self._offb_yaw = yaw
        self._pos_target = PositionTarget(
            t,
            None if pos is None else (pos[0], pos[1], pos[2]),
            None if vel is None else (vel[0], vel[1], vel[2]),
            None if acc is None else (acc[0], acc[1], acc[2]),
            yaw,
            yaw_rate,
        )
        self._set_kind(_Kind.POSITION)
        self._note_setpoint(t)

    def set_actuator_target(self, t_s: float, u_torque: ArrayLike) -> None:
        """Set U1 [N], U2 [N], U3 [N], U4 [N m] of eq. (1) (torque interface).

        Turned into rotor speeds by ``physics.torque_inputs_to_rotor_speeds`` with the nominal
        airframe, bypassing the inner loops; only used while OFFBOARD and armed. U1 must be in
        [0, 2·4·T_max]; the allocation clips what the rotors cannot do.
        """
        t = self._touch(t_s)
        u = _finite_vec("u_torque", u_torque, 4)
        assert u is not None
        u1_max = 8.0 * self.allocation.thrust_max_n
        if not 0.0 <= u[0] <= u1_max:
            raise InputError(f"u_torque: U1 = {u[0]} N must be in [0, {u1_max:.3g}]")
        lim = u1_max
        if max(abs(u[1]), abs(u[2])) > lim or abs(u[3]) > lim:
            raise InputError(f"u_torque: U2..U4 = {u[1:]} out of range (|value| <= {lim:.3g})")
        self._act_target = ActuatorTarget(t, (u[0], u[1], u[2], u[3]))
        self._set_kind(_Kind.ACTUATOR)
        self._note_setpoint(t)

    def _set_kind(self, kind: _Kind) -> None:
        if kind is not self._kind and self._mode is FlightMode.OFFBOARD:
            self._reset_integrators(rates=False)
        self._kind = kind

    # ------------------------------------------------------------------ mode entry
    def _enter_hold(self, mode: FlightMode) -> None:
        s = self._last_state
        if s is not None:
            # hold where the vehicle will stop, not where it is (PX4 brakes to a halt)
            self._hold_pos = self._braking_point(s)
            self._hold_yaw = s[8]
        self._mode = mode

    def _braking_point(self, s: list[float]) -> _V:
        a_brake = 2.0  # [m/s²]
        vx, vy, vz = s[3], s[4], s[5]
        if not self.in_air:
            return (s[0], s[1], s[2])
        return (s[0] + vx * abs(vx) / (2 * a_brake), s[1] + vy * abs(vy) / (2 * a_brake),
                s[2] + vz * abs(vz) / (2 * a_brake))

    def _enter_offboard(self) -> None:
        self._mode = FlightMode.OFFBOARD
        s = self._last_state
        if s is not None:
            self._hold_yaw = s[8]
            if self._kind is _Kind.POSITION and (
                self._pos_target is None or self._pos_target.yaw_rad is None
            ):
                self._offb_yaw = s[8]

    def _start_takeoff(self, alt_m: float | None) -> None:
        p = self._params
        s = self._last_state
        alt = p.MIS_TAKEOFF_ALT if alt_m is None else alt_m
        home = self._home if self._home is not None else (0.0, 0.0, 0.0)
        if s is None:
            s = [home[0], home[1], home[2]] + [0.0] * 13
        target_z = home[2] - alt
        self._takeoff_target = (s[0], s[1], min(target_z, s[2]) if self.in_air else target_z)
        self._z_sp_ramp = s[2]
        self._hold_yaw = s[8]
        self._mode = FlightMode.AUTO_TAKEOFF
        if not self.in_air:
            self._landed_state = LandedState.TAKEOFF
            self._reset_integrators()

    def _enter_land(self) -> None:
        s = self._last_state
        if s is not None:
            self._hold_pos = self._braking_point(s)
            self._hold_yaw = s[8]
        self._mode = FlightMode.AUTO_LAND
        self._ground_contact_since = None
        self._land_thrust_scale = 1.0
        if self._armed and self.in_air:
            self._landed_state = LandedState.LANDING

    def _enter_rtl(self) -> None:
        s = self._last_state
        assert s is not None and self._home is not None
        self._mode = FlightMode.AUTO_RTL
        self._rtl_phase = 0
        climb_z = min(s[2], self._home[2] - self._params.RTL_RETURN_ALT)
        self._rtl_sp = (s[0], s[1], s[2])
        self._rtl_z = climb_z
        self._hold_yaw = s[8]

    def _do_disarm(self, why: str) -> None:
        self._armed = False
        self._takeoff_target = None
        if self._mode in (FlightMode.AUTO_LAND, FlightMode.AUTO_RTL, FlightMode.AUTO_TAKEOFF):
            # PX4 ends up in a mode that allows re-arming after an auto-disarm
            self._mode = FlightMode.AUTO_LOITER
        self._reset_integrators()
        _LOG.info("disarmed at t=%.3f s: %s", self._t_s, why)

    def _reset_integrators(self, rates: bool = True) -> None:
        self._vel_int = [0.0, 0.0, 0.0]
        self._vel_prev = None
        self._vel_dot = [0.0, 0.0, 0.0]
        if rates:
            self._rate_int = [0.0, 0.0, 0.0]
            self._rates_prev = None
            self._ang_acc_f = [0.0, 0.0, 0.0]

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

        Runs the commander and the position loop at ``pos_loop_rate_hz`` and the attitude and
        rate loops and the mixer every call (``dt_s`` [s] is the time since the last call).
        ``params`` are the plant's true parameters, used only by the ESC map from normalised
        commands to rotor speeds (the battery limits what a full command can reach); the
        controllers use the nominal airframe (AllocationModel). Disarmed: all zero (rotors
        stopped); armed on the ground and idle: ω_min.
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

        pos_due = t >= self._pos_next_t - 1e-9
        if pos_due:
            self._pos_next_t = max(self._pos_next_t + self._pos_period_s,
                                   t + 0.5 * self._pos_period_s)
            self._commander(t, s)
            if self._navigator is not None:
                self._navigate(t, s)

        if not self._armed:
            self._u = [0.0, 0.0, 0.0, 0.0]
            self._thrust_out = 0.0
            self._thrust_sp = 0.0
            self._omega = np.zeros(4)
            return self._omega

        offboard = self._mode is _OFFBOARD
        if offboard and self._kind is _Kind.ACTUATOR and self._act_target is not None:
            act = self._act_target
            if act is not self._act_key or esc is not self._act_esc:
                # allocate once per setpoint (nominal vehicle, what a real controller knows);
                # the battery caps the reachable speed
                omega = np.asarray(self._physics.torque_inputs_to_rotor_speeds(
                    np.asarray(act.u_torque), self._airframe, None), dtype=float)
                np.minimum(omega, self._esc_omega_max(esc), out=omega)
                self._act_omega = omega
                self._act_key, self._act_esc = act, esc
            self._omega = self._act_omega.copy()
            self._thrust_out = _clamp(
                (act.u_torque[0] - self._u1_min_n) / self._u1_per_norm_n, 0.0, 1.0
            )
            self._thrust_sp = self._thrust_out
            self._u = [self._thrust_out] * 4
            if self._rates_prev is not None:
                self._reset_integrators()
            return self._omega

        if self._landed_state is _ON_GROUND and not offboard:
            # armed on the ground, not taking off: spin at idle (PX4 spool-up idle)
            self._reset_integrators()
            self._thrust_sp = 0.0
            self._q_sp = _q_from_euler(s[6], s[7], s[8])
            self._rates_sp = (0.0, 0.0, 0.0)
            self._att_next_t = -math.inf
            return self._mix_and_map(0.0, 0.0, 0.0, 0.0, esc)

        if offboard and (self._kind is _Kind.ATTITUDE or self._kind is _Kind.RATES):
            # attitude / rate setpoints act at once, not at the position-loop rate
            self._apply_attitude_target()
        elif pos_due:
            last = self._pos_last_t
            self._pos_last_t = t
            dt_pos = self._pos_period_s if last is None or not 0.0 < t - last < 1.0 else t - last
            self._outer_loop(t, s, dt_pos)

        # body rates from the Euler state (frames.body_rates_from_euler_rates)
        roll, pitch = s[6], s[7]
        cr, sr = math.cos(roll), math.sin(roll)
        cp, sp = math.cos(pitch), math.sin(pitch)
        dphi, dth, dpsi = s[9], s[10], s[11]
        p_ = dphi - sp * dpsi
        q_ = cr * dth + sr * cp * dpsi
        r_ = -sr * dth + cr * cp * dpsi

        if not self._rates_direct and t >= self._att_next_t - 1e-9:
            self._att_next_t = max(self._att_next_t + self._att_period_s,
                                   t + 0.5 * self._att_period_s)
            q = _q_from_euler(roll, pitch, s[8])
            self._rates_sp = self._attitude_control(q, self._q_sp, self._yaw_rate_ff)
        a_r, a_p, a_y = self._rate_control(p_, q_, r_, dt)
        k = self._acc_to_cmd
        return self._mix_and_map(self._thrust_sp, a_r * k[0], a_p * k[1], a_y * k[2], esc)

    def _esc_omega_max(self, esc: TrueParams) -> float:
        w_min2, w_span2 = self._esc_map(esc)
        return math.sqrt(w_min2 + w_span2)

    # ------------------------------------------------------------------ commander (pos rate)
    def _commander(self, t: float, s: list[float]) -> None:
        p = self._params
        # offboard loss -> failsafe (COM_OF_LOSS_T, COM_OBL_RC_ACT)
        if self._mode is FlightMode.OFFBOARD and (
            self._sp_last_t is None or t - self._sp_last_t > p.COM_OF_LOSS_T
        ):
            action = _OBL_ACTIONS[p.COM_OBL_RC_ACT]
            _LOG.warning("offboard setpoints lost for > %.2f s at t=%.3f s: failsafe %s",
                         p.COM_OF_LOSS_T, t, action)
            if action is FlightMode.AUTO_LAND:
                self._enter_land()
            elif action is FlightMode.AUTO_RTL and self._armed and self.in_air:
                self._enter_rtl()
            elif action is FlightMode.AUTO_RTL:
                self._enter_land()
            else:
                self._enter_hold(action)
            self._failsafe = "offboard_loss"
        if not self._armed:
            self._land_detector(t, s)
            return
        # auto-disarm before take-off
        if (
            p.COM_DISARM_PRFLT > 0.0
            and self._landed_state is LandedState.ON_GROUND
            and self._mode is not FlightMode.AUTO_TAKEOFF
            and t - max(self._armed_t_s, self._landed_t_s) > p.COM_DISARM_PRFLT
            and self._landed_t_s <= self._armed_t_s
        ):
            self._do_disarm("no take-off within COM_DISARM_PRFLT")
            return
        # auto-disarm after landing
        if (
            p.COM_DISARM_LAND > 0.0
            and self._landed_state is LandedState.ON_GROUND
            and self._landed_t_s > self._armed_t_s
            and t - self._landed_t_s > p.COM_DISARM_LAND
        ):
            self._do_disarm("landed (COM_DISARM_LAND)")
            return
        self._land_detector(t, s)

    def _lifted(self, s: list[float]) -> bool:
        return s[2] < self._ground_z - 0.15 or s[5] < -0.3

    def _land_detector(self, t: float, s: list[float]) -> None:
        """Update landed_state from the true state and the thrust command (PX4 land_detector)."""
        p = self._params
        ls = self._landed_state
        if ls is LandedState.ON_GROUND:
            if self._armed and self._lifted(s):
                self._landed_state = (
                    LandedState.TAKEOFF if self._mode is FlightMode.AUTO_TAKEOFF
                    else LandedState.IN_AIR
                )
                self._maybe_landed_since = None
                _LOG.info("take-off detected at t=%.3f s", t)
            return
        if ls is LandedState.TAKEOFF and self._mode is not FlightMode.AUTO_TAKEOFF and not (
            self._mode is FlightMode.AUTO_MISSION and self._nav_kind(SetpointKind.TAKEOFF)
        ):
            self._landed_state = ls = LandedState.IN_AIR
        vz, vxy2 = s[5], s[3] * s[3] + s[4] * s[4]
        rot2 = s[9] * s[9] + s[10] * s[10] + s[11] * s[11]
        vert_low = abs(vz) < p.LNDMC_Z_VEL_MAX
        still = (vert_low and vxy2 < p.LNDMC_XY_VEL_MAX ** 2
                 and rot2 < (p.LNDMC_ROT_MAX * _DEG) ** 2)
        descending = self._mode is FlightMode.AUTO_LAND or (
            self._mode is FlightMode.AUTO_RTL and self._rtl_phase == 2
        ) or (self._mode is FlightMode.AUTO_MISSION and self._nav_kind(SetpointKind.LAND))
        # ground contact: asked to descend, not descending (PX4 ground_contact)
        if still and descending:
            if self._ground_contact_since is None:
                self._ground_contact_since = t
        else:
            self._ground_contact_since = None
        hover = p.MPC_THR_HOVER
        low_thrust = self._thrust_out <= p.MPC_THR_MIN + 0.3 * (hover - p.MPC_THR_MIN)
        if not self._armed:
            low_thrust = True
        if still and low_thrust:
            if self._maybe_landed_since is None:
                self._maybe_landed_since = t
            elif t - self._maybe_landed_since >= p.LNDMC_TRIG_TIME or (not self._armed and (
                t - self._maybe_landed_since >= 0.1
            )):
                self._landed_state = LandedState.ON_GROUND
                self._landed_t_s = t
                self._ground_z = s[2]
                self._maybe_landed_since = None
                self._ground_contact_since = None
                self._reset_integrators()
                _LOG.info("landing detected at t=%.3f s", t)
        else:
            self._maybe_landed_since = None

    # ------------------------------------------------------------------ flight tasks + pos ctl
    def _position_controlled(self) -> bool:
        if self._mode is FlightMode.OFFBOARD:
            return self._kind is _Kind.POSITION
        return True

    def _outer_loop(self, t: float, s: list[float], dt: float) -> None:
        """Run the flight task of the mode and the position controller (at pos_loop_rate_hz)."""
        p = self._params
        nan = math.nan
        mode = self._mode
        self._rates_direct = False
        yaw_rate_ff = 0.0
        thrust_limit = p.MPC_THR_MAX
        vel_xy_max = math.inf
        if mode is FlightMode.OFFBOARD and self._kind in (_Kind.ATTITUDE, _Kind.RATES):
            self._apply_attitude_target()
            return
        if mode is FlightMode.OFFBOARD and self._kind is _Kind.POSITION:
            tgt_p = self._pos_target
            assert tgt_p is not None
            pos_sp = tgt_p.pos_ned_m if tgt_p.pos_ned_m is not None else (nan, nan, nan)
            vel_sp = tgt_p.vel_ned_m_s if tgt_p.vel_ned_m_s is not None else (
                (0.0, 0.0, 0.0) if tgt_p.acc_ned_m_s2 is None or tgt_p.pos_ned_m is not None
                else (nan, nan, nan))
            acc_sp = tgt_p.acc_ned_m_s2 if tgt_p.acc_ned_m_s2 is not None else (0.0, 0.0, 0.0)
            if tgt_p.yaw_rad is None and tgt_p.yaw_rate_rad_s is not None:
                self._offb_yaw = self._offb_yaw + tgt_p.yaw_rate_rad_s * dt
                yaw_rate_ff = tgt_p.yaw_rate_rad_s
            yaw_sp = self._offb_yaw
        elif mode is FlightMode.OFFBOARD:
            # OFFBOARD selected but the setpoint of the kind in use vanished: hold
            pos_sp, vel_sp, acc_sp, yaw_sp = self._hold_pos, (0.0, 0.0, 0.0), (0.0,) * 3, \
                self._hold_yaw
        elif mode is FlightMode.AUTO_TAKEOFF and self._takeoff_target is not None:
            tx, ty, tz = self._takeoff_target
            pos_sp, vel_sp = self._climb(s, tx, ty, tz, dt)
            acc_sp = (0.0, 0.0, 0.0)
            yaw_sp = self._hold_yaw
            if abs(s[2] - tz) < 0.1 and abs(s[5]) < 0.3:
                self._hold_pos = (tx, ty, tz)
                self._mode = FlightMode.AUTO_LOITER
                self._takeoff_target = None
                if self._landed_state is LandedState.TAKEOFF:
                    self._landed_state = LandedState.IN_AIR
                _LOG.info("take-off complete at t=%.3f s, loiter", t)
        elif mode is FlightMode.AUTO_LAND or (mode is FlightMode.AUTO_RTL and self._rtl_phase == 2):
            hx, hy, _ = self._hold_pos
            pos_sp, vel_sp, thrust_limit = self._descend(t, hx, hy, dt)
            acc_sp = (0.0, 0.0, 0.0)
            yaw_sp = self._hold_yaw
        elif mode is FlightMode.AUTO_MISSION:
            pos_sp, vel_sp, yaw_sp, thrust_limit = self._mission_task(t, s, dt)
            acc_sp = (0.0, 0.0, 0.0)
            if self._nav_sp is not None:
                vel_xy_max = self._nav_sp.speed_xy_m_s
        elif mode is FlightMode.AUTO_RTL:
            pos_sp, vel_sp, yaw_sp = self._rtl_task(t, s, dt)
            acc_sp = (0.0, 0.0, 0.0)
        else:  # POSCTL, AUTO_LOITER
            pos_sp, vel_sp, acc_sp, yaw_sp = self._hold_pos, (0.0, 0.0, 0.0), (0.0,) * 3, \
                self._hold_yaw
        self._pos_sp, self._vel_sp, self._acc_sp = pos_sp, vel_sp, acc_sp
        self._position_control(s, pos_sp, vel_sp, acc_sp, yaw_sp, yaw_rate_ff, dt, thrust_limit,
                               vel_xy_max)

    def _climb(self, s: list[float], tx: float, ty: float, tz: float, dt: float) -> tuple[_V, _V]:
        """Return the take-off climb's (pos_sp, vel_sp) towards height ``tz`` (NED z, m).

        The z setpoint climbs at MPC_TKO_SPEED and slows down before the target (at
        _TKO_DECEL_M_S2), so the vehicle does not overshoot the take-off height.
        """
        remaining = max(0.0, min(self._z_sp_ramp, s[2] + 0.5) - tz)
        v_ramp = min(self._params.MPC_TKO_SPEED, math.sqrt(2.0 * _TKO_DECEL_M_S2 * remaining))
        self._z_sp_ramp = max(tz, tz + remaining - v_ramp * dt)
        return (tx, ty, self._z_sp_ramp), (0.0, 0.0, -v_ramp)

    def _descend(self, t: float, x: float, y: float, dt: float) -> tuple[_V, _V, float]:
        """Return the landing descent's (pos_sp, vel_sp, thrust limit) above (x, y)."""
        p = self._params
        if self._ground_contact_since is not None and t - self._ground_contact_since > 0.2:
            # on the ground: ramp the thrust down so the land detector can trigger
            self._land_thrust_scale = max(0.0, self._land_thrust_scale - dt / 1.0)
        elif self._ground_contact_since is None:
            self._land_thrust_scale = 1.0
        thrust_limit = max(p.MPC_THR_MIN * self._land_thrust_scale,
                           p.MPC_THR_MAX * self._land_thrust_scale)
        if self._armed and self.in_air:
            self._landed_state = LandedState.LANDING
        return (x, y, math.nan), (0.0, 0.0, p.MPC_LAND_SPEED), thrust_limit

    # ------------------------------------------------------------------ navigator (missions)
    def _mission_available(self) -> bool:
        return self._navigator is not None and self._navigator.mission_available()

    def _nav_kind(self, kind: SetpointKind) -> bool:
        return self._nav_sp is not None and self._nav_sp.kind is kind

    def _navigate(self, t: float, s: list[float]) -> None:
        """Step the navigator (commander rate); start a mission take-off; apply its request."""
        nav = self._navigator
        assert nav is not None
        out = nav.update(t, NavInput(s, self._armed, not self.in_air, self._mode, self._home,
                                     self._params))
        was_landing = self._nav_kind(SetpointKind.LAND)
        self._nav_sp = out.setpoint if self._mode is FlightMode.AUTO_MISSION else None
        if self._nav_kind(SetpointKind.LAND) and not was_landing:
            self._ground_contact_since = None
            self._land_thrust_scale = 1.0
        if (self._nav_kind(SetpointKind.TAKEOFF) and self._armed
                and self._landed_state is LandedState.ON_GROUND):
            self._landed_state = LandedState.TAKEOFF
            self._z_sp_ramp = s[2]
            self._hold_yaw = s[8]
            self._reset_integrators()
        elif (self._landed_state is LandedState.TAKEOFF and self._mode is FlightMode.AUTO_MISSION
              and not self._nav_kind(SetpointKind.TAKEOFF)):
            self._landed_state = LandedState.IN_AIR
        req = out.request
        if req is None:
            return
        if req.terminate:
            self._do_disarm("flight termination")
        elif req.mode is FlightMode.AUTO_RTL and self._armed and self.in_air and self._home:
            self._enter_rtl()
        elif req.mode is FlightMode.AUTO_LAND or req.mode is FlightMode.AUTO_RTL:
            if self._armed and self.in_air:
                self._enter_land()
        elif req.mode is not None:
            self._enter_hold(req.mode)
        if req.failsafe is not None:
            self._failsafe = req.failsafe

    def _mission_task(self, t: float, s: list[float], dt: float) -> tuple[_V, _V, float, float]:
        """Return (pos_sp, vel_sp, yaw_sp, thrust limit) of the navigator's setpoint."""
        sp = self._nav_sp
        if sp is None or sp.kind is SetpointKind.IDLE:
            return self._hold_pos, (0.0, 0.0, 0.0), self._hold_yaw, self._params.MPC_THR_MAX
        if sp.kind is SetpointKind.TAKEOFF:
            pos, vel = self._climb(s, sp.pos_ned_m[0], sp.pos_ned_m[1], sp.pos_ned_m[2], dt)
            return pos, vel, sp.yaw_rad, self._params.MPC_THR_MAX
        if sp.kind is SetpointKind.LAND:
            pos, vel, limit = self._descend(t, sp.pos_ned_m[0], sp.pos_ned_m[1], dt)
            return pos, vel, sp.yaw_rad, limit
        self._hold_pos, self._hold_yaw = sp.pos_ned_m, sp.yaw_rad
        return sp.pos_ned_m, sp.vel_ned_m_s, sp.yaw_rad, self._params.MPC_THR_MAX

    def _apply_attitude_target(self) -> None:
        """Track the offboard attitude or body-rate target (SET_ATTITUDE_TARGET semantics)."""
        tgt = self._att_target
        if tgt is None:
            return
        self._thrust_sp = tgt.thrust_norm
        self._vel_prev = None
        if self._kind is _Kind.ATTITUDE:
            self._rates_direct = False
            self._q_sp = tgt.q_wxyz
            yr = tgt.body_rates_frd_rad_s[2]
            self._yaw_rate_ff = 0.0 if yr != yr else yr  # NaN: ignored
        else:
            self._rates_direct = True
            p, q, r = tgt.body_rates_frd_rad_s
            self._rates_sp = (0.0 if p != p else p, 0.0 if q != q else q, 0.0 if r != r else r)

    def _rtl_task(self, t: float, s: list[float], dt: float) -> tuple[_V, _V, float]:
        p = self._params
        home = self._home
        assert home is not None
        x, y, z = self._rtl_sp
        if self._rtl_phase == 0:  # climb
            z = max(self._rtl_z, z - p.MPC_Z_VEL_MAX_UP * dt)
            self._rtl_sp = (x, y, z)
            if abs(s[2] - self._rtl_z) < 0.2:
                self._rtl_phase = 1
            return (x, y, z), (0.0, 0.0, -p.MPC_Z_VEL_MAX_UP if z > self._rtl_z else 0.0), \
                self._hold_yaw
        if self._rtl_phase == 1:  # return at cruise speed
            dx, dy = home[0] - x, home[1] - y
            d = math.hypot(dx, dy)
            step = p.MPC_XY_CRUISE * dt
            if d > step:
                x, y = x + dx / d * step, y + dy / d * step
                v = (dx / d * p.MPC_XY_CRUISE, dy / d * p.MPC_XY_CRUISE, 0.0)
            else:
                x, y, v = home[0], home[1], (0.0, 0.0, 0.0)
            self._rtl_sp = (x, y, self._rtl_z)
            if math.hypot(s[0] - home[0], s[1] - home[1]) < p.NAV_ACC_RAD and d <= step and \
                    math.hypot(s[3], s[4]) < 0.3:
                self._rtl_phase = 2
                self._hold_pos = (home[0], home[1], s[2])
                self._ground_contact_since = None
                self._land_thrust_scale = 1.0
                _LOG.info("RTL: home reached at t=%.3f s, landing", t)
            return (x, y, self._rtl_z), v, self._hold_yaw
        return self._hold_pos, (0.0, 0.0, p.MPC_LAND_SPEED), self._hold_yaw

    def _position_control(
        self,
        s: list[float],
        pos_sp: _V,
        vel_sp_ff: _V,
        acc_ff: _V,
        yaw_sp: float,
        yaw_rate_ff: float,
        dt: float,
        thrust_max: float,
        vel_xy_max: float = math.inf,
    ) -> None:
        """PX4 PositionControl: pos P -> vel PID -> acc -> (q_sp, thrust_sp); NaN = free axis.

        ``vel_xy_max`` [m/s] lowers the horizontal velocity limit below MPC_XY_VEL_MAX.
        """
        p = self._params
        vx, vy, vz = s[3], s[4], s[5]
        # velocity setpoint
        vsp = [0.0, 0.0, 0.0]
        kp = (p.MPC_XY_P, p.MPC_XY_P, p.MPC_Z_P)
        vel_controlled = [True, True, True]
        for i in range(3):
            ff = vel_sp_ff[i]
            if not math.isnan(pos_sp[i]):
                vsp[i] = (pos_sp[i] - s[i]) * kp[i] + (0.0 if math.isnan(ff) else ff)
            elif not math.isnan(ff):
                vsp[i] = ff
            else:
                vel_controlled[i] = False
        # limit: horizontal norm, vertical up/down
        nxy = math.hypot(vsp[0], vsp[1])
        v_lim = min(p.MPC_XY_VEL_MAX, vel_xy_max)
        if nxy > v_lim:
            vsp[0] *= v_lim / nxy
            vsp[1] *= v_lim / nxy
        vsp[2] = _clamp(vsp[2], -p.MPC_Z_VEL_MAX_UP, p.MPC_Z_VEL_MAX_DN)
        # velocity derivative (D term), low-passed
        if self._vel_prev is not None:
            a = dt / (dt + 0.02)
            for i in range(3):
                d = ((vx, vy, vz)[i] - self._vel_prev[i]) / dt
                self._vel_dot[i] += a * (d - self._vel_dot[i])
        self._vel_prev = (vx, vy, vz)
        # acceleration setpoint
        kv = (p.MPC_XY_VEL_P_ACC, p.MPC_XY_VEL_P_ACC, p.MPC_Z_VEL_P_ACC)
        ki = (p.MPC_XY_VEL_I_ACC, p.MPC_XY_VEL_I_ACC, p.MPC_Z_VEL_I_ACC)
        kd = (p.MPC_XY_VEL_D_ACC, p.MPC_XY_VEL_D_ACC, p.MPC_Z_VEL_D_ACC)
        verr = [0.0, 0.0, 0.0]
        acc = [0.0, 0.0, 0.0]
        for i in range(3):
            ff = acc_ff[i]
            ff = 0.0 if math.isnan(ff) else ff
            if vel_controlled[i]:
                verr[i] = vsp[i] - (vx, vy, vz)[i]
                acc[i] = kv[i] * verr[i] + self._vel_int[i] - kd[i] * self._vel_dot[i] + ff
            else:
                self._vel_int[i] = 0.0
                acc[i] = ff
        self._vel_sp = (vsp[0] if vel_controlled[0] else math.nan,
                        vsp[1] if vel_controlled[1] else math.nan,
                        vsp[2] if vel_controlled[2] else math.nan)
        # acceleration -> thrust vector (PX4 _accelerationControl): direction from the
        # horizontal acceleration and gravity, magnitude from the vertical acceleration
        hover = p.MPC_THR_HOVER
        bz = (-acc[0], -acc[1], G_M_S2)
        n = math.sqrt(bz[0] * bz[0] + bz[1] * bz[1] + bz[2] * bz[2])
        bz = (bz[0] / n, bz[1] / n, bz[2] / n)
        if bz[2] < self._cos_tilt_max:  # tilt limit (PX4 limitTilt)
            h = math.hypot(bz[0], bz[1])
            st = self._sin_tilt_max
            bz = (bz[0] / h * st, bz[1] / h * st, self._cos_tilt_max)
        coll = (acc[2] * (hover / G_M_S2) - hover) / bz[2]  # NED z: negative = up
        coll = min(coll, -p.MPC_THR_MIN)
        thr = [bz[0] * coll, bz[1] * coll, bz[2] * coll]  # thrust vector, normalised, NED
        # vertical priority, then what is left horizontally (PX4 _velocityControl)
        thr[2] = max(thr[2], -thrust_max)
        thr_z2 = thr[2] * thr[2]
        thr_max2 = thrust_max * thrust_max
        thr_max_xy = math.sqrt(thr_max2 - thr_z2) if thr_max2 > thr_z2 else 0.0
        thr_max_xy = min(thr_max_xy, abs(thr[2]) * self._tan_tilt_max)
        nxy = math.hypot(thr[0], thr[1])
        if nxy > thr_max_xy:
            k_xy = thr_max_xy / nxy
            thr[0] *= k_xy
            thr[1] *= k_xy
        # horizontal anti-windup (PX4 ARW): feed back the acceleration that was not produced
        acc_px = thr[0] * (G_M_S2 / hover)
        acc_py = thr[1] * (G_M_S2 / hover)
        if acc[0] * acc[0] + acc[1] * acc[1] > acc_px * acc_px + acc_py * acc_py:
            arw = 2.0 / max(kv[0], 1e-6)
            verr[0] -= arw * (acc[0] - acc_px)
            verr[1] -= arw * (acc[1] - acc_py)
        # vertical anti-windup: do not integrate into a saturated collective
        if (thr[2] >= -p.MPC_THR_MIN - 1e-9 and verr[2] >= 0.0) or (
            thr[2] <= -thrust_max + 1e-9 and verr[2] <= 0.0
        ):
            verr[2] = 0.0
        for i in range(3):
            if vel_controlled[i]:
                self._vel_int[i] += verr[i] * ki[i] * dt
        self._vel_int[2] = _clamp(self._vel_int[2], -G_M_S2, G_M_S2)
        # thrust vector -> attitude + collective (PX4 thrustToAttitude)
        mag = math.sqrt(thr[0] * thr[0] + thr[1] * thr[1] + thr[2] * thr[2])
        if mag > 1e-6:
            bz = (-thr[0] / mag, -thr[1] / mag, -thr[2] / mag)
        self._thrust_sp = mag
        self._q_sp = _q_from_body_z_yaw(bz, yaw_sp)
        self._yaw_sp = yaw_sp
        self._yaw_rate_ff = yaw_rate_ff

    # ------------------------------------------------------------------ attitude + rates
    def _attitude_control(self, q: _Q, qd: _Q, yaw_rate_ff: float) -> _V:
        """Return [rad/s] FRD body-rate setpoints from the quaternion error (PX4 AttitudeControl).

        Reduced-attitude priority: the tilt error is corrected first, the yaw error weighted by
        MC_YAW_P / MC_ROLL_P; rates = 2 · sign(q_e,w) · q_e,xyz · P, plus the yaw-rate
        feed-forward rotated into the body, limited to MC_*RATE_MAX.
        """
        e_z = _q_dcm_z(q)
        e_z_d = _q_dcm_z(qd)
        qd_red = _q_between(e_z, e_z_d)
        if abs(qd_red[1]) > 1.0 - 1e-5 or abs(qd_red[2]) > 1.0 - 1e-5:
            qd_red = qd  # roll or pitch error of 180°: no yaw priority
        else:
            qd_red = _qmul(qd_red, q)
        q_mix = _qmul(_qconj(qd_red), qd)
        if q_mix[0] < 0.0:
            q_mix = (-q_mix[0], -q_mix[1], -q_mix[2], -q_mix[3])
        w = self._yaw_w
        a0 = math.acos(_clamp(q_mix[0], -1.0, 1.0))
        a3 = math.asin(_clamp(q_mix[3], -1.0, 1.0))
        qd2 = _qmul(qd_red, (math.cos(w * a0), 0.0, 0.0, math.sin(w * a3)))
        qe = _qmul(_qconj(q), qd2)
        sgn = 2.0 if qe[0] >= 0.0 else -2.0
        g = self._att_gain
        r = [sgn * qe[1] * g[0], sgn * qe[2] * g[1], sgn * qe[3] * g[2]]
        if yaw_rate_ff != 0.0:
            # world z in body frame = third row of R(q)
            w0, x, y, z = q
            zb = (2.0 * (x * z - w0 * y), 2.0 * (y * z + w0 * x), 1.0 - 2.0 * (x * x + y * y))
            r[0] += zb[0] * yaw_rate_ff
            r[1] += zb[1] * yaw_rate_ff
            r[2] += zb[2] * yaw_rate_ff
        m = self._rate_max
        return (_clamp(r[0], -m[0], m[0]), _clamp(r[1], -m[1], m[1]), _clamp(r[2], -m[2], m[2]))

    def _rate_control(self, p: float, q: float, r: float, dt: float) -> _V:
        """Return [rad/s²] angular acceleration setpoints of the rate PID (PX4 RateControl).

        P on the rate error, I with PX4's i-factor and anti-windup (no integration into a
        saturated mixer axis, none on the ground), D on the low-passed rate derivative.
        """
        prev = self._rates_prev
        self._rates_prev = (p, q, r)
        if prev is None:
            prev = (p, q, r)
        a = dt / (dt + self._dterm_tau_s)
        f = self._ang_acc_f
        f[0] += a * ((p - prev[0]) / dt - f[0])
        f[1] += a * ((q - prev[1]) / dt - f[1])
        f[2] += a * ((r - prev[2]) / dt - f[2])
        sp = self._rates_sp
        e0, e1, e2 = sp[0] - p, sp[1] - q, sp[2] - r
        kp, kd, ri = self._rate_p, self._rate_d, self._rate_int
        out = (kp[0] * e0 + ri[0] - kd[0] * f[0],
               kp[1] * e1 + ri[1] - kd[1] * f[1],
               kp[2] * e2 + ri[2] - kd[2] * f[2])
        if self._landed_state is not _ON_GROUND:
            ki, lim, sat_p, sat_n = self._rate_i, self._rate_int_lim, self._sat_pos, self._sat_neg
            # unrolled per axis (1 kHz): PX4's i_factor = max(0, 1 - (e / 400°/s)²)
            if not ((sat_p[0] and e0 > 0.0) or (sat_n[0] and e0 < 0.0)):
                fe = e0 * _INV_400_DEG
                v = ri[0] + max(0.0, 1.0 - fe * fe) * ki[0] * e0 * dt
                ri[0] = lim[0] if v > lim[0] else -lim[0] if v < -lim[0] else v
            if not ((sat_p[1] and e1 > 0.0) or (sat_n[1] and e1 < 0.0)):
                fe = e1 * _INV_400_DEG
                v = ri[1] + max(0.0, 1.0 - fe * fe) * ki[1] * e1 * dt
                ri[1] = lim[1] if v > lim[1] else -lim[1] if v < -lim[1] else v
            if not ((sat_p[2] and e2 > 0.0) or (sat_n[2] and e2 < 0.0)):
                fe = e2 * _INV_400_DEG
                v = ri[2] + max(0.0, 1.0 - fe * fe) * ki[2] * e2 * dt
                ri[2] = lim[2] if v > lim[2] else -lim[2] if v < -lim[2] else v
        return out

    def _mix_and_map(
        self, thrust: float, m_r: float, m_p: float, m_y: float, esc: TrueParams
    ) -> NDArray[np.float64]:
        """Return [rad/s] rotor speeds of the quad-X mix, desaturated PX4 airmode-off style.

        u_i = thrust + roll_i m_r + pitch_i m_p + yaw_i m_y (normalised, 0..1). Priority:
        1. the collective is lowered (never raised) to fit roll/pitch below 1;
        2. roll and pitch are scaled together (torque direction kept) to fit [0, 1];
        3. yaw last: the collective may drop by up to 15 % for room, then yaw is scaled.
        Saturated axes are flagged for the rate integrators' anti-windup.
        """
        # motor order 1 FR, 2 RL, 3 FL, 4 RR: roll (-,+,+,-), pitch (+,-,+,-), yaw (+,+,-,-)
        rp0 = -m_r + m_p
        rp1 = m_r - m_p
        rp2 = m_r + m_p
        rp3 = -m_r - m_p
        hi = max(rp0, rp1, rp2, rp3)
        lo = min(rp0, rp1, rp2, rp3)
        t = thrust
        # 1. collective, reduce only (PX4 desaturateActuators(thrust, increase_only)): to fit
        #    the upper side, or to the middle of the band when both sides saturate
        over = t + hi - 1.0
        if over > 0.0:
            t_new = 0.5 * (1.0 - hi - lo) if t + lo < 0.0 else t - over
            t = max(0.0, min(t, t_new))
        # 2. roll and pitch scaled together to fit [0, 1] around that collective
        scale = 1.0
        if t + lo < 0.0:
            scale = t / -lo
        if t + hi > 1.0:
            scale = min(scale, (1.0 - t) / hi)
        sat_p = self._sat_pos
        sat_n = self._sat_neg
        if scale < 1.0:
            scale = max(scale, 0.0)
            rp0 *= scale
            rp1 *= scale
            rp2 *= scale
            rp3 *= scale
            sat_p[0], sat_n[0] = m_r > 0.0, m_r < 0.0
            sat_p[1], sat_n[1] = m_p > 0.0, m_p < 0.0
        else:
            sat_p[0] = sat_n[0] = sat_p[1] = sat_n[1] = False
        u0, u1, u2, u3 = t + rp0, t + rp1, t + rp2, t + rp3
        sat_p[2] = sat_n[2] = False
        if m_y != 0.0:
            ay = abs(m_y)
            # motors 1, 2 get +m_y, motors 3, 4 get -m_y
            if m_y > 0.0:
                up_max, dn_min = max(u0, u1), min(u2, u3)
            else:
                up_max, dn_min = max(u2, u3), min(u0, u1)
            over = up_max + ay - 1.0
            if over > 0.0:
                red = min(over, _MIX_YAW_THRUST_REDUCTION_MAX, min(u0, u1, u2, u3))
                if red > 0.0:
                    u0 -= red
                    u1 -= red
                    u2 -= red
                    u3 -= red
                    up_max -= red
                    dn_min -= red
            ys = ay
            if up_max + ys > 1.0:
                ys = max(0.0, 1.0 - up_max)
            if dn_min - ys < 0.0:
                ys = max(0.0, dn_min)
            if ys < ay:
                if m_y > 0.0:
                    sat_p[2] = True
                else:
                    sat_n[2] = True
            y = ys if m_y > 0.0 else -ys
            u0 += y
            u1 += y
            u2 -= y
            u3 -= y
        u0 = 0.0 if u0 < 0.0 else 1.0 if u0 > 1.0 else u0
        u1 = 0.0 if u1 < 0.0 else 1.0 if u1 > 1.0 else u1
        u2 = 0.0 if u2 < 0.0 else 1.0 if u2 > 1.0 else u2
        u3 = 0.0 if u3 < 0.0 else 1.0 if u3 > 1.0 else u3
        self._u = [u0, u1, u2, u3]
        self._thrust_out = 0.25 * (u0 + u1 + u2 + u3)
        w_min2, w_span2 = self._esc_map(esc)
        sq = math.sqrt
        self._omega = np.array([sq(w_min2 + u0 * w_span2), sq(w_min2 + u1 * w_span2),
                                sq(w_min2 + u2 * w_span2), sq(w_min2 + u3 * w_span2)])
        return self._omega

    def _esc_map(self, esc: TrueParams) -> tuple[float, float]:
        """Return (ω_min², ω_max_eff² − ω_min²) of the ESC map, cached per params object.

        Same map as ``physics.rotor_commands_to_speeds`` (ω_i = sqrt(ω_min² + u_i (ω_max_eff² −
        ω_min²)), ω_max_eff = max(ω_min, ω_max · battery_scale)), inlined because it runs at
        1 kHz; tests check the two agree.
        """
        if esc is not self._esc_key:
            af = self._airframe
            w_min = float(af.omega_min_rad_s)
            w_max = max(w_min, float(af.omega_max_rad_s) * float(esc.battery_scale))
            self._esc_key = esc
            self._esc_cache = (w_min * w_min, w_max * w_max - w_min * w_min)
        return self._esc_cache
