"""Faulty dynamics models and learners: NaN, inf, exceptions or divergence while a window is active.

- :class:`FaultyModel` — a ``DiscreteModel`` (paper eq. 1 / eq. 6) that returns NaN or inf,
  raises, or diverges (a blown-up network: predictions and Jacobians growing with time);
- :class:`FaultyLearner` — an ``ArtificialSystem`` (paper Alg. 1) whose published model is a
  :class:`FaultyModel` while a window is active (a diverging network).

Pure: numpy only.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from enum import StrEnum
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pmpc_offboard.algorithm.quadrotor import DiscreteModel
from pmpc_offboard.errors import ConfigError
from pmpc_offboard.reliability.faults.clock import (
    FaultClock,
    FaultWindow,
    InjectedFault,
    as_windows,
)

FloatArray = NDArray[np.float64]


class ModelFault(StrEnum):
    """How a :class:`FaultyModel` misbehaves while active."""

    #: predictions and Jacobians are NaN
    NAN = "nan"
    #: predictions and Jacobians are +inf
    INF = "inf"
    #: every call raises :class:`InjectedFault`
    RAISE = "raise"
    #: finite but diverging: the predicted state change, A and B are scaled by
    #: 10 × (1 + ``growth_per_s`` × time since the fault started), like blown-up weights
    DIVERGE = "diverge"


class FaultyModel:
    """A ``DiscreteModel`` wrapper that misbehaves during its windows (else exact pass-through).

    ``predict``/``linearize``/``trim_input`` have the Protocol's shapes (B, 12), (B, 4), and the
    model's units (paper eq. 1 state S, inputs of the interface). ``faults_injected`` counts the
    calls that were corrupted.
    """

    def __init__(
        self,
        inner: DiscreteModel,
        clock: FaultClock,
        windows: FaultWindow | Sequence[FaultWindow],
        kind: ModelFault | str,
        *,
        growth_per_s: float = 50.0,
        corrupt_trim: bool = True,
    ) -> None:
        """Wrap ``inner``; ``corrupt_trim`` False keeps ``trim_input`` exact during faults."""
        if not (math.isfinite(growth_per_s) and growth_per_s > 0):
            raise ConfigError(f"growth_per_s must be finite and > 0, got {growth_per_s!r}")
        self.inner = inner
        self.clock = clock
        self.windows = as_windows(windows)
        self.kind = ModelFault(kind)
        self.growth_per_s = float(growth_per_s)
        self.corrupt_trim = corrupt_trim
        self.faults_injected = 0
        self.interface = inner.interface
        self.dt_s = inner.dt_s
        #: learned-model version of the wrapped model (0 for a nominal one)
        self.version = int(getattr(inner, "version", 0))

    def _on(self) -> bool:
        if self.clock.active(self.windows):
            self.faults_injected += 1
            return True
        return False

    def _gain(self) -> float:
        return 10.0 * (1.0 + self.growth_per_s * max(self.clock.since(self.windows), 0.0))

    def _bad(self, a: FloatArray) -> FloatArray:
        if self.kind is ModelFault.RAISE:
            raise InjectedFault(f"injected model fault at t={self.clock.t_s:.3f} s")
        return np.full_like(a, math.nan if self.kind is ModelFault.NAN else math.inf)

    def predict(self, x: FloatArray, u: FloatArray) -> FloatArray:
        """Return S_{k+1} (B, 12) for S_k (B, 12), U_k (B, 4) (eq. 1 / eq. 6), faulty if active."""
        xa = np.asarray(x, dtype=np.float64)
        out = np.asarray(self.inner.predict(x, u), dtype=np.float64)
        if not self._on():
            return out
        if self.kind is ModelFault.DIVERGE:
            return xa + self._gain() * (out - xa)
        return self._bad(out)

    def linearize(self, x: FloatArray, u: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Return (f, A, B) of the Protocol, faulty if active."""
        f, a, b = (np.asarray(v, dtype=np.float64) for v in self.inner.linearize(x, u))
        if not self._on():
            return f, a, b
        if self.kind is ModelFault.DIVERGE:
            g = self._gain()
            xa = np.asarray(x, dtype=np.float64).reshape(f.shape)
            return xa + g * (f - xa), g * a, g * b
        return self._bad(f), self._bad(a), self._bad(b)

    def trim_input(self, x: FloatArray) -> FloatArray:
        """Return the hover input (4,) at x; NaN / raise while active if ``corrupt_trim``."""
        u = np.asarray(self.inner.trim_input(x), dtype=np.float64)
        if not self.corrupt_trim or self.kind is ModelFault.DIVERGE or not self._on():
            return u
        return self._bad(u)



class FaultyLearner:
    """An ``ArtificialSystem`` whose published model misbehaves during the windows.

    ``fit`` and ``fitted`` pass through; ``model()`` returns the inner model wrapped in a
    :class:`FaultyModel` (``corrupt_trim`` False: a diverging network keeps a sane trim only if
    the inner one does). This is what ParallelMPC's gate must catch: it hands the MPC a learned
    model only while that model predicts held-out transitions better than the nominal one.
    """

    def __init__(
        self,
        inner: Any,
        clock: FaultClock,
        windows: FaultWindow | Sequence[FaultWindow],
        kind: ModelFault | str = ModelFault.DIVERGE,
        *,
        growth_per_s: float = 50.0,
    ) -> None:
        """Wrap ``inner`` (an ArtificialSystem or any ParallelMPC Learner)."""
        self.inner = inner
        self.clock = clock
        self.windows = as_windows(windows)
        self.kind = ModelFault(kind)
        self.growth_per_s = growth_per_s
        self._cache: tuple[Any, FaultyModel] | None = None
        self._injected_before = 0

    @property
    def fitted(self) -> bool:
        """Return True once the inner learner has published a model."""
        return bool(self.inner.fitted)

    def fit(self, snapshot: Any, budget: int | None = None) -> object:
        """Fit the inner learner (paper Alg. 1)."""
        return self.inner.fit(snapshot, budget)

    def model(self) -> FaultyModel:
        """Return the last published model, wrapped (the same wrapper per inner version)."""
        m = self.inner.model()
        if self._cache is None or self._cache[0] is not m:
            if self._cache is not None:
                self._injected_before += self._cache[1].faults_injected
            self._cache = (m, FaultyModel(m, self.clock, self.windows, self.kind,
                                          growth_per_s=self.growth_per_s, corrupt_trim=False))
        return self._cache[1]

    @property
    def faults_injected(self) -> int:
        """Return the number of corrupted model calls so far."""
        now = self._cache[1].faults_injected if self._cache is not None else 0
        return self._injected_before + now
