"""Summary statistics of a campaign: mean ± sd, t-interval, seeded bootstrap, Wilson interval.

Every function is deterministic for the same input order (the bootstrap uses a fixed seed), so a
report rebuilt from the same cells is the same to the bit.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any, Final

import numpy as np

#: Resamples and seed of every bootstrap interval in a report.
BOOTSTRAP_RESAMPLES: Final = 10_000
BOOTSTRAP_SEED: Final = 0
CONFIDENCE: Final = 0.95


def t_interval(values: Sequence[float], confidence: float = CONFIDENCE
               ) -> tuple[float, float] | None:
    """Return the Student-t confidence interval of the mean (None for fewer than 2 values)."""
    from scipy import stats

    n = len(values)
    if n < 2:
        return None
    a = np.asarray(values, dtype=float)
    t = float(stats.t.ppf(0.5 + confidence / 2.0, n - 1))
    half = t * float(np.std(a, ddof=1)) / math.sqrt(n)
    m = float(np.mean(a))
    return (m - half, m + half)


def bootstrap_interval(
    values: Sequence[float],
    statistic: Callable[[np.ndarray], np.ndarray] = lambda x: np.median(x, axis=1),
    confidence: float = CONFIDENCE,
    resamples: int = BOOTSTRAP_RESAMPLES,
    seed: int = BOOTSTRAP_SEED,
) -> tuple[float, float] | None:
    """Return the percentile-bootstrap interval of ``statistic`` (default: the median).

    ``statistic`` maps a (resamples, n) array to one value per row. Seeded: deterministic.
    None for fewer than 2 values.
    """
    n = len(values)
    if n < 2:
        return None
    a = np.asarray(values, dtype=float)
    rng = np.random.default_rng(seed)
    samples = a[rng.integers(0, n, size=(resamples, n))]
    s = statistic(samples)
    lo, hi = np.quantile(s, [(1.0 - confidence) / 2.0, (1.0 + confidence) / 2.0])
    return (float(lo), float(hi))


def wilson_interval(k: int, n: int, confidence: float = CONFIDENCE) -> tuple[float, float] | None:
    """Return the Wilson score interval of a proportion k / n (None when n = 0)."""
    from scipy import stats

    if n == 0:
        return None
    z = float(stats.norm.ppf(0.5 + confidence / 2.0))
    p = k / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


def describe(values: Sequence[float]) -> dict[str, Any]:
    """Return n, mean, sd, median, min, worst (max) and the 95 % t-interval of the mean."""
    n = len(values)
    if n == 0:
        return {"n": 0, "mean": None, "sd": None, "median": None, "min": None, "worst": None,
                "ci95_mean": None}
    a = np.asarray(values, dtype=float)
    ci = t_interval(values)
    return {
        "n": n,
        "mean": float(np.mean(a)),
        "sd": float(np.std(a, ddof=1)) if n > 1 else None,
        "median": float(np.median(a)),
        "min": float(np.min(a)),
        "worst": float(np.max(a)),
        "ci95_mean": None if ci is None else [ci[0], ci[1]],
    }
