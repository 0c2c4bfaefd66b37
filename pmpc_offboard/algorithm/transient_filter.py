"""Transient filter: keeps pushes and gusts out of the experience pool, admits lasting changes.

Alg. 3 stores every transition; a push then sits in the pool for 𝒩 ticks and the learner fits it
as if it were dynamics. A transition whose scaled one-step error (the in-flight watchdog's scale)
exceeds ``threshold``² times the running mean of recent inliers is held in quarantine. When the
errors are back to normal the quarantine was a transient and is dropped (counted). When it lasts,
the dynamics changed: the quarantine is admitted, as is everything until the errors are back to
normal, and (``forget_on_change``) the older transitions are forgotten.

"It lasts" is decided from what a push can and cannot look like:

- an external force (a push, a gust) adds a fixed NED acceleration, whatever the vehicle's
  attitude and thrust; a change of the thrust-to-mass ratio (a payload, a weaker rotor) adds an
  acceleration along the thrust axis. A quarantine whose mean velocity residual lies within
  ``axis_cos`` of the body z axis (and is large enough to have a direction: ``min_residual``)
  is a dynamics change once it lasted ``persist_s``;
- anything else is a dynamics change only once it lasted longer than the longest transient the
  product tolerates, ``max_transient_s`` (pushes of up to 2 s must not clear the pool).

A push along the thrust axis (straight down or up on a hovering vehicle) cannot be told from a
payload by its direction: it is admitted after ``persist_s`` like one (measured and reported in
docs/results/learner_safety). Pure: no clock, ticks are counted by the caller (``dt_s``).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from pmpc_offboard.algorithm.layout import EULER, VEL
from pmpc_offboard.errors import ConfigError
from pmpc_offboard.frames import rotation_from_euler

FloatArray = NDArray[np.float64]
Transition = tuple[FloatArray, FloatArray, FloatArray]

_LOG = logging.getLogger(__name__)


@dataclass(frozen=True)
class TransientFilterConfig:
    """Keeps transient disturbances (a push, a gust) out of the experience pool (module doc)."""

    enabled: bool = True
    #: outlier threshold, in multiples of the running RMS of inlier errors
    threshold: float = 4.0
    #: [s] a quarantine along the thrust axis lasting this long is a dynamics change
    persist_s: float = 0.8
    #: [s] the longest push the product tolerates as a transient (the requirement: 0.1–0.5 N
    #: for 0.2–2 s); any quarantine lasting longer than this is a dynamics change
    max_transient_s: float = 2.2
    #: |cos| of the angle between the mean velocity residual and the body z axis above which
    #: the residual is along the thrust axis (0.9: within 26°)
    axis_cos: float = 0.9
    #: [m/s] smallest mean one-step velocity residual that has a direction (below it: noise)
    min_residual: float = 0.01
    #: EWMA weight of the inlier error level
    alpha: float = 0.05
    #: on a detected dynamics change, forget the pool's older transitions (they describe the
    #: vehicle as it was) so the next fits learn the new dynamics alone
    forget_on_change: bool = True

    def __post_init__(self) -> None:
        for name in ("threshold", "persist_s", "max_transient_s", "min_residual"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ConfigError(f"transient_filter.{name} must be finite and > 0, got {v!r}")
        if self.max_transient_s < self.persist_s:
            raise ConfigError("transient_filter.max_transient_s must be >= persist_s")
        if not 0.0 < self.axis_cos <= 1.0:
            raise ConfigError(f"transient_filter.axis_cos must be in (0, 1], got "
                              f"{self.axis_cos!r}")
        if not 0.0 < self.alpha <= 1.0:
            raise ConfigError(f"transient_filter.alpha must be in (0, 1], got {self.alpha!r}")


@dataclass
class FilterDecision:
    """What the pool must do with an offered transition."""

    #: transitions to add to the pool, oldest first (none: held in quarantine or dropped)
    store: list[Transition] = field(default_factory=list)
    #: forget the pool's contents before storing (a dynamics change was admitted)
    clear_pool: bool = False


class TransientFilter:
    """The quarantine state machine (module docstring); one per experience pool."""

    def __init__(self, config: TransientFilterConfig, dt_s: float) -> None:
        self.config = config
        self.dt_s = float(dt_s)
        self._level = math.nan
        self._quarantine: list[Transition] = []
        self._residual_sum = np.zeros(3)
        self._axis_sum = np.zeros(3)
        self._admitting = False
        #: transitions dropped as transients / dynamics changes admitted
        self.transients_dropped = 0
        self.changes_admitted = 0
        #: (vehicle time s, "transient" | "change", quarantined transitions) of each decision
        self.events: list[tuple[float, str, int]] = []

    @property
    def quarantined(self) -> bool:
        """Return True while outliers are held (a transient or a change not yet decided)."""
        return bool(self._quarantine)

    def is_change(self) -> bool:
        """Return True if the quarantine held now is a dynamics change (module docstring)."""
        cfg = self.config
        span = len(self._quarantine) * self.dt_s
        if span >= cfg.max_transient_s - 1e-9:
            return True
        if span < cfg.persist_s - 1e-9:
            return False
        n = len(self._quarantine)
        mean = self._residual_sum / n
        norm = float(np.linalg.norm(mean))
        axis = self._axis_sum / max(float(np.linalg.norm(self._axis_sum)), 1e-12)
        return norm >= cfg.min_residual and abs(float(mean @ axis)) >= cfg.axis_cos * norm

    def offer(
        self, t_s: float, transition: Transition, error2: float, velocity_residual: FloatArray
    ) -> FilterDecision:
        """Decide on a transition (S, U, S') whose scaled squared one-step error is ``error2``.

        ``velocity_residual`` (3,) [m/s]: measured minus predicted NED velocity of S'. A
        non-finite error is passed on (the pool rejects and counts it).
        """
        cfg = self.config
        if not math.isfinite(error2):
            return FilterDecision([transition])
        level = self._level
        outlier = math.isfinite(level) and error2 > cfg.threshold**2 * max(level, 1.0)
        if not outlier:
            if self._quarantine and not self._admitting:
                self.transients_dropped += len(self._quarantine)
                self.events.append((t_s, "transient", len(self._quarantine)))
                _LOG.info("transient of %d transitions kept out of the pool",
                          len(self._quarantine))
            self._reset_quarantine()
            self._admitting = False
            self._level = error2 if not math.isfinite(level) else (
                (1.0 - cfg.alpha) * level + cfg.alpha * error2)
            return FilterDecision([transition])
        if self._admitting:
            return FilterDecision([transition])
        self._quarantine.append(transition)
        self._residual_sum += np.asarray(velocity_residual, dtype=float)
        s_next = transition[2]
        euler = s_next[EULER]
        self._axis_sum += rotation_from_euler(float(euler[0]), float(euler[1]),
                                              float(euler[2]))[:, 2]
        if not self.is_change():
            return FilterDecision()
        n = len(self._quarantine)
        _LOG.info("dynamics change: %d persistent outliers admitted to the pool%s", n,
                  ", older transitions forgotten" if cfg.forget_on_change else "")
        self.changes_admitted += 1
        self.events.append((t_s, "change", n))
        out = FilterDecision(list(self._quarantine), clear_pool=cfg.forget_on_change)
        self._reset_quarantine()
        self._admitting = True
        return out

    def _reset_quarantine(self) -> None:
        self._quarantine.clear()
        self._residual_sum[:] = 0.0
        self._axis_sum[:] = 0.0


def velocity_residual(pred: FloatArray, x: FloatArray) -> FloatArray:
    """Return the measured minus predicted NED velocity (3,) [m/s] of a transition's end."""
    return np.asarray(x[VEL] - pred[VEL], dtype=float)
