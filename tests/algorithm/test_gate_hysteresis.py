"""The gate's hysteresis: consecutive passing fits before a learned model flies."""

from __future__ import annotations

import pytest

from pmpc_offboard.algorithm.gate import hysteresis


def _run(passes: list[bool], passes_to_fly: int, *, warm_start: bool | None = None) -> list[bool]:
    """Return whether the learned model flies after each fit (a warm start's fit first)."""
    count, flies = 0, []
    if warm_start is not None:
        count, use = hysteresis(warm_start, count, passes_to_fly, once=True)
        flies.append(use)
    for passed in passes:
        count, use = hysteresis(passed, count, passes_to_fly)
        flies.append(use)
    return flies


@pytest.mark.parametrize("passes_to_fly", [1, 2, 3])
def test_online_fits_fly_after_passes_to_fly_passes_in_a_row(passes_to_fly) -> None:
    flies = _run([True] * 5, passes_to_fly)
    assert flies == [k + 1 >= passes_to_fly for k in range(5)]


def test_one_failure_starts_the_count_again() -> None:
    assert _run([True, True, True, False, True, True, True], 3) == [
        False, False, True, False, False, False, True]


def test_a_passing_warm_start_flies_and_the_passing_online_fits_after_it_keep_flying() -> None:
    # a warm start counting as one pass flew, then the next passing fit handed back to the
    # nominal model (two passes < three) until a third one passed
    assert _run([True, True, True], 3, warm_start=True) == [True] * 4
    count, use = hysteresis(True, 0, 3, once=True)
    assert (count, use) == (3, True)


def test_after_a_warm_start_a_failure_still_hands_back_to_the_nominal_model() -> None:
    assert _run([False, True, True, True], 3, warm_start=True) == [
        True, False, False, False, True]


def test_a_warm_start_that_fails_flies_nothing_and_counts_nothing() -> None:
    assert hysteresis(False, 0, 3, once=True) == (0, False)
    assert _run([True, True, True], 3, warm_start=False) == [False, False, False, True]
