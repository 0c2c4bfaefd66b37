"""Which vehicle found armed in the air the daemon may take back (the resume path's checks).

A vehicle found **armed** is refused ("already armed: land and disarm it first", outcome
``aborted``, exit 1) unless ``resume_airborne`` (``fly --resume-airborne``) is set. Then the
**resume path** (a daemon restarted mid-flight, ``Supervisor``) takes back a vehicle that is
armed, in the air (MAV_LANDED_STATE 2) and in PX4's Hold:

connect -> wait for telemetry and the landed state -> resume checks -> pre-stream level hover
setpoints (> 1 s; PX4 ignores them outside OFFBOARD) -> checks again -> OFFBOARD holding the
position the vehicle is at *now* (no jump) -> hold ``RESUME_HOLD_S`` -> approach the reference
start -> track for the configured duration -> land -> disarm -> summary (``resumed``).
No ARM and no take-off command is ever sent on this path; ``track_start_s`` is ignored (the
vehicle's clock has moved on: tracking starts after the approach).

What it resumes from, and why (a PX4 user's expectations):

- ``AUTO_LOITER`` (Hold): resumed. It is where PX4's offboard-loss failsafe leaves a vehicle
  whose controller died (``COM_OBL_RC_ACT`` 5) and where an operator parks one; no human is
  flying it and PX4 holds a valid position.
- ``OFFBOARD``: another controller may still be streaming, or PX4 has not yet noticed that
  ours died. The daemon sends nothing and waits up to ``RESUME_OFFBOARD_WAIT_S`` of vehicle time
  for PX4's offboard-loss failsafe to leave OFFBOARD, then decides on the mode it went to; still
  OFFBOARD: refused (two controllers must not fight).
- ``AUTO_LAND``, ``AUTO_RTL``, ``AUTO_PRECLAND`` (a failsafe or an operator ends the flight),
  MAV_LANDED_STATE 3/4 (taking off, landing), or sinking faster than ``RESUME_MAX_SINK_M_S``:
  refused: PX4's decision to end the flight is never fought.
- ``POSCTL``, ``ALTCTL``, ``MANUAL``, ``STABILIZED``, ``ACRO``, ``RATTITUDE``: a pilot has the
  sticks (PX4's RC failsafe modes with RC present; ALTCTL is also PX4's fallback without a valid
  position estimate): refused; switch to Hold to let the daemon resume.
- ``AUTO_MISSION``, ``AUTO_TAKEOFF`` and anything else: refused (the vehicle is busy).
- armed on the ground, outside the geofence, no landed state within ``phase_timeout_s``:
  refused.

A refusal sends no command at all: outcome ``aborted``, reason ``resume refused: ...``, exit
status 1, logged at ERROR. Once the vehicle has shown OFFBOARD, the flight is like any other
(takeover watch, stale failsafe, stop request = land). Before that, the daemon has not flown the
vehicle and leaves it where PX4 holds it: a denied OFFBOARD is an ``aborted`` flight without a
landing, a stop request an ``interrupted`` one without a landing.

Pure: :func:`resume_refusal` judges one status and state; the supervisor runs the path.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from pmpc_offboard.algorithm.layout import POS, VEL
from pmpc_offboard.errors import VehicleError
from pmpc_offboard.mavlink_enums import MavLandedState
from pmpc_offboard.service.safety import SafetyLimits, clamp_to_geofence
from pmpc_offboard.service.vehicle_status import VehicleStatus

FloatArray = NDArray[np.float64]

#: PX4 modes (``px4_modes.px4_mode_name``) the resume path takes a vehicle back from.
RESUMABLE_MODES = ("AUTO_LOITER",)
#: modes in which PX4 ends the flight (failsafe or operator): never resumed.
LANDING_MODES = ("AUTO_LAND", "AUTO_RTL", "AUTO_PRECLAND")
#: modes in which a pilot flies the vehicle with RC sticks: never resumed.
PILOT_MODES = ("POSCTL", "ALTCTL", "MANUAL", "STABILIZED", "ACRO", "RATTITUDE")
#: [s] vehicle time the resume path waits for PX4 to leave OFFBOARD (COM_OF_LOSS_T 1 s + margin).
RESUME_OFFBOARD_WAIT_S = 3.0
#: [m/s] a vehicle sinking faster than this (NED down velocity) is not resumed.
RESUME_MAX_SINK_M_S = 0.3
#: [s] vehicle time the resumed vehicle holds its position in OFFBOARD before the approach.
RESUME_HOLD_S = 1.0
#: reason prefix of every refusal of the resume path.
RESUME_REFUSED = "resume refused"


def resume_refusal(
    status: VehicleStatus,
    state: Callable[[], FloatArray],
    *,
    altitude_floor_m: float | None,
    limits: SafetyLimits,
    margin_m: float,
) -> str | None:
    """Return why the armed vehicle may not be resumed now, or None if it may.

    ``state()`` returns the assembled 12-state (position m NED, velocity m/s NED, ...); it is
    read only once the status has passed (it may raise VehicleError). ``altitude_floor_m`` [m
    above the take-off ground] and the geofence ``limits`` minus ``margin_m`` [m] are those the
    flight keeps.
    """
    st = status
    mode = st.mode
    if not st.armed:
        return "the vehicle disarmed"
    if st.landed_state == MavLandedState.ON_GROUND:
        return "the vehicle is armed on the ground: disarm it first"
    if st.landed_state in (MavLandedState.TAKEOFF, MavLandedState.LANDING):
        what = "taking off" if st.landed_state == MavLandedState.TAKEOFF else "landing"
        return f"the vehicle is {what} (MAV_LANDED_STATE {st.landed_state}) in {mode}"
    if st.landed_state != MavLandedState.IN_AIR:
        return f"landed state {st.landed_state} unknown"
    if mode in LANDING_MODES:
        return (f"PX4 is in {mode} (a failsafe or an operator ends the flight): "
                "not fought")
    if mode in PILOT_MODES:
        return (f"{mode} is a pilot's mode (RC sticks): switch to Hold (AUTO_LOITER) "
                "to let the daemon resume")
    if mode == "OFFBOARD":
        return "another controller is still streaming setpoints in OFFBOARD"
    if mode not in RESUMABLE_MODES:
        return f"{mode} is not a hold the daemon resumes from (only {RESUMABLE_MODES})"
    x = state()
    sink = float(x[VEL][2])
    if sink > RESUME_MAX_SINK_M_S:
        return f"the vehicle is descending at {sink:.2f} m/s"
    pos = np.asarray(x[POS], dtype=float)
    floor = altitude_floor_m
    if floor is not None and -float(pos[2]) < floor:
        return (f"the vehicle is {-float(pos[2]):.2f} m above the take-off ground, below "
                f"the altitude floor ({floor:.2f} m)")
    inside = clamp_to_geofence(pos, limits, margin_m)
    if float(np.linalg.norm(inside - pos)) > 1e-6:
        return (f"the vehicle at {np.round(pos, 2).tolist()} m NED is outside the geofence "
                "(minus its margin): holding it there would be a jump")
    return None


def refuse_resume(why: str) -> VehicleError:
    """Return the error that refuses the resume path for ``why`` (no command is sent)."""
    return VehicleError(f"{RESUME_REFUSED}: {why}")
