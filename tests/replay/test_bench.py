"""Throughput: reading + resampling must run at least 20x faster than the flight took."""

from __future__ import annotations

from pathlib import Path

import pytest

from pmpc_offboard.bench.replay_speed import measure_read
from tests.replay.conftest import BROWNOUT_ULG, MOTOR_FAILURE_ULG


@pytest.mark.parametrize("path", [BROWNOUT_ULG, MOTOR_FAILURE_ULG], ids=["brownout", "motor"])
def test_reading_is_at_least_20x_faster_than_the_flight(path: Path) -> None:
    r = measure_read(path, rate_hz=50.0, repeats=2)
    assert r.flight_s > 30.0 and r.samples == pytest.approx(r.flight_s * 50.0, abs=2)
    assert r.speedup >= 20.0, r
