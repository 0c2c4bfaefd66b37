"""Physical constants every layer shares, each written once (SI units).

:data:`GRAVITY_M_S2` is the paper's g = 9.8 m/s² (Qi et al. 2023, Sec. 4), not WGS-84's standard
gravity 9.80665 m/s². It is the simulated world's gravity: the plant, the autopilot's thrust
scaling, the MPC's model (eq. (1)), the reference's attitude map, the daemon's safety brake and
the simulator's accelerometer must all agree on it, and the reproduction's figures
(``pmpc-offboard reproduce``) depend on its value, so it stays the paper's.
"""

from __future__ import annotations

from typing import Final

#: [m/s²] gravitational acceleration, NED +z (paper Sec. 4).
GRAVITY_M_S2: Final = 9.8

__all__ = ["GRAVITY_M_S2"]
