"""Replay throughput: the benchmark behind tools/bench_replay.py times read + resample right.

Whether this machine reads 20x faster than the flight is the benchmark's verdict (its exit
status), not a unit test's: here a fake clock makes the timings exact.
"""

from __future__ import annotations

import itertools
from pathlib import Path

import pytest

from pmpc_offboard.bench.replay_speed import measure_read
from tests.replay.conftest import BROWNOUT_ULG, MOTOR_FAILURE_ULG


@pytest.mark.parametrize("path", [BROWNOUT_ULG, MOTOR_FAILURE_ULG], ids=["brownout", "motor"])
def test_read_timing_is_the_best_repeat_against_the_flight(path: Path) -> None:
    # GIVEN a clock whose readings make the three repeats last 3 s, 1 s and 2 s
    readings = itertools.accumulate([0.0, 3.0, 0.0, 1.0, 0.0, 2.0])
    r = measure_read(path, rate_hz=50.0, repeats=3, clock=lambda: next(readings))
    # THEN the best repeat is reported, against the flight the uniform time base covers
    assert r.wall_s == pytest.approx(1.0)
    assert r.flight_s > 30.0 and r.samples == pytest.approx(r.flight_s * 50.0, abs=2)
    assert r.speedup == pytest.approx(r.flight_s / 1.0)
    assert r.format == "ulog" and 0.0 < r.airborne_s <= r.flight_s
