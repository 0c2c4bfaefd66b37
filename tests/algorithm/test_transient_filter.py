"""The transient filter's decision, on synthetic outlier runs (transient_filter.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pmpc_offboard.algorithm.layout import NX
from pmpc_offboard.algorithm.transient_filter import TransientFilter, TransientFilterConfig
from pmpc_offboard.errors import ConfigError

DT = 0.02
UP = np.array([0.0, 0.0, -1.0])  # the body z axis of a level vehicle points down: −R e3 is up


def _tr(thrust: float, roll: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    s = np.zeros(NX)
    s[6] = roll
    return s, np.array([thrust, 0.0, 0.0, 0.0]), s.copy()


def _run(filt: TransientFilter, residuals, thrusts, t0: float = 10.0, rolls=None) -> list:
    """Offer ``len(residuals)`` outliers after 50 inliers; return the decisions of the outliers."""
    for k in range(50):
        filt.offer(0.02 * k, _tr(0.33), 1.0, np.zeros(3))
    out = []
    for k, (r, th) in enumerate(zip(residuals, thrusts, strict=True)):
        roll = 0.0 if rolls is None else rolls[k]
        out.append(filt.offer(t0 + DT * k, _tr(th, roll), 1e4, np.asarray(r, dtype=float)))
    return out


def _ramp(a: float, b: float, n: int) -> np.ndarray:
    return np.linspace(a, b, n)


def test_a_payload_along_the_thrust_axis_is_admitted_after_persist_s() -> None:
    # GIVEN a residual along the (down-pointing) body z axis growing with the thrust the MPC adds
    filt = TransientFilter(TransientFilterConfig(), DT)
    n = 60
    thrust = _ramp(0.33, 0.45, n)
    res = [0.15 * t * np.array([0.0, 0.0, 1.0]) for t in thrust]
    out = _run(filt, res, thrust)
    # THEN the 40th outlier (0.8 s) admits the quarantine and the old pool is forgotten
    first = next(i for i, d in enumerate(out) if d.store)
    assert first == 39 and out[first].clear_pool and len(out[first].store) == 40
    assert filt.changes_admitted == 1 and filt.events[0][1] == "change"


def test_a_push_along_the_thrust_axis_does_not_follow_the_thrust_and_waits() -> None:
    # GIVEN a constant downward force for 1.5 s while the MPC raises the thrust against it
    filt = TransientFilter(TransientFilterConfig(), DT)
    n = 75
    thrust = _ramp(0.33, 0.47, n)
    out = _run(filt, [[0.0, 0.0, 0.07]] * n, thrust)
    # THEN it is still held (a force: shorter than max_transient_s), and dropped once it ends
    assert not any(d.store for d in out)
    end = filt.offer(12.0, _tr(0.33), 1.0, np.zeros(3))
    assert end.store and filt.transients_dropped == n and filt.changes_admitted == 0


def test_a_horizontal_push_with_its_recovery_is_not_stationary_and_is_dropped() -> None:
    # GIVEN 0.5 s of a northward residual then 2.5 s of recovery errors in other directions
    filt = TransientFilter(TransientFilterConfig(), DT)
    rng = np.random.default_rng(0)
    res = [[0.07, 0.0, 0.0]] * 25 + [list(0.05 * rng.normal(size=3)) for _ in range(125)]
    out = _run(filt, res, [0.33] * 150)
    # THEN nothing is admitted although the outliers outlast max_transient_s
    assert not any(d.store for d in out)
    filt.offer(20.0, _tr(0.33), 1.0, np.zeros(3))
    assert filt.transients_dropped == 150 and filt.changes_admitted == 0


def test_a_stationary_change_off_the_axis_is_admitted_after_max_transient_s() -> None:
    # GIVEN a constant sideways residual (e.g. a shifted centre of gravity), thrust constant
    filt = TransientFilter(TransientFilterConfig(), DT)
    out = _run(filt, [[0.0, 0.05, 0.0]] * 120, [0.33] * 120)
    first = next(i for i, d in enumerate(out) if d.store)
    # THEN only after the longest tolerated push, 2.2 s (110 transitions)
    assert first == 109 and filt.changes_admitted == 1


def test_any_quarantine_is_admitted_after_max_quarantine_s() -> None:
    filt = TransientFilter(TransientFilterConfig(max_quarantine_s=3.0), DT)
    rng = np.random.default_rng(1)
    out = _run(filt, [list(0.05 * rng.normal(size=3)) for _ in range(160)], [0.33] * 160)
    first = next(i for i, d in enumerate(out) if d.store)
    assert first == 149


def test_the_thrust_axis_is_the_vehicles_when_it_is_tilted() -> None:
    # GIVEN a payload on a vehicle rolled 20°: the residual along its tilted body z axis
    filt = TransientFilter(TransientFilterConfig(), DT)
    roll = math.radians(20.0)
    axis = np.array([0.0, -math.sin(roll), math.cos(roll)])
    thrust = _ramp(0.33, 0.45, 50)
    out = _run(filt, [0.15 * t * axis for t in thrust], thrust, rolls=[roll] * 50)
    assert any(d.store for d in out) and filt.changes_admitted == 1


@pytest.mark.parametrize(("kw", "match"), [
    ({"persist_s": 3.0}, "persist_s <= max_transient_s"),
    ({"window_s": 0.5}, "window_s"),
    ({"axis_cos": 0.0}, "axis_cos"),
    ({"min_thrust_variation": 2.0}, "min_thrust_variation"),
])
def test_the_filter_config_is_validated(kw: dict, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        TransientFilterConfig(**kw)
