"""QGroundControl plans -> mission items -> path -> a reference within the MPC's limits, and the
plan's geofence as a conservative box; every bad input named."""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np
import pytest

from pmpc_offboard.algorithm.path_reference import PathLimits, PathPoint, PathReference, path_limits
from pmpc_offboard.errors import InputError
from pmpc_offboard.geodesy import LocalFrame
from pmpc_offboard.mission.fence_box import fence_box
from pmpc_offboard.mission.items import FenceZone
from pmpc_offboard.mission.path import Home, check_inside_box, mission_path
from pmpc_offboard.mission.plan_file import parse_plan

HOME = Home(47.397742, 8.545594, 488.0)
FRAME = LocalFrame(HOME.lat_deg, HOME.lon_deg, HOME.alt_m)


def ll(n: float, e: float) -> tuple[float, float]:
    lat, lon, _ = FRAME.geodetic_from_ned(n, e, 0.0)
    return lat, lon


def simple(cmd: int, n: float = 0.0, e: float = 0.0, alt: float = 3.0, p1: Any = 0,
           p2: Any = 0, p4: Any = None, frame: int = 3) -> dict[str, Any]:
    lat, lon = ll(n, e)
    return {"type": "SimpleItem", "command": cmd, "frame": frame, "autoContinue": True,
            "params": [p1, p2, 0, p4, lat, lon, alt], "doJumpId": 1}


def plan_doc(items: list[dict[str, Any]], fence: dict[str, Any] | None = None) -> str:
    return json.dumps({
        "fileType": "Plan", "version": 1, "groundStation": "QGroundControl",
        "mission": {"version": 2, "firmwareType": 12, "vehicleType": 2, "cruiseSpeed": 15,
                    "hoverSpeed": 5, "items": items,
                    "plannedHomePosition": [HOME.lat_deg, HOME.lon_deg, HOME.alt_m]},
        "geoFence": fence or {"version": 2, "polygons": [], "circles": []},
        "rallyPoints": {"version": 2, "points": [[*ll(-2, 2), 5.0]]},
    })


MISSION = [
    simple(22, alt=2.0),
    simple(16, 4.0, 0.0, 2.0, p1=1.0),
    {"type": "SimpleItem", "command": 178, "frame": 2, "autoContinue": True,
     "params": [1, 0.5, -1, 0, 0, 0, 0]},
    simple(16, 4.0, 4.0, 3.0, p4=90.0),
    simple(206, frame=2),  # camera trigger distance: passed over
    simple(21, 0.0, 4.0, 0.0),
]


def test_plan_file_items_fence_rally_and_complex_survey() -> None:
    survey = {"type": "ComplexItem", "complexItemType": "survey", "version": 5,
              "TransectStyleComplexItem": {"Items": [simple(16, 1.0, 1.0), simple(16, 2.0, 1.0)]}}
    fence = {"version": 2, "polygons": [{"inclusion": True, "version": 1,
                                         "polygon": [ll(-5, -5), ll(10, -5), ll(10, 10),
                                                     ll(-5, 10)]}],
             "circles": [{"inclusion": False, "version": 1,
                          "circle": {"center": ll(8, 8), "radius": 1.0}}]}
    plan = parse_plan(plan_doc([*MISSION[:2], survey, *MISSION[2:]], fence), "p.plan")
    assert [i.command for i in plan.items] == [22, 16, 16, 16, 178, 16, 206, 21]
    assert plan.items[2].origin == "p.plan: mission.items[2].TransectStyleComplexItem.Items[0]"
    assert math.isnan(plan.items[3].params[3])  # null -> unset
    assert len(plan.fence) == 2 and plan.fence[0].inclusion and not plan.fence[1].inclusion
    assert len(plan.rally) == 1 and plan.planned_home == (HOME.lat_deg, HOME.lon_deg, 488.0)


@pytest.mark.parametrize(("doc", "message"), [
    ("{", "not JSON"),
    (json.dumps({"fileType": "Mission"}), "fileType"),
    (plan_doc([{"type": "Fancy"}]), "mission.items[0]: unknown item type 'Fancy'"),
    (plan_doc([{"type": "ComplexItem", "complexItemType": "StructureScan"}]),
     "mission.items[0]: complex item 'StructureScan' is not supported"),
    (plan_doc([{**simple(16), "params": [0, 0, 0]}]), "mission.items[0]: params must be"),
    (plan_doc([{**simple(16), "params": [0, 0, 0, 0, 95.0, 8.0, 3.0]}]),
     "mission.items[0]: latitude/longitude"),
    (plan_doc([simple(16), {**simple(16), "command": "x"}]), "mission.items[1]: command 'x'"),
    (plan_doc([simple(16)], {"version": 2, "polygons": [{"polygon": [[1, 2]]}]}),
     "geoFence.polygons[0]: polygon needs at least 3"),
    (plan_doc([simple(16)], {"version": 2, "circles": [{"circle": {"center": [1, 2],
                                                                   "radius": -1}}]}),
     "geoFence.circles[0]: circle.radius"),
])
def test_bad_plans_name_the_item(doc: str, message: str) -> None:
    with pytest.raises(InputError, match=message.replace("[", r"\[").replace("(", r"\(")):
        parse_plan(doc, "bad.plan")


