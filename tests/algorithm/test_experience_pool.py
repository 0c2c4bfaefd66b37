"""Experience pool (eq. 7; Alg. 3 steps 7–12): FIFO semantics, capacity, rejection, snapshots."""

from __future__ import annotations

from collections import deque

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pmpc_offboard.algorithm.experience_pool import ExperiencePool, PoolSnapshot
from pmpc_offboard.errors import ConfigError, InputError


def _transition(k: float, nx: int = 12, nu: int = 4) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return np.full(nx, float(k)), np.full(nu, -float(k)), np.full(nx, k + 0.5)


def test_fifo_keeps_latest_capacity_transitions_oldest_first() -> None:
    # GIVEN a pool of 𝒩 = 5
    pool = ExperiencePool(5)
    # WHEN 7 transitions are added
    for k in range(7):
        assert pool.add(*_transition(k))
    snap = pool.snapshot()
    # THEN the 5 latest are kept, oldest first (Alg. 3 steps 10-11 dropped the first two)
    assert len(pool) == len(snap) == 5
    assert pool.full
    np.testing.assert_array_equal(snap.s[:, 0], [2, 3, 4, 5, 6])
    np.testing.assert_array_equal(snap.u[:, 0], [-2, -3, -4, -5, -6])
    np.testing.assert_array_equal(snap.s_next[:, 0], [2.5, 3.5, 4.5, 5.5, 6.5])
    assert snap.first_seq == 2 and snap.end_seq == 7
    assert pool.accepted == 7


def test_partially_filled_pool_appends() -> None:
    # Alg. 3 steps 7-8: while l < 𝒩 each pair is appended
    pool = ExperiencePool(10)
    for k in range(3):
        pool.add(*_transition(k))
    snap = pool.snapshot()
    assert not pool.full
    np.testing.assert_array_equal(snap.s[:, 0], [0, 1, 2])
    assert snap.first_seq == 0


def test_empty_snapshot_has_the_right_shapes() -> None:
    snap = ExperiencePool(4, nx=3, nu=2).snapshot()
    assert snap.s.shape == (0, 3) and snap.u.shape == (0, 2) and snap.s_next.shape == (0, 3)


def test_snapshot_is_an_independent_contiguous_copy() -> None:
    pool = ExperiencePool(3)
    for k in range(5):
        pool.add(*_transition(k))
    snap = pool.snapshot()
    assert snap.s.flags["C_CONTIGUOUS"] and snap.u.flags["C_CONTIGUOUS"]
    # WHEN the pool moves on and the snapshot is modified
    pool.add(*_transition(99))
    snap.s[0, 0] = -1.0
    # THEN neither affects the other
    np.testing.assert_array_equal(snap.s[1:, 0], [3, 4])
    np.testing.assert_array_equal(pool.snapshot().s[:, 0], [3, 4, 99])


@pytest.mark.parametrize("which", [0, 1, 2])
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_transitions_are_rejected_and_counted(which: int, bad: float) -> None:
    pool = ExperiencePool(4)
    pool.add(*_transition(1))
    parts = list(_transition(2))
    parts[which] = parts[which].copy()
    parts[which][-1] = bad
    # WHEN a transition with a non-finite component arrives
    ok = pool.add(*parts)
    # THEN it is refused, counted and not stored
    assert ok is False
    assert pool.rejected["non_finite"] == 1
    assert len(pool) == 1 and pool.accepted == 1
    np.testing.assert_array_equal(pool.snapshot().s[:, 0], [1])


def test_rejected_view_is_read_only() -> None:
    pool = ExperiencePool(2)
    with pytest.raises(TypeError):
        pool.rejected["non_finite"] = 5  # type: ignore[index]


def test_wrong_shapes_raise_input_error() -> None:
    pool = ExperiencePool(4)
    s, u, s2 = _transition(1)
    with pytest.raises(InputError, match="u_prev"):
        pool.add(s, np.zeros(3), s2)
    with pytest.raises(InputError, match="s_prev"):
        pool.add(np.zeros((1, 12)), u, s2)
    assert len(pool) == 0


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"capacity": 0}, "capacity"),
        ({"capacity": -3}, "capacity"),
        ({"capacity": 2.5}, "capacity"),
        ({"capacity": True}, "capacity"),
        ({"capacity": 5, "nx": 0}, "nx"),
        ({"capacity": 5, "nu": -1}, "nu"),
    ],
)
def test_bad_configuration_is_rejected_naming_the_field(kwargs: dict, field: str) -> None:
    with pytest.raises(ConfigError, match=field):
        ExperiencePool(**kwargs)


def test_clear_resets_contents_and_counters() -> None:
    pool = ExperiencePool(3)
    pool.add(*_transition(1))
    pool.add(np.full(12, np.nan), np.zeros(4), np.zeros(12))
    pool.clear()
    assert len(pool) == 0 and pool.accepted == 0 and pool.rejected["non_finite"] == 0


def test_snapshot_from_sequence_pairs_consecutive_states() -> None:
    states = np.arange(4 * 2, dtype=float).reshape(4, 2)
    inputs = np.array([[10.0], [11.0], [12.0]])
    snap = PoolSnapshot.from_sequence(states, inputs)
    np.testing.assert_array_equal(snap.s, states[:-1])
    np.testing.assert_array_equal(snap.s_next, states[1:])
    np.testing.assert_array_equal(snap.u, inputs)
    with pytest.raises(InputError):
        PoolSnapshot.from_sequence(states, inputs[:2])


def test_snapshot_rejects_inconsistent_arrays() -> None:
    with pytest.raises(InputError, match="shapes"):
        PoolSnapshot(np.zeros((3, 2)), np.zeros((2, 1)), np.zeros((3, 2)))


@settings(max_examples=60, deadline=None)
@given(
    capacity=st.integers(1, 8),
    values=st.lists(st.one_of(st.floats(-1e6, 1e6), st.just(float("nan"))), max_size=30),
)
def test_pool_matches_a_bounded_deque_model(capacity: int, values: list[float]) -> None:
    # GIVEN any sequence of (possibly non-finite) transitions, the pool behaves like a
    # deque(maxlen=𝒩) of the finite ones
    pool = ExperiencePool(capacity, nx=1, nu=1)
    model: deque[float] = deque(maxlen=capacity)
    rejected = 0
    for v in values:
        ok = pool.add([v], [v], [v])
        assert ok == np.isfinite(v)
        if ok:
            model.append(v)
        else:
            rejected += 1
    snap = pool.snapshot()
    np.testing.assert_array_equal(snap.s[:, 0], list(model))
    assert pool.rejected["non_finite"] == rejected
    assert snap.end_seq == pool.accepted == len(values) - rejected
