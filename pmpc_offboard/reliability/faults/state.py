"""Poisoned measured states: outliers, a frozen estimator or NaN components fed to Alg. 3.

:class:`StatePoison` corrupts S_k before ``ParallelMPC.step`` sees it, so the transitions
(S_{k−1}, U_{k−1}, S_k) that reach the experience pool (eq. 7) are poisoned too. Seeded.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from enum import StrEnum

import numpy as np
from numpy.typing import NDArray

from pmpc_offboard.algorithm.layout import NX, POS
from pmpc_offboard.errors import ConfigError
from pmpc_offboard.reliability.faults.clock import FaultClock, FaultWindow, as_windows

FloatArray = NDArray[np.float64]


class StateFault(StrEnum):
    """How :class:`StatePoison` corrupts the measured state S_k."""

    #: a ``fraction`` of ticks get a position jump of ``outlier_m`` and a velocity jump of
    #: ``outlier_m`` per second in a random direction (a glitching position estimate)
    OUTLIER = "outlier"
    #: the state stays what it was at the window's first tick (a frozen estimator)
    FROZEN = "frozen"
    #: ``n_nan`` random components are NaN
    NAN = "nan"


class StatePoison:
    """Corrupts the 12-state (paper S_k: pos m NED, vel m/s, Euler rad, Euler rates rad/s)."""

    def __init__(
        self,
        clock: FaultClock,
        windows: FaultWindow | Sequence[FaultWindow],
        kind: StateFault | str,
        *,
        seed: int = 0,
        fraction: float = 0.2,
        outlier_m: float = 5.0,
        n_nan: int = 1,
    ) -> None:
        """Seeded: the same run poisons the same ticks."""
        if not (math.isfinite(fraction) and 0.0 < fraction <= 1.0):
            raise ConfigError(f"fraction must be in (0, 1], got {fraction!r}")
        if not (math.isfinite(outlier_m) and outlier_m > 0):
            raise ConfigError(f"outlier_m must be finite and > 0, got {outlier_m!r}")
        if not 1 <= n_nan <= NX:
            raise ConfigError(f"n_nan must be in [1, {NX}], got {n_nan!r}")
        self.clock = clock
        self.windows = as_windows(windows)
        self.kind = StateFault(kind)
        self.fraction = fraction
        self.outlier_m = outlier_m
        self.n_nan = n_nan
        self._rng = np.random.default_rng(seed)
        self._frozen: FloatArray | None = None
        self.faults_injected = 0

    def apply(self, state12: FloatArray) -> FloatArray:
        """Return the state as the (faulty) sensor reports it."""
        x = np.array(state12, dtype=float)
        if not self.clock.active(self.windows):
            self._frozen = None
            return x
        if self.kind is StateFault.FROZEN:
            if self._frozen is None:
                self._frozen = x.copy()
            self.faults_injected += 1
            return self._frozen.copy()
        if self.kind is StateFault.NAN:
            idx = self._rng.choice(NX, size=self.n_nan, replace=False)
            x[idx] = math.nan
            self.faults_injected += 1
            return x
        if self._rng.random() < self.fraction:
            d = self._rng.normal(size=3)
            d *= self.outlier_m / max(float(np.linalg.norm(d)), 1e-9)
            x[POS] += d
            x[3:6] += d
            self.faults_injected += 1
        return x
