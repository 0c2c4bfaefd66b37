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


class _Clock:
    """A fake clock that advances ``step_s`` at every reading."""

    def __init__(self, step_s: float) -> None:
        self.step_s = step_s
        self.readings = 0

    def __call__(self) -> float:
        self.readings += 1
        return self.readings * self.step_s


def test_benchmark_reports_what_its_clocks_measured() -> None:
    # GIVEN fake clocks: the wall clock advances 0.25 s per reading, the CPU clock 1 µs
    wall, cpu = _Clock(0.25), _Clock(1e-6)
    r = run_benchmark(duration_s=0.5, wall_clock=wall, cpu_clock=cpu)
    # THEN the clean run is timed by one pair of readings around it: 0.5 s of flight, 500
    # steps at 1 kHz, in 0.25 s wall (2x real time) and 1 µs of CPU
    assert (r.sim_s, r.steps) == (0.5, 500)
    assert r.wall_s == pytest.approx(0.25) and r.cpu_s == pytest.approx(1e-6)
    assert r.realtime_factor == pytest.approx(2.0) and r.step_us == pytest.approx(500.0)
    assert r.realtime_factor_cpu == pytest.approx(5e5)
    # AND the instrumented run times every autopilot update and every plant step (one reading
    # pair of 1 µs each per physics step): 1 µs per step each, and nothing else is read
    assert r.autopilot_us == pytest.approx(1.0) and r.plant_us == pytest.approx(1.0)
    assert wall.readings == 2 and cpu.readings == 2 + 4 * 500


@pytest.mark.slow
def test_demo_survives_the_paper_scenario() -> None:
    # t = 10 s: mass +30 % and rotor 1 at 85 %, t = 20 s a 0.25 N push (paper Sec. 4)
    report = run_demo(duration_s=20.0, seed=0, scenario="paper")
    assert report.ok, [p for p in report.phases if not p.ok]
