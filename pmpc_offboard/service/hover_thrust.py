"""Online estimate of the hover thrust: what the safety filter's vertical limits are relative to.

The nominal model's trim is the hover thrust of the vehicle as described; after a payload
pick-up (the paper's +30 % mass) it is 25–35 % short, and a floor of "1.25 × hover" would then
not even hold the vehicle up. The vertical part of eq. (1),

    a_down = g − (g / T_h) · T · cos φ cos θ,

is linear in k = g / T_h given the flown thrust T (normalised) and tilt, and the measured
vertical acceleration a_down: ``g − a_down = k · T cos φ cos θ``. ``HoverThrustEstimator`` solves it
by exponentially weighted least squares over a memory of ``memory_s`` (the noise of a velocity
difference enters linearly, so it does not bias k; an estimator's 5 cm/s at 50 Hz averages to
a few per cent within the memory). Until enough thrust has been seen, and always within
[``min_factor``, ``max_factor``] × the prior, it returns a bounded value. Pure: no clock, the
caller passes the samples and their period.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from pmpc_offboard.algorithm.layout import EULER, VEL
from pmpc_offboard.constants import GRAVITY_M_S2
from pmpc_offboard.errors import ConfigError

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class HoverEstimateConfig:
    """Memory and bounds of the hover-thrust estimate."""

    #: [s] time constant of the exponential weighting (PX4's hover-thrust estimator: a few s)
    memory_s: float = 2.0
    #: the estimate stays within these factors of the prior (the nominal model's trim)
    min_factor: float = 0.7
    max_factor: float = 2.0
    #: [s] of flown samples before the estimate replaces the prior
    warmup_s: float = 0.5

    def __post_init__(self) -> None:
        for name in ("memory_s", "warmup_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ConfigError(f"hover estimate {name} must be > 0, got {v!r}")
        if not 0.0 < self.min_factor <= 1.0 <= self.max_factor < 10.0:
            raise ConfigError("hover estimate factors must satisfy 0 < min <= 1 <= max < 10")


class HoverThrustEstimator:
    """Exponentially weighted least squares of k = g / T_h (module docstring)."""

    def __init__(self, config: HoverEstimateConfig | None = None) -> None:
        self.config = config if config is not None else HoverEstimateConfig()
        self._sxx = 0.0
        self._sxy = 0.0
        self._seen_s = 0.0

    def update(
        self, thrust_norm: float, state_prev: FloatArray, state_now: FloatArray, dt_s: float
    ) -> None:
        """Add one period: ``thrust_norm`` flown from ``state_prev`` to ``state_now`` (12,).

        Non-finite values, a non-positive period or a thrust at or below zero are skipped.
        """
        if not (math.isfinite(dt_s) and dt_s > 0.0 and math.isfinite(thrust_norm)
                and thrust_norm > 0.0):
            return
        sp = np.asarray(state_prev, dtype=float)
        sn = np.asarray(state_now, dtype=float)
        if not (np.all(np.isfinite(sp)) and np.all(np.isfinite(sn))):
            return
        roll, pitch = float(sp[EULER][0]), float(sp[EULER][1])
        a_down = (float(sn[VEL][2]) - float(sp[VEL][2])) / dt_s
        xv = thrust_norm * math.cos(roll) * math.cos(pitch)
        yv = GRAVITY_M_S2 - a_down
        w = math.exp(-dt_s / self.config.memory_s)
        self._sxx = w * self._sxx + xv * xv
        self._sxy = w * self._sxy + xv * yv
        self._seen_s += dt_s

    def hover_thrust(self, prior_norm: float) -> float:
        """Return the hover thrust estimate (normalised), bounded around ``prior_norm``."""
        cfg = self.config
        if not math.isfinite(prior_norm) or prior_norm <= 0.0:
            return prior_norm
        if self._seen_s < cfg.warmup_s or self._sxx <= 0.0 or self._sxy <= 0.0:
            return prior_norm
        k = self._sxy / self._sxx
        estimate = GRAVITY_M_S2 / k
        return float(min(max(estimate, cfg.min_factor * prior_norm),
                         cfg.max_factor * prior_norm))

    def reset(self) -> None:
        """Forget every sample (a gap in the flown thrust: the next ones start afresh)."""
        self._sxx = self._sxy = 0.0
        self._seen_s = 0.0
