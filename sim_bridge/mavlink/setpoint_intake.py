"""Offboard setpoint messages decoded for the autopilot (attitude, local NED, actuator controls).

SET_ATTITUDE_TARGET, SET_POSITION_TARGET_LOCAL_NED and SET_ACTUATOR_CONTROL_TARGET with PX4's
masks; malformed or unsupported ones are dropped and counted by reason.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, Final

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import common as mavlink

from pmpc_offboard.errors import InputError
from sim_bridge.core.autopilot.setpoints import ATT_IGNORE_ATTITUDE, ATT_IGNORE_THRUST
from sim_bridge.core.simulation import Simulation

__all__ = ["MESSAGES", "TORQUE_FULL_SCALE", "SetpointIntake"]

#: Full scale of the torque interface on the wire: SET_ACTUATOR_CONTROL_TARGET group 0 carries
#: [U2/10 N, U3/10 N, U4/1 N·m, U1/40 N] (PX4 order roll, pitch, yaw, thrust), the same fixed
#: constants as ``pmpc_offboard.link.codec.TorqueScale`` (tests/integration check they agree).
TORQUE_FULL_SCALE: tuple[float, float, float, float] = (40.0, 10.0, 10.0, 1.0)
#: The messages :meth:`SetpointIntake.handle` takes.
MESSAGES: Final = (
    "SET_ATTITUDE_TARGET", "SET_POSITION_TARGET_LOCAL_NED", "SET_ACTUATOR_CONTROL_TARGET",
)


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


class SetpointIntake:
    """Decodes offboard setpoints and hands them to the simulation's autopilot at its time.

    ``targets_me(sys, comp)`` says whether a message is for this vehicle; ``drop(reason,
    detail)`` counts what is dropped (``wrong_target``, ``non_finite``, ``rejected_setpoint``).
    """

    def __init__(
        self,
        simulation: Simulation,
        targets_me: Callable[[int, int], bool],
        drop: Callable[[str, str], None],
    ) -> None:
        self._sim = simulation
        self._targets_me = targets_me
        self._drop = drop
        self._decoders: dict[str, Callable[[Any], bool]] = {
            "SET_ATTITUDE_TARGET": self._attitude,
            "SET_POSITION_TARGET_LOCAL_NED": self._position,
            "SET_ACTUATOR_CONTROL_TARGET": self._actuator,
        }

    def handle(self, msg: Any) -> bool:
        """Apply one setpoint message; return True if the autopilot took it."""
        if not self._targets_me(msg.target_system, msg.target_component):
            self._drop("wrong_target", msg.get_type())
            return False
        return self._decoders[msg.get_type()](msg)

    def _attitude(self, msg: Any) -> bool:
        mask = int(msg.type_mask)
        q = np.asarray(msg.q, dtype=float)
        rates = np.array([msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate], dtype=float)
        thrust = float(msg.thrust)
        used = []
        if not mask & ATT_IGNORE_ATTITUDE:
            used += list(q)
        used += [rates[i] for i in range(3) if not mask & (1 << i)]
        if not mask & ATT_IGNORE_THRUST:
            used.append(thrust)
        if not _finite(*used):
            self._drop("non_finite", "SET_ATTITUDE_TARGET")
            return False
        if not mask & ATT_IGNORE_ATTITUDE and not 0.5 < float(np.linalg.norm(q)) < 1.5:
            self._drop("rejected_setpoint", "SET_ATTITUDE_TARGET q is not a unit quaternion")
            return False
        rates = np.where([bool(mask & (1 << i)) for i in range(3)], 0.0, rates)
        try:
            self._sim.autopilot.set_attitude_target(
                float(self._sim.t_s), q, rates, thrust, mask
            )
        except (InputError, ValueError) as exc:
            self._drop("rejected_setpoint", str(exc))
            return False
        return True

    def _position(self, msg: Any) -> bool:
        mask = int(msg.type_mask)
        if int(msg.coordinate_frame) != mavlink.MAV_FRAME_LOCAL_NED or mask & 512:
            self._drop("rejected_setpoint", "SET_POSITION_TARGET_LOCAL_NED frame/force")
            return False
        groups = (
            np.array([msg.x, msg.y, msg.z], dtype=float),
            np.array([msg.vx, msg.vy, msg.vz], dtype=float),
            np.array([msg.afx, msg.afy, msg.afz], dtype=float),
        )
        vecs: list[NDArray[np.float64] | None] = []
        for gi, g in enumerate(groups):
            bits = (mask >> (3 * gi)) & 0b111
            if bits == 0b111:
                vecs.append(None)
            elif bits == 0:
                if not _finite(*g):
                    self._drop("non_finite", "SET_POSITION_TARGET_LOCAL_NED")
                    return False
                vecs.append(g)
            else:  # per-axis masks (e.g. xy position + z velocity) are not modelled
                self._drop("rejected_setpoint", f"SET_POSITION_TARGET_LOCAL_NED mask {mask:#x}")
                return False
        yaw = None if mask & 1024 else float(msg.yaw)
        yaw_rate = None if mask & 2048 else float(msg.yaw_rate)
        if not _finite(*(v for v in (yaw, yaw_rate) if v is not None)):
            self._drop("non_finite", "SET_POSITION_TARGET_LOCAL_NED yaw")
            return False
        if all(v is None for v in vecs) and yaw is None and yaw_rate is None:
            self._drop("rejected_setpoint", "SET_POSITION_TARGET_LOCAL_NED ignores everything")
            return False
        try:
            self._sim.autopilot.set_position_target_ned(
                float(self._sim.t_s), vecs[0], vecs[1], vecs[2], yaw, yaw_rate
            )
        except (InputError, ValueError) as exc:
            self._drop("rejected_setpoint", str(exc))
            return False
        return True

    def _actuator(self, msg: Any) -> bool:
        if int(msg.group_mlx) != 0:
            self._drop("rejected_setpoint", f"SET_ACTUATOR_CONTROL_TARGET group {msg.group_mlx}")
            return False
        c = np.asarray(msg.controls[:4], dtype=float)
        if not _finite(*c):
            self._drop("non_finite", "SET_ACTUATOR_CONTROL_TARGET")
            return False
        if np.any(np.abs(c[:3]) > 1.0) or not 0.0 <= c[3] <= 1.0:
            self._drop("rejected_setpoint", "SET_ACTUATOR_CONTROL_TARGET controls out of range")
            return False
        # PX4 group 0 order [roll, pitch, yaw, thrust], normalised: U = control x full scale
        u = np.array([c[3] * TORQUE_FULL_SCALE[0], c[0] * TORQUE_FULL_SCALE[1],
                      c[1] * TORQUE_FULL_SCALE[2], c[2] * TORQUE_FULL_SCALE[3]])
        try:
            self._sim.autopilot.set_actuator_target(float(self._sim.t_s), u)
        except (InputError, ValueError) as exc:
            self._drop("rejected_setpoint", str(exc))
            return False
        return True
