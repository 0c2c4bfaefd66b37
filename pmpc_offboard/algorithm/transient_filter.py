"""Transient filter: keeps pushes and gusts out of the experience pool, admits lasting changes.

Alg. 3 stores every transition; a push then sits in the pool for 𝒩 ticks and the learner fits it
as if it were dynamics. A transition whose scaled one-step error (the in-flight watchdog's scale)
exceeds ``threshold``² times the running mean of recent inliers is held in quarantine. When the
errors are back to normal the quarantine was a transient and is dropped (counted). When it lasts,
the dynamics changed: the quarantine is admitted, as is everything until the errors are back to
normal, and (``forget_on_change``) the older transitions are forgotten.

"It lasts" is decided from what a push can and cannot look like. A dynamics change is
*stationary*: the velocity residual (measured minus predicted) of the quarantine's first
``window_s`` and of its last ``window_s`` agree (``stationary_cos``, magnitudes within a factor
2, each at least ``min_residual``). A push is not: while it acts the residual is its force;
once it stops, the errors of the vehicle's recovery (states the learner has not seen) follow,
in other directions (measured: such recoveries kept 0.25–0.5 N pushes of 0.5–2 s outliers for
up to 3 s, and a rule on duration alone took them for changes). Then:

- an external force adds a fixed NED acceleration, whatever the vehicle's attitude and thrust;
  a change of the thrust-to-mass ratio (a payload, a weaker rotor) adds one along the thrust
  axis, proportional to the thrust flown. A stationary quarantine whose residuals lie within
  ``axis_cos`` of the body z axis is a dynamics change once it lasted ``persist_s``, unless the
  thrust varied by at least ``min_thrust_variation`` over it and its component along the axis
  did not grow with the thrust (a force, a push along the axis; measured: a 0.25 N push down
  for 1 s was otherwise taken for a payload: the thrust rose 28 % while the residual fell
  16 %; the paper's payload: thrust +25 %, residual +27 %);
- any other stationary quarantine is a change once it lasted longer than the longest transient
  the product tolerates, ``max_transient_s`` (pushes of up to 2 s must not clear the pool);
- a quarantine that lasts ``max_quarantine_s`` is a change whatever it looks like (the
  learner must not be starved of the data of a vehicle that changed in a way not foreseen).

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

from pmpc_offboard.algorithm.layout import EULER, U_THRUST, VEL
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
    #: [s] a quarantine held this long is a dynamics change whatever it looks like
    max_quarantine_s: float = 5.0
    #: |cos| of the angle between the mean velocity residual and the body z axis above which
    #: the residual is along the thrust axis (0.9: within 26°)
    axis_cos: float = 0.9
    #: [m/s] smallest mean one-step velocity residual that has a direction (below it: noise)
    min_residual: float = 0.01
    #: [s] length of the quarantine's first and last windows compared for stationarity
    window_s: float = 0.3
    #: cos of the largest angle between the two windows' mean residuals of a stationary one
    stationary_cos: float = 0.8
    #: relative standard deviation of the thrust over a quarantine from which on the residual's
    #: dependence on the thrust is tested (below it: a change along the axis is not tested)
    min_thrust_variation: float = 0.05
    #: EWMA weight of the inlier error level
    alpha: float = 0.05
    #: on a detected dynamics change, forget the pool's older transitions (they describe the
    #: vehicle as it was) so the next fits learn the new dynamics alone
    forget_on_change: bool = True

    def __post_init__(self) -> None:
        for name in ("threshold", "persist_s", "max_transient_s", "max_quarantine_s",
                     "min_residual", "window_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ConfigError(f"transient_filter.{name} must be finite and > 0, got {v!r}")
        if not self.persist_s <= self.max_transient_s <= self.max_quarantine_s:
            raise ConfigError("transient_filter: persist_s <= max_transient_s <= "
                              "max_quarantine_s required")
        if 2.0 * self.window_s > self.persist_s:
            raise ConfigError("transient_filter.window_s must be at most half of persist_s")
        for name in ("axis_cos", "stationary_cos", "min_thrust_variation"):
            v = getattr(self, name)
            if not 0.0 < v <= 1.0:
                raise ConfigError(f"transient_filter.{name} must be in (0, 1], got {v!r}")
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
        #: per quarantined transition: velocity residual (3,) and body z axis (3,), NED, and
        #: the collective thrust flown (the input's first component, the interface's unit)
        self._residuals: list[FloatArray] = []
        self._axes: list[FloatArray] = []
        self._thrust: list[float] = []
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
        n = len(self._quarantine)
        span = n * self.dt_s
        if span >= cfg.max_quarantine_s - 1e-9:
            return True
        if span < cfg.persist_s - 1e-9:
            return False
        w = max(1, round(cfg.window_s / self.dt_s))
        res = np.asarray(self._residuals)
        first, last = res[:w].mean(axis=0), res[-w:].mean(axis=0)
        n1, n2 = float(np.linalg.norm(first)), float(np.linalg.norm(last))
        if min(n1, n2) < cfg.min_residual or not 0.5 <= n2 / n1 <= 2.0:
            return False
        if float(first @ last) < cfg.stationary_cos * n1 * n2:
            return False
        if span >= cfg.max_transient_s - 1e-9:
            return True
        axes = np.asarray(self._axes)
        along = all(abs(float(r @ a)) >= cfg.axis_cos * float(np.linalg.norm(r))
                    * max(float(np.linalg.norm(a)), 1e-12)
                    for r, a in ((first, axes[:w].mean(axis=0)),
                                 (last, axes[-w:].mean(axis=0))))
        return along and not self._force_along_axis(res, axes)

    def _force_along_axis(self, res: FloatArray, axes: FloatArray) -> bool:
        """Return True if the residual along the thrust axis is a force, not a thrust gain.

        r_k = (residual · axis) per transition, T_k the thrust flown. A change of the
        thrust-to-mass ratio makes r grow with T (r ∝ T, plus what the learner's own affine
        error adds), a force leaves it as it is: True when the thrust varied enough to tell and
        the slope β of the least-squares line r = α + β T is below a fifth of the proportional
        law's mean(r) / mean(T) (measured over the first 0.8 s: the paper's payload 0.37 of it,
        the thrust lagging the residual; a 0.25 N push down −0.38). The slope over the ±10 %
        the thrust varies is well determined; the intercept, an extrapolation to T = 0, is not
        (measured: a test on it took the paper's payload for a force).
        """
        thrust = np.asarray(self._thrust, dtype=float)
        mean_t = float(np.mean(thrust))
        if mean_t <= 0.0 or float(np.std(thrust)) < self.config.min_thrust_variation * mean_t:
            return False
        r = np.sum(res * axes, axis=1)
        dt = thrust - mean_t
        beta = float(dt @ (r - np.mean(r))) / float(dt @ dt)
        proportional = float(np.mean(r)) / mean_t
        return beta * proportional < 0.2 * proportional * proportional  # sign-safe β < 0.2 p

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
        self._residuals.append(np.asarray(velocity_residual, dtype=float))
        euler = transition[2][EULER]
        self._axes.append(rotation_from_euler(float(euler[0]), float(euler[1]),
                                              float(euler[2]))[:, 2])
        self._thrust.append(float(transition[1][U_THRUST]))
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
        self._residuals.clear()
        self._axes.clear()
        self._thrust.clear()


def velocity_residual(pred: FloatArray, x: FloatArray) -> FloatArray:
    """Return the measured minus predicted NED velocity (3,) [m/s] of a transition's end."""
    return np.asarray(x[VEL] - pred[VEL], dtype=float)