def test_path_follows_px4_semantics_and_refuses_what_it_cannot_fly() -> None:
    plan = parse_plan(plan_doc(MISSION))
    pts = mission_path(plan.items, HOME, (0.0, 0.0, -1.0))
    pos = [tuple(round(c, 3) for c in p.pos_ned_m) for p in pts]
    assert pos == [(0.0, 0.0, -2.0), (4.0, 0.0, -2.0), (4.0, 4.0, -3.0), (0.0, 4.0, -3.0)]
    assert pts[1].hold_s == 1.0 and pts[2].speed_m_s == 0.5 and pts[1].speed_m_s == math.inf
    assert pts[2].yaw_rad == pytest.approx(math.pi / 2) and pts[3].yaw_rad is None
    jump = {"type": "SimpleItem", "command": 177, "frame": 2, "autoContinue": True,
            "params": [1, 2, 0, 0, 0, 0, 0]}
    bad = parse_plan(plan_doc([MISSION[0], jump]), "j.plan")
    with pytest.raises(InputError, match=r"j.plan: mission.items\[1\]: command 177"):
        mission_path(bad.items, HOME, (0.0, 0.0, -1.0))
    with pytest.raises(InputError, match=r"mission.items\[1\]: at NED \(4.0"):
        check_inside_box(pts, (-2.0, -2.0, -5.0), (3.0, 6.0, 0.5), "the geofence box")
    rtl = parse_plan(plan_doc([simple(16, 3.0, 0.0), {**simple(20, frame=2)}, simple(16, 9, 9)]))
    end = mission_path(rtl.items, Home(HOME.lat_deg, HOME.lon_deg, HOME.alt_m, (1.0, 2.0, 0.0)),
                       (1.0, 2.0, -1.0))
    assert [tuple(round(c, 3) for c in p.pos_ned_m) for p in end][-1] == (1.0, 2.0, -3.0)
    assert len(end) == 2  # nothing after the return is flown


def test_reference_is_smooth_and_within_the_limits() -> None:
    lim = PathLimits((0.8, 0.8, 0.5), 1.0, 1.5, 0.2)
    pts = (PathPoint((6.0, 0.0, -2.0), hold_s=1.0), PathPoint((6.0, 3.0, -3.0), yaw_rad=1.0),
           PathPoint((0.0, 3.0, -3.0), speed_m_s=0.4))
    ref = PathReference(pts, (0.0, 0.0, -2.0), 0.0, lim)
    t = np.arange(-1.0, ref.end_t_s + 2.0, 0.005)
    p, v, a = ref._pva(t)
    _yaw, rate = ref._yaw(t, v, a)
    assert np.all(np.abs(v) <= np.array(lim.velocity_max_ned_m_s) + 1e-9)
    assert np.max(np.linalg.norm(a, axis=1)) <= lim.acc_max_m_s2 + 1e-9
    jerk = np.linalg.norm(np.diff(a, axis=0), axis=1) / 0.005
    assert np.max(jerk) <= lim.jerk_max_m_s3 * 1.02
    assert np.max(np.abs(rate)) <= lim.yaw_rate_max_rad_s + 1e-9
    # continuous position and velocity (no jumps between segments): p' = v, v' = a
    dt = 0.005
    assert np.max(np.abs(np.diff(p, axis=0) - 0.5 * (v[1:] + v[:-1]) * dt)) < 1e-5
    assert np.max(np.linalg.norm(np.diff(v, axis=0), axis=1)) < lim.acc_max_m_s2 * dt * 1.01
    # it reaches every point at rest and holds
    for pt in pts:
        d = np.linalg.norm(p - np.asarray(pt.pos_ned_m), axis=1)
        k = int(np.argmin(d))
        assert d[k] < 1e-9 and np.linalg.norm(v[k]) < 1e-9
    assert np.allclose(p[t > ref.end_t_s][-1], (0.0, 3.0, -3.0))
    slow = np.linalg.norm(v[(p[:, 0] < 5.0) & (p[:, 1] > 2.9)], axis=1)
    assert slow.max() == pytest.approx(0.4, abs=1e-6)  # the leg's DO_CHANGE_SPEED cap
    states = ref.target_states(t[::40])
    assert states.shape == (len(t[::40]), 12) and np.all(np.isfinite(states))


def test_limits_come_from_the_mpc_bounds() -> None:
    lim = path_limits((-1.0, -1.0, -0.5), (1.0, 1.0, 1.0), (0.2, 0.2, 0.3), 0.35)
    assert lim.velocity_max_ned_m_s == pytest.approx((0.8, 0.8, 0.4))
    assert lim.acc_max_m_s2 == pytest.approx(0.8 * 9.8 * math.tan(0.35))
    assert lim.jerk_max_m_s3 == pytest.approx(0.8 * 9.8 * 0.2)
    assert lim.yaw_rate_max_rad_s == pytest.approx(0.24)


def test_fence_box_is_inside_the_fence_and_grows_to_the_limits() -> None:
    square = FenceZone(True, (ll(-6, -6), ll(6, -6), ll(6, 6), ll(-6, 6)), origin="square")
    box = fence_box([square], HOME, [(0.0, 0.0), (2.0, 2.0)], (-10.0, -10.0), (10.0, 10.0))
    assert box == pytest.approx((-6.0, -6.0, 6.0, 6.0), abs=0.6)
    assert box[0] >= -6.0 and box[2] <= 6.0  # never beyond the polygon
    hole = FenceZone(False, center=ll(4.0, 0.0), radius_m=1.0, origin="hole")
    box2 = fence_box([square, hole], HOME, [(0.0, 0.0)], (-10.0, -10.0), (10.0, 10.0))
    assert box2[2] <= 3.0 + 1e-9 or box2[3] <= -1.0 or box2[1] >= 1.0  # the hole stays out
    small = fence_box([square], HOME, [(0.0, 0.0)], (-2.0, -3.0), (2.0, 3.0))
    assert small == pytest.approx((-2.0, -3.0, 2.0, 3.0))  # the configured box is the limit
    with pytest.raises(InputError, match="square: the path's box"):
        fence_box([square], HOME, [(0.0, 0.0), (8.0, 0.0)], (-10.0, -10.0), (10.0, 10.0))
