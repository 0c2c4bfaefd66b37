"""The daemon flies missions on the built-in simulator: a QGroundControl plan file (--plan) and
the vehicle's own mission, downloaded over MAVLink (--trajectory mission)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from pmpc_offboard.cli import main as cli_main
from pmpc_offboard.geodesy import LocalFrame
from pmpc_offboard.service.flight_config import FlightConfig
from pmpc_offboard.service.runner import SimHooks, fly
from sim_bridge.core.mission_store import Frame, MissionItem, MissionType

pytestmark = pytest.mark.integration

FRAME = LocalFrame(47.397742, 8.545594, 488.0)  # the built-in simulator's home
NAN = math.nan


def ll(n: float, e: float) -> tuple[float, float]:
    lat, lon, _ = FRAME.geodetic_from_ned(n, e, 0.0)
    return lat, lon


def write_plan(path: Path, fence_radius_m: float = 6.0) -> Path:
    def wp(n: float, e: float, alt: float, cmd: int = 16) -> dict[str, object]:
        return {"type": "SimpleItem", "command": cmd, "frame": 3, "autoContinue": True,
                "params": [0, 0, 0, None, *ll(n, e), alt]}

    doc = {"fileType": "Plan", "version": 1, "groundStation": "QGroundControl",
           "mission": {"version": 2, "items": [wp(0, 0, 1.0, 22), wp(1.5, 0, 1.0),
                                               wp(1.5, 1.0, 1.2), wp(0, 1.0, 0, 21)],
                       "plannedHomePosition": [*ll(0, 0), 488.0]},
           "geoFence": {"version": 2, "polygons": [],
                        "circles": [{"inclusion": True, "version": 1,
                                     "circle": {"center": list(ll(0, 0)),
                                                "radius": fence_radius_m}}]},
           "rallyPoints": {"version": 2, "points": []}}
    path.write_text(json.dumps(doc))
    return path


def config(**over: object) -> FlightConfig:
    base: dict[str, object] = dict(scenario="nominal", sim_time_mode="lockstep",
                                   track_start_s=None)
    base.update(over)
    return FlightConfig(**base)  # type: ignore[arg-type]


@pytest.mark.slow
@pytest.mark.timeout(300)
async def test_daemon_flies_a_plan_file_inside_its_fence(tmp_path: Path) -> None:
    plan = write_plan(tmp_path / "short.plan")
    res = await fly(config(plan_path=str(plan)), vehicle_uri=None, out_dir=tmp_path / "out")
    assert res.ok, res.reason
    m = res.summary["mission"]
    assert m["items"] == 4 and m["fence_zones"] == 1
    assert [p[:2] for p in m["path_points"]] == [[0.0, 0.0], [1.5, 0.0], [1.5, 1.0], [0.0, 1.0]]
    (lo, hi) = m["geofence_box_ned_m"]
    # the circle of 6 m enforced as a box inside it, within the configured ±10 m box
    corners = [(lo[0], lo[1]), (lo[0], hi[1]), (hi[0], lo[1]), (hi[0], hi[1])]
    assert all(math.hypot(n, e) <= 6.0 for n, e in corners)
    duration = res.summary["config"]["duration_s"]
    assert duration == pytest.approx(m["path_duration_s"] + 2.0, abs=1e-3)
    assert res.summary["rmse_m"]["full"] < 0.3  # the MPC followed the path


def test_bad_plans_exit_2_naming_the_problem(tmp_path: Path, capsys) -> None:
    # an unknown item type is refused before anything connects
    bad = tmp_path / "bad.plan"
    bad.write_text(json.dumps({"fileType": "Plan", "version": 1,
                               "mission": {"version": 2, "items": [{"type": "Weird"}]}}))
    assert cli_main(["fly", "--plan", str(bad), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "mission.items[0]: unknown item type 'Weird'" in err
    # a path that leaves the plan's fence is refused before the take-off
    far = write_plan(tmp_path / "far.plan", fence_radius_m=1.0)
    assert cli_main(["fly", "--plan", str(far), "--out", str(tmp_path / "o2")]) == 2
    assert "not inside the plan's geofence" in capsys.readouterr().err


@pytest.mark.slow
@pytest.mark.timeout(300)
async def test_daemon_downloads_and_flies_the_vehicles_mission(tmp_path: Path) -> None:
    def upload(vehicle: object) -> None:
        lat, lon = ll(1.5, 0.0)
        items = [MissionItem(22, Frame.GLOBAL_RELATIVE_ALT, True, (NAN,) * 4, *ll(0, 0), 1.0),
                 MissionItem(16, Frame.GLOBAL_RELATIVE_ALT, True, (0, 0, 0, NAN), lat, lon, 1.0),
                 MissionItem(21, Frame.GLOBAL_RELATIVE_ALT, True, (NAN,) * 4, lat, lon, 0.0)]
        vehicle.missions.commit(MissionType.MISSION, items, 7)  # type: ignore[attr-defined]

    res = await fly(config(trajectory="mission"), vehicle_uri=None, out_dir=tmp_path,
                    sim_hooks=SimHooks(on_start=upload))
    assert res.ok, res.reason
    pts = np.array(res.summary["mission"]["path_points"])
    # degE7 on the wire: within a centimetre of where the mission was made
    assert np.allclose(pts[:, :2], [[0.0, 0.0], [1.5, 0.0], [1.5, 0.0]], atol=0.01)
    assert res.summary["mission"]["source"] == "the vehicle's mission"
