"""The in-process demo flight and the benchmark behind tools/bench_sim.py."""

from __future__ import annotations

import pytest

from pmpc_offboard.errors import ConfigError
from sim_bridge.demo import main_demo, run_benchmark, run_demo


def test_demo_flies_takeoff_waypoints_land() -> None:
    report = run_demo(duration_s=12.0, seed=0)
    assert report.ok, [p for p in report.phases if not p.ok]
    names = [p.name for p in report.phases]
    assert names[:3] == ["take-off", "hover", "offboard"] and names[-1] == "land"
    assert len(report.waypoint_errors_m) == 4 and max(report.waypoint_errors_m) < 0.25
    assert report.landed and report.disarmed
    lo, hi = report.rotor_speed_range_rad_s
    assert lo >= 110.0 and hi <= 860.0
    assert abs(report.final_pos_ned_m[0]) < 0.3 and abs(report.final_pos_ned_m[1]) < 0.3
    assert len(report.trace_t_s) == len(report.trace_pos_ned_m) > 100


def test_demo_rejects_bad_arguments() -> None:
    with pytest.raises(ConfigError, match="duration_s"):
        run_demo(duration_s=-1.0)
    with pytest.raises(ConfigError, match="waypoints"):
        run_demo(waypoints_ned_m=[(0.0, 0.0, 1.0)])  # underground (NED z > 0)


def test_main_demo_prints_and_returns_zero(capsys: pytest.CaptureFixture[str]) -> None:
    assert main_demo(["--duration", "6", "--plain"]) == 0
    out = capsys.readouterr().out
    assert "result: OK" in out and "waypoint 4" in out


def test_benchmark_reports_speed() -> None:
    r = run_benchmark(duration_s=0.5)
    assert r.steps == 500 and r.wall_s > 0.0 and r.cpu_s > 0.0
    assert r.autopilot_us > 0.0 and r.plant_us > 0.0
    assert r.realtime_factor > 0.0


@pytest.mark.slow
def test_demo_survives_the_paper_scenario() -> None:
    # t = 10 s: mass +30 % and rotor 1 at 85 %, t = 20 s a 0.25 N push (paper Sec. 4)
    report = run_demo(duration_s=20.0, seed=0, scenario="paper")
    assert report.ok, [p for p in report.phases if not p.ok]
