"""One source of truth for the index of every component of the state and input vectors.

The state is the paper's 12-vector S of eq. (1), expressed in the NED world frame with ZYX Euler
angles of the FRD body frame (the paper writes it z-up; ``sim_bridge.core.paper_frame`` documents
the map):

    S = [x_n, y_e, z_d, vx_n, vy_e, vz_d, roll, pitch, yaw, roll_rate, pitch_rate, yaw_rate]

with positions in m, velocities in m/s (NED), Euler angles in rad and *Euler-angle rates*
(φ̇, θ̇, ψ̇) in rad/s: the paper's V_a, not body rates (``pmpc_offboard.frames`` converts).

Inputs depend on the control interface (docs/design.md, "Control interfaces"):

- ``attitude``: [thrust_norm (0..1), roll_sp_rad, pitch_sp_rad, yaw_sp_rad]
- ``rates``:    [thrust_norm (0..1), p_sp_rad_s, q_sp_rad_s, r_sp_rad_s] (FRD body rates)
- ``torque``:   [U1_N, U2_N, U3_N, U4_N_m] as in eq. (1): collective thrust U1, differential
  forces U2, U3 (roll torque = L·U2, pitch torque = L·U3 in the FRD body frame) and yaw torque U4.
"""

from __future__ import annotations

from enum import StrEnum
from typing import Final

NX: Final = 12
NU: Final = 4

POS: Final = slice(0, 3)
VEL: Final = slice(3, 6)
EULER: Final = slice(6, 9)
EULER_RATES: Final = slice(9, 12)

X_N, Y_E, Z_D = 0, 1, 2
VX, VY, VZ = 3, 4, 5
ROLL, PITCH, YAW = 6, 7, 8
ROLL_RATE, PITCH_RATE, YAW_RATE = 9, 10, 11

#: Indices of the angles (wrapped to (-π, π] where differences are taken).
ANGLE_INDICES: Final = (ROLL, PITCH, YAW)

STATE_NAMES: Final = (
    "x_n_m", "y_e_m", "z_d_m",
    "vx_n_m_s", "vy_e_m_s", "vz_d_m_s",
    "roll_rad", "pitch_rad", "yaw_rad",
    "roll_rate_rad_s", "pitch_rate_rad_s", "yaw_rate_rad_s",
)


class Interface(StrEnum):
    """Control interface between the MPC and the vehicle (docs/design.md, "Control interfaces")."""

    ATTITUDE = "attitude"
    RATES = "rates"
    TORQUE = "torque"


INPUT_NAMES: Final = {
    Interface.ATTITUDE: ("thrust_norm", "roll_sp_rad", "pitch_sp_rad", "yaw_sp_rad"),
    Interface.RATES: ("thrust_norm", "p_sp_rad_s", "q_sp_rad_s", "r_sp_rad_s"),
    Interface.TORQUE: ("U1_N", "U2_N", "U3_N", "U4_N_m"),
}

#: Index of the collective thrust in every interface's input vector.
U_THRUST: Final = 0
