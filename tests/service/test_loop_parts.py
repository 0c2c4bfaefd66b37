"""The control loop's and the supervisor's pure parts, each on its own.

Overrun window, input delay, plan fallback, the resume policy's checks and the controller.csv
row: what the loop and the supervisor tests exercise together, pinned here case by case.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from pmpc_offboard.errors import VehicleError
from pmpc_offboard.mavlink_enums import MavLandedState
from pmpc_offboard.service.input_delay import DELAY_EWMA_ALPHA, InputDelay
from pmpc_offboard.service.overrun import OverrunWindow
from pmpc_offboard.service.plan_fallback import PlanFallback
from pmpc_offboard.service.resume_policy import RESUME_MAX_SINK_M_S, resume_refusal
from pmpc_offboard.service.safety import SafetyFlag, SafetyLimits
from pmpc_offboard.service.tick_records import flag_names, tick_record
from pmpc_offboard.service.vehicle_status import VehicleStatus

HOVER = np.array([0.5, 0.0, 0.0, 0.0])


# -- overrun window ----------------------------------------------------------------------------

def test_overrun_window_trips_once_when_the_lost_share_exceeds_the_fraction() -> None:
    w = OverrunWindow(fraction=0.25, window=8)
    # seven kept boundaries, then a tick after two lost ones: a full window, 2 of 8 lost
    # (25 %), not more than the fraction
    assert not any(w.note_boundaries(lost) for lost in (0, 0, 0, 0, 0, 0, 0, 2))
    assert len(w._marks) == 8 and not w.tripped
    # one more lost boundary pushes the share to 3 of 8
    assert w.note_boundaries(1)
    assert w.tripped
    # it trips once
    assert not w.note_boundaries(5)


def test_overrun_window_needs_a_full_window_and_a_long_gap_fills_it() -> None:
    w = OverrunWindow(fraction=0.25, window=8)
    assert not w.note_boundaries(0)  # 1 of 8 entries: not judged yet
    # a gap of 100 lost boundaries leaves the window holding the newest 8: 7 lost, this tick's
    assert w.note_boundaries(100)
    assert len(w._marks) == 8 and sum(w._marks) == 7


def test_a_held_tick_counts_as_a_lost_boundary() -> None:
    w = OverrunWindow(fraction=0.5, window=4)
    assert not w.mark_held_tick()  # nothing noted yet: nothing to mark
    for _ in range(4):
        assert not w.note_boundaries(0)
    assert not w.mark_held_tick()  # 1 of 4
    w.note_boundaries(0)
    assert not w.mark_held_tick()  # 2 of 4: not more than half
    w.note_boundaries(0)
    assert w.mark_held_tick()  # 3 of 4


# -- input delay -------------------------------------------------------------------------------

def test_input_delay_is_latency_in_vehicle_time_plus_transport_and_its_average() -> None:
    d = InputDelay(transport_delay_s=0.002, time_scale=2.0)
    assert d.applied_s is None and d.expected_s == 0.0
    assert d.note(0.010) == pytest.approx(0.022)
    assert d.applied_s == pytest.approx(0.022) and d.expected_s == pytest.approx(0.022)
    assert d.note(-1.0) == pytest.approx(0.002)  # a negative latency counts as 0
    assert d.expected_s == pytest.approx(0.022 + DELAY_EWMA_ALPHA * (0.002 - 0.022))
    # an unknown latency keeps the previous delay and the average
    before = d.expected_s
    assert d.note(math.nan) == pytest.approx(0.002) and d.expected_s == before


def test_without_delay_compensation_every_delay_is_zero() -> None:
    d = InputDelay(transport_delay_s=None, time_scale=1.0)
    assert d.note(0.5) == 0.0 and d.applied_s is None and d.expected_s == 0.0


# -- plan fallback -----------------------------------------------------------------------------

def _step(plan: object) -> SimpleNamespace:
    return SimpleNamespace(mpc=SimpleNamespace(u_plan=plan))


def test_fallback_flies_the_plan_then_the_last_setpoint_then_hover() -> None:
    fb = PlanFallback()
    last = np.array([0.6, 0.1, 0.0, 0.0])
    assert np.array_equal(fb.next_input(None, lambda: HOVER), HOVER)  # nothing yet: hover
    plan = np.arange(12, dtype=float).reshape(3, 4)
    fb.remember(_step(plan))
    # the plan's row for this tick: row 1 on the first late tick, row 2 on the second
    assert np.array_equal(fb.next_input(last, lambda: HOVER), plan[1])
    assert np.array_equal(fb.next_input(last, lambda: HOVER), plan[2])
    # used up: the last setpoint (a copy)
    out = fb.next_input(last, lambda: HOVER)
    assert np.array_equal(out, last) and out is not last
    fb.remember(_step(plan))
    fb.clear()
    assert np.array_equal(fb.next_input(last, lambda: HOVER), last)


@pytest.mark.parametrize("bad", [None, np.full((3, 4), np.nan), np.zeros((3, 3)), "x"])
def test_fallback_ignores_a_plan_that_is_not_finite_n_by_4(bad: object) -> None:
    fb = PlanFallback()
    fb.remember(_step(bad))
    assert np.array_equal(fb.next_input(None, lambda: HOVER), HOVER)


# -- resume policy -----------------------------------------------------------------------------

def _status(mode: str = "AUTO_LOITER", armed: bool = True,
            landed: int = MavLandedState.IN_AIR) -> VehicleStatus:
    st = VehicleStatus()
    st.on_heartbeat(mode, armed)
    st.on_landed_state(landed)
    return st


def _state(pos: tuple[float, float, float] = (0.0, 0.0, -2.0), vz: float = 0.0) -> np.ndarray:
    x = np.zeros(12)
    x[0:3] = pos
    x[5] = vz
    return x


def _refusal(status: VehicleStatus, x: np.ndarray | None = None,
             floor: float | None = 0.3) -> str | None:
    return resume_refusal(status, lambda: _state() if x is None else x,
                          altitude_floor_m=floor, limits=SafetyLimits(), margin_m=0.5)


def test_a_vehicle_holding_in_the_air_inside_the_fence_is_resumed() -> None:
    assert _refusal(_status()) is None


@pytest.mark.parametrize(("status", "words"), [
    (_status(armed=False), "disarmed"),
    (_status(landed=MavLandedState.ON_GROUND), "armed on the ground"),
    (_status(landed=MavLandedState.TAKEOFF), "taking off"),
    (_status(landed=MavLandedState.LANDING), "landing"),
    (_status(landed=MavLandedState.UNDEFINED), "landed state 0 unknown"),
    (_status(mode="AUTO_RTL"), "not fought"),
    (_status(mode="POSCTL"), "pilot's mode"),
    (_status(mode="OFFBOARD"), "another controller"),
    (_status(mode="AUTO_MISSION"), "not a hold"),
])
def test_the_status_refusals_never_read_the_state(status: VehicleStatus, words: str) -> None:
    def no_state() -> np.ndarray:
        raise VehicleError("no state assembled from telemetry")

    why = resume_refusal(status, no_state, altitude_floor_m=0.3, limits=SafetyLimits(),
                         margin_m=0.5)
    assert why is not None and words in why


def test_the_state_refusals_sink_floor_and_fence() -> None:
    sinking = _refusal(_status(), _state(vz=RESUME_MAX_SINK_M_S + 0.05))
    assert sinking is not None and "descending" in sinking
    assert _refusal(_status(), _state(vz=RESUME_MAX_SINK_M_S)) is None
    low = _refusal(_status(), _state(pos=(0.0, 0.0, -0.2)))
    assert low is not None and "below the altitude floor" in low
    assert _refusal(_status(), _state(pos=(0.0, 0.0, -0.2)), floor=None) is None
    outside = _refusal(_status(), _state(pos=(9.8, 0.0, -2.0)))  # within 0.5 m of the fence
    assert outside is not None and "outside the geofence" in outside


def test_a_missing_state_after_the_status_passed_is_the_callers_error() -> None:
    def no_state() -> np.ndarray:
        raise VehicleError("no state assembled from telemetry")

    with pytest.raises(VehicleError, match="no state"):
        resume_refusal(_status(), no_state, altitude_floor_m=0.3, limits=SafetyLimits(),
                       margin_m=0.5)


# -- controller.csv row ------------------------------------------------------------------------

def test_a_tick_record_reads_the_step_result_and_defaults_what_it_lacks() -> None:
    x = np.arange(12, dtype=float)
    res = SimpleNamespace(status=SimpleNamespace(name="SOLVED"), model_source="learned",
                          model_version=3, onestep_pred_error_m="bad", pool_size=40)
    flags = int(SafetyFlag.GEOFENCE_XY | SafetyFlag.TILT)
    rec = tick_record(st=None, x=x, t=1.5, kind="track", u_raw=HOVER, u_sent=HOVER,
                      flags=flags, res=res, step_s=0.004, latency_s=0.006, miss=False,
                      input_delay_s=0.01, vehicle=("track", "OFFBOARD", True, True),
                      t_traj=0.5, ref=np.array([1.0, 2.0, -3.0]))
    assert (rec.status, rec.model_source, rec.model_version, rec.pool_size) == (
        "solved", "learned", 3, 40)
    assert math.isnan(rec.pred_err_m) and math.isnan(rec.pos_age_s)
    assert rec.offboard and rec.t_traj_s == 0.5 and rec.ref_pos_ned_m == (1.0, 2.0, -3.0)
    assert rec.step_ms == pytest.approx(4.0) and rec.latency_ms == pytest.approx(6.0)
    assert rec.state == tuple(float(v) for v in x)
    bare = tick_record(st=None, x=x, t=1.5, kind="hover", u_raw=HOVER, u_sent=HOVER, flags=0,
                       res=None, step_s=0.0, latency_s=math.nan, miss=False,
                       input_delay_s=math.nan, vehicle=("prestream", "AUTO_LOITER", True, True),
                       t_traj=None, ref=np.zeros(3))
    assert (bare.status, bare.model_source, bare.model_version, bare.pool_size) == ("", "", -1, -1)
    assert not bare.offboard and math.isnan(bare.t_traj_s)
    assert set(flag_names(flags).split(",")) == {"GEOFENCE_XY", "TILT"}
