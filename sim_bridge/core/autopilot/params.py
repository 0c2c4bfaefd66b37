"""The autopilot's parameters: PX4-named, with units, ranges and the simulator's own rates."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from pmpc_offboard.errors import ConfigError
from sim_bridge.core.autopilot.modes import OBL_ACTIONS

__all__ = ["AutopilotParams"]


def _f(default: float, doc: str) -> Any:
    return dataclasses.field(default=default, metadata={"doc": doc})


@dataclass(frozen=True)
class AutopilotParams:
    """PX4-named autopilot parameters, tuned for the paper's airframe (Sec. 4).

    The airframe is unusual: 70 g with I = 3.4e-3 kg m² per axis gives slow attitude dynamics
    (about 20 rad/s² of roll acceleration at hover). Gains were tuned in this simulator for a 10°
    attitude step that settles within 0.5 s and position hold in a 2 m/s wind
    (tests/sim_bridge/test_autopilot.py). Rate gains are in angular-acceleration units
    ([rad/s² per rad/s], [rad/s² per rad], [rad/s² per rad/s²]); see ``autopilot.rate_control``.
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
                    v not in OBL_ACTIONS
                ):
                    raise ConfigError(f"COM_OBL_RC_ACT: {v!r} is not one of {sorted(OBL_ACTIONS)}")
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
