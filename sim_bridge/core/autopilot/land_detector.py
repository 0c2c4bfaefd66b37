"""Land detection (PX4 land_detector, multicopter): landed state and ground contact."""

from __future__ import annotations

import logging

from pmpc_offboard.mavlink_enums import MavLandedState
from sim_bridge.core.autopilot.params import AutopilotParams
from sim_bridge.core.autopilot.scalars import DEG

__all__ = ["LandDetector"]

_LOG = logging.getLogger(__name__)


class LandDetector:
    """MAV_LANDED_STATE from the true state and the thrust command, stepped at the commander rate.

    ``landed_state`` may also be set by the commander and the flight tasks (TAKEOFF when a
    take-off starts, LANDING while descending), as PX4's land detector is told the phase.
    """

    def __init__(self, t_s: float = 0.0) -> None:
        self.reset(t_s)

    def reset(self, t_s: float = 0.0) -> None:
        """Reset to on the ground at height 0 (NED z), landed at ``t_s`` [s]."""
        self.landed_state = MavLandedState.ON_GROUND
        #: [m] NED z of the ground under the vehicle (set at arming and at each landing).
        self.ground_z = 0.0
        #: [s] when the last landing was detected.
        self.landed_t_s = t_s
        self._maybe_landed_since: float | None = None
        #: [s] since when the vehicle, asked to descend, does not (None: not in contact).
        self.ground_contact_since: float | None = None

    @property
    def in_air(self) -> bool:
        """Return True unless the vehicle is on the ground."""
        return self.landed_state is not MavLandedState.ON_GROUND

    def reset_ground_contact(self) -> None:
        """Forget ground contact (a new descent starts)."""
        self.ground_contact_since = None

    def lifted(self, s: list[float]) -> bool:
        """Return True when state ``s`` is clearly off the ground (15 cm up or climbing)."""
        return s[2] < self.ground_z - 0.15 or s[5] < -0.3

    def update(
        self,
        t: float,
        s: list[float],
        p: AutopilotParams,
        armed: bool,
        takeoff_mode: bool,
        mission_takeoff: bool,
        descending: bool,
        thrust_norm: float,
    ) -> bool:
        """Step at time ``t`` [s] with state ``s``; return True when a landing is detected now.

        ``takeoff_mode``: the vehicle is in AUTO.TAKEOFF (a lift-off is TAKEOFF, not IN_AIR);
        ``mission_takeoff``: a mission take-off item is flown (TAKEOFF is kept, as in
        AUTO.TAKEOFF); ``descending``: the vehicle is asked to descend (ground contact is "asked
        to descend, not descending"); ``thrust_norm`` the collective of the last mix (0..1).
        Disarmed, "maybe landed" needs only 0.1 s.
        """
        ls = self.landed_state
        if ls is MavLandedState.ON_GROUND:
            if armed and self.lifted(s):
                self.landed_state = (MavLandedState.TAKEOFF if takeoff_mode
                                     else MavLandedState.IN_AIR)
                self._maybe_landed_since = None
                _LOG.info("take-off detected at t=%.3f s", t)
            return False
        if ls is MavLandedState.TAKEOFF and not takeoff_mode and not mission_takeoff:
            self.landed_state = ls = MavLandedState.IN_AIR
        vz, vxy2 = s[5], s[3] * s[3] + s[4] * s[4]
        rot2 = s[9] * s[9] + s[10] * s[10] + s[11] * s[11]
        vert_low = abs(vz) < p.LNDMC_Z_VEL_MAX
        still = (vert_low and vxy2 < p.LNDMC_XY_VEL_MAX ** 2
                 and rot2 < (p.LNDMC_ROT_MAX * DEG) ** 2)
        # ground contact: asked to descend, not descending (PX4 ground_contact)
        if still and descending:
            if self.ground_contact_since is None:
                self.ground_contact_since = t
        else:
            self.ground_contact_since = None
        hover = p.MPC_THR_HOVER
        low_thrust = thrust_norm <= p.MPC_THR_MIN + 0.3 * (hover - p.MPC_THR_MIN)
        if not armed:
            low_thrust = True
        if still and low_thrust:
            if self._maybe_landed_since is None:
                self._maybe_landed_since = t
            elif t - self._maybe_landed_since >= p.LNDMC_TRIG_TIME or (not armed and (
                t - self._maybe_landed_since >= 0.1
            )):
                self.landed_state = MavLandedState.ON_GROUND
                self.landed_t_s = t
                self.ground_z = s[2]
                self._maybe_landed_since = None
                self.ground_contact_since = None
                _LOG.info("landing detected at t=%.3f s", t)
                return True
        else:
            self._maybe_landed_since = None
        return False
