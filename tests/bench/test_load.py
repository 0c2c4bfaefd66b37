"""The loop benchmark's load conditions start and stop what they say, and restore the pinning."""

from __future__ import annotations

import os

import pytest

from pmpc_offboard.bench.load import load_condition
from pmpc_offboard.errors import ConfigError

pytestmark = pytest.mark.skipif(not hasattr(os, "sched_getaffinity") or len(
    os.sched_getaffinity(0)) < 2, reason="needs CPU pinning and 2 CPUs")


def test_one_core_pins_this_process_and_restores_it():
    before = os.sched_getaffinity(0)
    with load_condition("one-core") as info:
        assert os.sched_getaffinity(0) == {min(before)} == set(info["cpus"])
    assert os.sched_getaffinity(0) == before


def test_busy_core_runs_a_pinned_busy_process_and_stops_it():
    with load_condition("busy-core") as info:
        pid = info["busy_pid"]
        assert os.sched_getaffinity(pid) == {info["busy_cpu"]}
        assert info["busy_cpu"] != min(os.sched_getaffinity(0))
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)  # reaped: gone


def test_unknown_condition_is_a_config_error():
    with pytest.raises(ConfigError, match="load condition"), load_condition("half-core"):
        pass
