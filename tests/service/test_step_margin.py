"""The start-up compute margin: verdict, warning and summary table on injected step times."""

from __future__ import annotations

import logging
import math

import numpy as np
import pytest

from pmpc_offboard.algorithm.references import reference_from_name
from pmpc_offboard.service.controller_setup import build_reference
from pmpc_offboard.service.flight_config import FlightConfig
from pmpc_offboard.service.step_margin import (
    DISCARDED_STEPS,
    WARMUP_STEPS,
    StepTimes,
    check_step_margin,
    judge_margin,
    probe_step_times,
    time_steps,
)

WARN = "pmpc_offboard.service.step_margin"


def times_ms(high_ms: float, first_ms: float = 80.0) -> list[float]:
    """Warm-up step times [s]: slow first calls, then 20 steps whose p90 is about high_ms."""
    return [first_ms * 1e-3] * DISCARDED_STEPS + list(np.linspace(4.0, high_ms, 20) * 1e-3)


def timed(high_ms: float, cpu_ms: float | None = None) -> StepTimes:
    wall = times_ms(high_ms)
    return StepTimes(wall, [] if cpu_ms is None else [cpu_ms * 1e-3] * len(wall))


def test_the_verdict_is_the_period_over_the_high_percentile_without_the_first_steps():
    m = judge_margin(times_ms(10.0), rate_hz=50.0)
    assert m.steps == 20  # the 80 ms first calls are not counted
    assert m.step_high_ms == pytest.approx(np.percentile(np.linspace(4, 10, 20), 90))
    assert m.period_ms == pytest.approx(20.0)
    assert m.margin == pytest.approx(20.0 / m.step_high_ms)
    assert m.ok == (m.margin >= 2.0) and m.ok  # p90 ≈ 9.4 ms of 20 ms: 2.1x
    assert m.max_rate_hz == pytest.approx(1e3 / (2 * m.step_high_ms))


@pytest.mark.parametrize("rate_hz, ok", [(25.0, True), (50.0, False), (100.0, False)])
def test_less_than_twice_the_step_in_a_period_fails(rate_hz, ok):
    # p90 about 12 ms: 2x needs a period of 24 ms, i.e. at most about 41 Hz
    assert judge_margin(times_ms(12.5), rate_hz).ok is ok


def test_a_short_probe_counts_every_step_and_an_empty_one_is_refused():
    assert judge_margin([0.004, 0.006], 50.0).steps == 2
    with pytest.raises(ValueError):
        judge_margin([], 50.0)
    with pytest.raises(ValueError):
        judge_margin([0.004], 0.0)


def test_a_short_margin_is_logged_as_a_warning_naming_the_time_the_rate_and_what_to_do(caplog):
    caplog.set_level(logging.INFO, logger=WARN)
    table = check_step_margin(lambda: timed(14.0, cpu_ms=5.0), rate_hz=50.0)
    warnings = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1
    msg = warnings[0].getMessage()
    assert f"{table['step_high_ms']:.1f} ms" in msg and "50 Hz" in msg
    assert "--rate" in msg and "bench --check-rate" in msg
    assert "CPU time p50 5.0 ms" in msg  # a step that waited for a CPU says so
    # and summary.json records the figures and the verdict
    assert table["checked"] is True and table["ok"] is False
    assert table["rate_hz"] == 50.0 and table["required_margin"] == 2.0
    assert table["margin"] == pytest.approx(20.0 / table["step_high_ms"])
    assert table["step_cpu_p50_ms"] == pytest.approx(5.0)


def test_enough_margin_is_one_info_line_and_no_warning(caplog):
    caplog.set_level(logging.INFO, logger=WARN)
    table = check_step_margin(lambda: timed(6.0), rate_hz=50.0)
    assert table["ok"] is True
    assert not [r for r in caplog.records if r.levelno >= logging.WARNING]
    assert any("compute margin" in r.getMessage() for r in caplog.records)


def test_a_probe_that_fails_is_recorded_and_never_stops_the_flight(caplog):
    def broken() -> StepTimes:
        raise RuntimeError("solver missing")

    table = check_step_margin(broken, rate_hz=50.0)
    assert table == {"checked": False, "reason": "probe failed: RuntimeError: solver missing"}
    assert "not measured" in caplog.text


def test_the_steps_are_timed_with_the_injected_clock_on_the_reference_states():
    ref = reference_from_name("hover")
    ticks = iter(np.arange(0.0, 100.0, 0.5))  # each clock read 0.5 s later: 0.5 s per step
    cpu = iter(np.arange(0.0, 100.0, 0.25))

    class Recorder:
        def __init__(self) -> None:
            self.calls: list[tuple[np.ndarray, float]] = []

        def step(self, x: np.ndarray, t_s: float) -> None:
            self.calls.append((x, t_s))

    ctl = Recorder()
    out = time_steps(ctl, ref, 0.02, n_steps=4, clock=lambda: float(next(ticks)),
                     cpu_clock=lambda: float(next(cpu)))
    assert out.wall_s == [0.5] * 4 and out.cpu_s == [0.25] * 4
    assert [t for _, t in ctl.calls] == pytest.approx([0.0, 0.02, 0.04, 0.06])
    assert np.allclose(ctl.calls[2][0], ref.target_states(np.array([0.04]))[0])


def test_the_probe_steps_a_throwaway_controller_of_the_flight_without_training():
    # structure only: the real controller is built and stepped (its times are this machine's)
    cfg = FlightConfig(sim_time_mode="realtime")
    out = probe_step_times(cfg, build_reference(cfg), is_simulator=False, n_steps=3)
    assert len(out.wall_s) == len(out.cpu_s) == 3
    assert all(math.isfinite(t) and t > 0 for t in out.wall_s)
    assert WARMUP_STEPS > DISCARDED_STEPS  # the default probe counts some steps
