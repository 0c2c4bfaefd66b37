"""A mission (downloaded from the vehicle, or a QGroundControl plan) made ready to fly offboard.

``--trajectory mission`` downloads the vehicle's mission and fence; ``--plan FILE`` reads a plan
(checked before anything connects: a bad file is an InputError, exit 2). Either way the items
become a path (``mission.path``) from the take-off point, every point must lie inside the
configured geofence box, the path becomes a :class:`~pmpc_offboard.algorithm.path_reference.
PathReference` within the MPC's velocity/acceleration/jerk/heading-rate limits, and the plan's
geofence bounds the safety filter as its conservative box (``mission.fence_box``), intersected
with the configured box. The track lasts the path's duration plus a settling hold.
"""

from __future__ import annotations

import asyncio
import dataclasses
import logging
import math
from dataclasses import dataclass
from typing import Any

from pmpc_offboard.algorithm.path_reference import PathReference, path_limits
from pmpc_offboard.algorithm.quadrotor import input_bounds
from pmpc_offboard.errors import ConfigError, LinkError, VehicleError
from pmpc_offboard.link import mission as mission_link
from pmpc_offboard.link.px4 import Px4Client
from pmpc_offboard.mission.fence_box import fence_box
from pmpc_offboard.mission.items import Plan
from pmpc_offboard.mission.path import Home, check_inside_box, mission_path
from pmpc_offboard.mission.plan_file import read_plan
from pmpc_offboard.service.flight_config import FlightConfig
from pmpc_offboard.service.safety import SafetyLimits

log = logging.getLogger(__name__)

#: [s] hold at the end of the path before the landing (the vehicle settles on the last point).
SETTLE_S = 2.0
#: Trajectory names that fly a mission.
MISSION_TRAJECTORIES = ("mission", "plan")


@dataclass(frozen=True)
class MissionSetup:
    """What a mission flight needs: the reference, the safety limits, what to report."""

    reference: PathReference
    limits: SafetyLimits
    duration_s: float
    info: dict[str, Any]


def load_plan(cfg: FlightConfig) -> Plan | None:
    """Return the plan file of ``cfg`` (parsed now, before connecting), None for a download."""
    if cfg.trajectory == "plan":
        if not cfg.plan_path:
            raise ConfigError("trajectory 'plan' needs plan_path (--plan FILE.plan)")
        return read_plan(cfg.plan_path)
    return None


async def fetch_vehicle_plan(client: Px4Client, cfg: FlightConfig, plan: Plan | None,
                             home: Home | None) -> tuple[Plan, Home]:
    """Return (plan, home): download the mission and fence if ``plan`` is None; ask home if None.

    Runs the client's receiver for the time of the exchange (the flight's task group starts it
    again afterwards).
    """
    async with asyncio.TaskGroup() as tg:
        rx = tg.create_task(client.run_receiver())
        try:
            try:
                await client.wait_heartbeat(cfg.connect_timeout_s)
            except VehicleError as exc:
                raise LinkError(f"no vehicle answered: {exc}") from exc
            if home is None:
                home = await mission_link.fetch_home(client)
            if plan is None:
                items = await mission_link.download(client, mission_link.MISSION)
                if not items:
                    raise VehicleError("the vehicle has no mission to fly (upload one first)")
                fence = mission_link.decode_fence(
                    await mission_link.download(client, mission_link.FENCE))
                plan = Plan(tuple(items), fence, source="the vehicle's mission")
        finally:
            rx.cancel()
    return plan, home


def build_mission(cfg: FlightConfig, plan: Plan, home: Home,
                  limits: SafetyLimits, mpc: Any) -> MissionSetup:
    """Return the mission's reference and safety limits (module docstring); InputError if bad."""
    h = home.local_ned_m
    start = (h[0], h[1], h[2] - cfg.takeoff_alt_m)
    points = mission_path(plan.items, home, start)
    lo, hi = limits.geofence_min_ned_m, limits.geofence_max_ned_m
    check_inside_box(points, lo, hi, "the geofence box")
    required = [(p.pos_ned_m[0], p.pos_ned_m[1]) for p in points] + [(start[0], start[1])]
    box = fence_box(plan.fence, home, required, (lo[0], lo[1]), (hi[0], hi[1]))
    fenced = dataclasses.replace(limits, geofence_min_ned_m=(box[0], box[1], lo[2]),
                                 geofence_max_ned_m=(box[2], box[3], hi[2]))
    tilt = min(limits.tilt_max_rad, _mpc_tilt(mpc))
    plimits = path_limits(mpc.velocity_min_m_s, mpc.velocity_max_m_s, mpc.euler_rate_max_rad_s,
                          tilt)
    ref = PathReference(tuple(points), start, 0.0, plimits)
    info = {
        "source": plan.source,
        "items": len(plan.items),
        "path_points": [[round(c, 3) for c in p.pos_ned_m] for p in points],
        "path_duration_s": round(ref.end_t_s, 3),
        "path_limits": dataclasses.asdict(plimits),
        "fence_zones": len(plan.fence),
        "geofence_box_ned_m": [list(fenced.geofence_min_ned_m), list(fenced.geofence_max_ned_m)],
        "rally_points": len(plan.rally),
    }
    if plan.fence:
        log.warning("the plan's geofence is enforced as its conservative box: north "
                    "[%.1f, %.1f] m, east [%.1f, %.1f] m", box[0], box[2], box[1], box[3])
    log.info("mission: %d item(s) -> %d path point(s), %.1f s", len(plan.items), len(points),
             ref.end_t_s)
    return MissionSetup(ref, fenced, ref.end_t_s + SETTLE_S, info)


def _mpc_tilt(mpc: Any) -> float:
    """Return the MPC's roll/pitch setpoint bound [rad] (attitude interface; else no bound)."""
    if str(mpc.interface) != "attitude":
        return math.inf
    hi = mpc.u_max if mpc.u_max is not None else tuple(input_bounds(mpc.interface)[1])
    tilt = min(abs(float(hi[1])), abs(float(hi[2])))
    return tilt if math.isfinite(tilt) and tilt > 0.0 else math.radians(20.0)


__all__ = ["MISSION_TRAJECTORIES", "MissionSetup", "build_mission", "fetch_vehicle_plan",
           "load_plan"]
