"""The MPC's stored plan: the warm start shifted step by step, and the previous-plan fallback.

After each solved step the plan (u_0..u_{N−1}, x_0..x_N) is kept. The next step linearises
about it shifted by one step (the real-time iteration's initial guess, Alg. 2 step 3); a step
whose QP fails flies the stored plan shifted once more (``FALLBACK_PREVIOUS``) until it runs
out (``FALLBACK_HOVER`` is then the caller's). The ``serial`` changes with every change of the
plan, so a preparation made from an older plan is known to be stale.
"""

from __future__ import annotations

from typing import Final

import numpy as np
from numpy.typing import NDArray

from pmpc_offboard.algorithm.layout import ANGLE_INDICES, YAW, Interface

FloatArray = NDArray[np.float64]

_ANGLES: Final = np.array(ANGLE_INDICES)


class StoredPlan:
    """The last plan of an N-step MPC and its age in ticks (module docstring)."""

    def __init__(self, horizon: int, interface: Interface) -> None:
        self._n = horizon
        self._interface = interface
        self._u: FloatArray | None = None
        self._x: FloatArray | None = None
        #: ticks since the stored plan was solved (0 = solved on the last call)
        self._age = 0
        #: bumped whenever the stored plan changes (a preparation shifted from it goes stale)
        self.serial = 0

    def reset(self) -> None:
        """Forget the plan (the next step starts cold)."""
        self._u = None
        self._x = None
        self._age = 0
        self.serial += 1

    @property
    def exists(self) -> bool:
        """Return True if a plan is stored (however old)."""
        return self._u is not None and self._x is not None

    def last(self) -> FloatArray | None:
        """Return the states x_0..x_N (N+1, 12) of the plan the last step solved, or None.

        None when there is none or the last step fell back (the plan is then a shifted one).
        """
        if self._x is None or self._age != 0:
            return None
        return self._x

    def store(self, u_plan: FloatArray, x_plan: FloatArray) -> None:
        """Keep a solved plan: inputs (N, 4) and states x_0..x_N (N+1, 12)."""
        self._u, self._x, self._age = u_plan, x_plan, 0
        self.serial += 1

    def shifted(self, x0: FloatArray) -> tuple[FloatArray, FloatArray] | None:
        """Return the plan shifted one step further from x0 as (x̄ (N,12), ū (N,4)), or None.

        None without a plan or when it has no steps left. The angles are kept continuous with
        x0 (it is wrapped, the plan is not), as is the attitude interface's yaw set-point.
        """
        n = self._n
        if self._u is None or self._x is None or self._age >= n - 1:
            return None
        s = self._age + 1
        u_bar = np.vstack([self._u[s:], np.repeat(self._u[-1:], s, axis=0)])
        x_tail = np.vstack([self._x[s + 1 :], np.repeat(self._x[-1:], s, axis=0)])
        x_bar = np.vstack([x0[None], x_tail[: n - 1]])
        d = x_bar[1:, _ANGLES] - x0[_ANGLES]
        x_bar[1:, _ANGLES] = x0[_ANGLES] + (d + np.pi) % (2.0 * np.pi) - np.pi
        if self._interface is Interface.ATTITUDE:
            du = u_bar[:, 3] - x0[YAW]
            u_bar[:, 3] = x0[YAW] + (du + np.pi) % (2.0 * np.pi) - np.pi
        return x_bar, u_bar

    def fall_back(self, x: FloatArray) -> tuple[FloatArray, FloatArray] | None:
        """Age the plan one tick and return it from x as (u (N, 4), x_0..x_N), or None.

        ``FALLBACK_PREVIOUS``: the stored plan shifted by its age, its first state replaced by
        the measured x. None without a plan or when it has no steps left (nothing is changed).
        """
        n = self._n
        if self._u is None or self._x is None or self._age >= n - 1:
            return None
        self._age += 1
        self.serial += 1
        s = self._age
        u_plan = np.vstack([self._u[s:], np.repeat(self._u[-1:], s, axis=0)])
        x_plan = np.vstack([x[None], self._x[s + 1 :], np.repeat(self._x[-1:], s, axis=0)])
        return u_plan, x_plan
