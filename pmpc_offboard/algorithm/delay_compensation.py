"""Delay compensation: states between two samples, and the delay a setpoint takes to act.

With an input that takes effect a fraction alpha of a period after its sample, the transitions
``ParallelMPC`` learns (Alg. 3 steps 7-12) run between states interpolated to the instants the
inputs took effect, and the MPC plans from the state predicted for that instant.
"""

from __future__ import annotations

from typing import Final

import numpy as np
from numpy.typing import NDArray

from pmpc_offboard.algorithm.layout import ANGLE_INDICES
from pmpc_offboard.frames import wrap_angle

FloatArray = NDArray[np.float64]

_ANGLES: Final = np.array(ANGLE_INDICES)
#: largest input delay handled, in control periods (beyond: clipped)
MAX_DELAY_FRACTION: Final = 0.95


def interpolate_state(a: FloatArray, b: FloatArray, alpha: float) -> FloatArray:
    """Return the state alpha of the way from a to b (12,); Euler angles along the short arc.

    The delayed transitions of ``ParallelMPC.step`` (Alg. 3 steps 7-12 at the instants the
    inputs took effect) and the replay of a real-time flight (``replay.timeseries``) share it.
    """
    d = b - a
    d[_ANGLES] = wrap_angle(d[_ANGLES])
    out = np.asarray(a + alpha * d)
    out[_ANGLES] = wrap_angle(out[_ANGLES])  # like a measured state (the arc may cross ±π)
    return out
