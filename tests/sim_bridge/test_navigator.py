"""The mission executor in-process (Simulation + Navigator, no sockets): PX4's multicopter rules for
take-off, acceptance radius, hold time, heading, speed changes, land and return, the geofence
actions, and the refusals (no mission, a mission outside the fence)."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest

from pmpc_offboard.geodesy import LocalFrame
from pmpc_offboard.mavlink_enums import MavLandedState
from sim_bridge.core.autopilot.modes import FlightMode
from sim_bridge.core.geofence import Zone, inside_fence, point_in_polygon, zones_from_items
from sim_bridge.core.mission_store import Frame, MissionItem, MissionStore, MissionType
from sim_bridge.core.navigator import Navigator
from sim_bridge.core.navigator_params import NavigatorParams
from sim_bridge.core.simulation import Simulation

FRAME = LocalFrame(47.397742, 8.545594, 488.0)
NAN = math.nan


def item(cmd: int, n: float = 0.0, e: float = 0.0, alt: float = 3.0,
         params: tuple[float, float, float, float] = (NAN, NAN, NAN, NAN),
         frame: Frame = Frame.GLOBAL_RELATIVE_ALT, autocontinue: bool = True) -> MissionItem:
    if frame is Frame.MISSION:
        return MissionItem(cmd, frame, autocontinue, params, 0.0, 0.0, NAN)
    lat, lon, _ = FRAME.geodetic_from_ned(n, e, 0.0)
    return MissionItem(cmd, frame, autocontinue, params, lat, lon, alt)


class Flight:
    """A simulation with a navigator and a per-step log of what the tests look at."""

    def __init__(self, mission: list[MissionItem], fence: list[MissionItem] | None = None,
                 params: NavigatorParams | None = None) -> None:
        self.store = MissionStore()
        self.store.commit(MissionType.MISSION, mission, 1)
        if fence:
            self.store.commit(MissionType.FENCE, fence, 2)
        self.sim = Simulation()
        self.nav = Navigator(self.store, FRAME, params)
        self.ap = self.sim.autopilot
        self.ap.attach_navigator(self.nav)
        self.events: list[str] = []
        self.reached: list[tuple[float, int]] = []
        self.log: list[tuple[float, np.ndarray, int]] = []

    def run_until(self, done: Callable[[], bool], max_s: float) -> None:
        end = self.sim.t_s + max_s
        while not done():
            assert self.sim.t_s < end, f"timed out at t={self.sim.t_s:.1f} s: {self.events}"
            for _ in range(10):
                self.sim.step()
            p = self.nav.progress()
            if p.seq_reached >= 0 and (not self.reached or self.reached[-1][1] != p.seq_reached):
                self.reached.append((self.sim.t_s, p.seq_reached))
            self.events += [text for _, text in self.nav.pop_events()]
            self.log.append((self.sim.t_s, np.array(self.sim.state, dtype=float), p.seq_current))

    def steps(self, duration_s: float) -> None:
        """Run ``duration_s`` of simulated time."""
        end = self.sim.t_s + duration_s - 1e-9
        self.run_until(lambda: self.sim.t_s >= end, duration_s + 1.0)

    def start(self) -> None:
        assert self.ap.arm(0.0) == 0
        assert self.ap.set_mode(0.0, FlightMode.AUTO_MISSION) == 0


def test_takeoff_waypoints_radius_hold_heading_and_land() -> None:
    mission = [
        item(22, alt=3.0),
        item(16, 4.0, 0.0, 3.0, (1.5, 0.4, 0.0, NAN)),  # hold 1.5 s inside 0.4 m
        item(16, 4.0, 4.0, 4.0, (0.0, 0.6, 0.0, 90.0)),  # heading east
        item(21, 0.0, 4.0, 0.0),
    ]
    f = Flight(mission)
    f.start()
    f.run_until(lambda: not f.ap.armed and f.sim.t_s > 1.0, 60.0)
    assert [s for _, s in f.reached] == [0, 1, 2, 3]
    assert f.events[0] == "Executing Mission" and "Mission finished, landed" in f.events
    t = {s: tr for tr, s in f.reached}
    x_at = dict((round(tt, 2), x) for tt, x, _ in f.log)

    def state_at(tt: float) -> np.ndarray:
        return x_at[min(x_at, key=lambda k: abs(k - tt))]

    # take-off: reached within NAV_MC_ALT_RAD (0.8 m) of 3 m
    assert -state_at(t[0])[2] > 3.0 - 0.8 - 0.05
    # waypoint 1: ITEM_REACHED 1.5 s (the hold) after the vehicle entered the 0.4 m radius
    t_in = next(tt for tt, x, seq in f.log if seq == 1 and math.hypot(x[0] - 4.0, x[1]) <= 0.4)
    assert t[1] - t_in == pytest.approx(1.5, abs=0.05)
    assert math.hypot(state_at(t[1])[0] - 4.0, state_at(t[1])[1]) <= 0.4
    # waypoint 2: reached inside 0.6 m and 0.8 m vertically, heading within MIS_YAW_ERR of 90°
    x2 = state_at(t[2])
    assert math.hypot(x2[0] - 4.0, x2[1] - 4.0) <= 0.6 + 0.02 and abs(x2[2] + 4.0) <= 0.85
    assert abs(math.degrees(x2[8]) - 90.0) < 12.0 + 1.0
    # land: on the ground below the land item, disarmed by COM_DISARM_LAND
    xe = f.log[-1][1]
    assert math.hypot(xe[0], xe[1] - 4.0) < 0.5 and abs(xe[2]) < 0.1
    assert f.nav.progress().mission_state == 5  # COMPLETE
    assert f.ap.mode is FlightMode.AUTO_MISSION and f.ap.landed_state is MavLandedState.ON_GROUND


def test_do_change_speed_sets_the_leg_speed_and_minus_one_restores_cruise() -> None:
    mission = [
        item(22, alt=2.5),
        item(178, params=(1.0, 0.6, -1.0, 0.0), frame=Frame.MISSION),
        item(16, 6.0, 0.0, 2.5),
        item(178, params=(1.0, -1.0, -1.0, 0.0), frame=Frame.MISSION),
        item(16, 0.0, 0.0, 2.5),
    ]
    f = Flight(mission)
    f.start()
    f.run_until(lambda: f.nav.progress().mission_state == 5, 60.0)
    def cruise(seq: int) -> float:  # median ground speed over the middle of the leg
        return float(np.median([math.hypot(x[3], x[4]) for _, x, s in f.log
                                if s == seq and 2.0 < x[0] < 4.0]))

    assert cruise(2) == pytest.approx(0.6, abs=0.05)  # DO_CHANGE_SPEED ground speed 0.6 m/s
    assert cruise(4) == pytest.approx(2.0, abs=0.2)  # back to MPC_XY_CRUISE on the way home
    assert "Mission finished, loitering" in f.events
    assert f.ap.armed and f.ap.mode is FlightMode.AUTO_MISSION


def test_mission_starting_with_a_waypoint_climbs_first_and_rtl_item_returns() -> None:
    f = Flight([item(16, 3.0, 0.0, 4.0), item(20, frame=Frame.MISSION)])
    f.start()
    f.run_until(lambda: f.ap.mode is FlightMode.AUTO_RTL, 40.0)
    first = next(x for _, x, _ in f.log if math.hypot(x[0], x[1]) > 0.3)
    assert -first[2] > 2.0  # climbed (MIS_TAKEOFF_ALT 2.5 m) before flying over
    assert [s for _, s in f.reached] == [0, 1]
    f.run_until(lambda: not f.ap.armed and f.sim.t_s > 5.0, 60.0)
    xe = f.log[-1][1]
    assert math.hypot(xe[0], xe[1]) < 0.6  # landed at home


def test_no_mission_or_an_infeasible_one_is_refused() -> None:
    f = Flight([])
    assert f.ap.set_mode(0.0, FlightMode.AUTO_MISSION) == 2  # DENIED (TEMPORARILY_REJECTED on wire)
    bad = Flight([item(22), item(16, 8.0, 0.0, 3.0)],
                 fence=[item(5003, 0.0, 0.0, 0.0, (5.0, NAN, NAN, NAN), Frame.GLOBAL)])
    assert not bad.nav.mission_available()
    assert "Geofence violation for waypoint 1" in [t for _, t in bad.nav.pop_events()]
    bad.ap.set_mode(0.0, FlightMode.AUTO_MISSION)
    assert bad.ap.mode is not FlightMode.AUTO_MISSION
    assert bad.ap.arm(0.0) == 0 and bad.ap.mode is FlightMode.POSCTL


def test_finished_mission_restarts_after_a_disarm() -> None:
    f = Flight([item(22, alt=2.0), item(21, 0.0, 0.0, 0.0)])
    f.start()
    f.run_until(lambda: not f.ap.armed and f.sim.t_s > 1.0, 40.0)
    assert f.nav.progress().mission_state == 5
    f.ap.set_mode(f.sim.t_s, FlightMode.POSCTL)
    f.steps(0.1)
    assert f.ap.arm(f.sim.t_s) == 0
    assert f.ap.set_mode(f.sim.t_s, FlightMode.AUTO_MISSION) == 0
    f.run_until(lambda: f.ap.in_air, 5.0)
    assert f.store.current_seq == 0


@pytest.mark.parametrize(("action", "mode"), [
    (1, FlightMode.OFFBOARD), (2, FlightMode.AUTO_LOITER), (3, FlightMode.AUTO_RTL),
    (5, FlightMode.AUTO_LAND),
])
def test_geofence_breach_runs_gf_action(action: int, mode: FlightMode) -> None:
    fence = [item(5003, 0.0, 0.0, 0.0, (3.0, NAN, NAN, NAN), Frame.GLOBAL)]
    f = Flight([], fence, NavigatorParams(GF_ACTION=action))
    _fly_out_offboard(f, lambda: f.nav.fence.breached and f.ap.mode is mode)
    assert any(e.startswith("Geofence breached") for e in f.events)
    if action != 1:
        assert f.ap.failsafe == "geofence_breach"


def test_geofence_terminate_stops_the_motors_and_max_distance_counts() -> None:
    f = Flight([], params=NavigatorParams(GF_ACTION=4, GF_MAX_HOR_DIST=2.0))
    assert f.nav.geofence_present
    _fly_out_offboard(f, lambda: not f.ap.armed)
    assert f.ap.failsafe == "geofence_breach"


def _fly_out_offboard(f: Flight, done: Callable[[], bool]) -> None:
    ap = f.ap
    assert ap.arm(0.0) == 0 and ap.takeoff(0.0, 2.0) == 0
    f.run_until(lambda: ap.mode is FlightMode.AUTO_LOITER, 20.0)
    for k in range(300):  # stream position setpoints 6 m north, then switch to OFFBOARD
        ap.set_position_target_ned(f.sim.t_s, (6.0, 0.0, -2.0))
        f.steps(0.01)
        if k == 150:
            assert ap.set_mode(f.sim.t_s, FlightMode.OFFBOARD) == 0
        if done():
            return
    while not done():
        ap.set_position_target_ned(f.sim.t_s, (6.0, 0.0, -2.0))
        f.steps(0.01)
        assert f.sim.t_s < 60.0


def test_fence_geometry_and_px4_discards() -> None:
    square = [(0.0, 0.0), (10.0, 0.0), (10.0, 10.0), (0.0, 10.0)]
    assert point_in_polygon(5.0, 5.0, square) and not point_in_polygon(11.0, 5.0, square)
    verts = [item(5001, n, e, 0.0, (4.0, NAN, NAN, NAN), Frame.GLOBAL) for n, e in square]
    hole = item(5004, 5.0, 5.0, 0.0, (2.0, NAN, NAN, NAN), Frame.GLOBAL)
    zones, problems = zones_from_items([*verts, hole], FRAME)
    assert not problems and len(zones) == 2 and zones[0].inclusion and not zones[1].inclusion
    assert zones[0].vertices_ne[2] == pytest.approx((10.0, 10.0), abs=1e-6)
    assert inside_fence((1.0, 1.0, -2.0), zones, None, _limits())
    assert not inside_fence((5.5, 5.0, -2.0), zones, None, _limits())  # in the hole
    assert not inside_fence((12.0, 5.0, -2.0), zones, None, _limits())
    _, problems = zones_from_items(verts[:2], FRAME)
    assert problems  # an incomplete polygon is reported and skipped
    from sim_bridge.core.geofence import BreachMonitor

    mon = BreachMonitor()
    notes = mon.load([Zone(True, center_ne=(20.0, 0.0), radius_m=3.0)], (0.0, 0.0, 0.0), None,
                     False)
    assert notes == ["Geofence invalid, doesn't contain Home position"] and not mon.present


def _limits():  # type: ignore[no-untyped-def]
    from sim_bridge.core.geofence import FenceLimits

    return FenceLimits()
