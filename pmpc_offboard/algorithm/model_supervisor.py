"""Closed-loop supervisor of the learned model: does it fly better than the nominal one.

The gate (``parallel_mpc``) judges a fit before it flies; this judges it while it flies, on
what the user asked for: the tracking error. Where the gate's tests pass but the MPC planning
with the learned model tracks worse than it did with the nominal model, the learned model is
handed back and held off:

- while the nominal model flies, the tracking error ‖p − p^d‖ is averaged (exponentially, time
  constant ``window_s``): the level the learned model must keep;
- when the learned model takes over, that level is frozen as its baseline and its own average
  starts there; after ``trial_s`` of flight it is judged every tick: above
  ``(1 + tolerance) × baseline + abs_tolerance_m`` it is revoked;
- a revoked learned model is held off ``hold_off_s``, doubled with every further revocation up
  to ``max_hold_off_s`` (a model family that keeps flying worse ends up not flying at all);
- a state outside the learned model's trust region, or a revocation by the one-step
  watchdog, keeps the nominal model for at least ``domain_dwell_s`` (states at the edge of
  the region make the MPC alternate the two models from tick to tick, each with its own trim).

Everything here runs in the preparation phase (after the setpoint is sent); the feedback phase
only reads ``allows_learned``. No clock: times are the caller's vehicle times.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

from pmpc_offboard.errors import ConfigError

_LOG = logging.getLogger(__name__)


@dataclass(frozen=True)
class SupervisorConfig:
    """Thresholds of the closed-loop supervisor (module docstring)."""

    #: False: the learned model flies whenever the gate lets it (no closed-loop judgement)
    enabled: bool = True
    #: [s] time constant of the tracking-error averages
    window_s: float = 1.0
    #: [s] the learned model flies this long before its tracking is judged
    trial_s: float = 1.0
    #: relative tolerance over the nominal model's tracking error
    tolerance: float = 0.1
    #: [m] absolute tolerance (noise and the reference's own variation)
    abs_tolerance_m: float = 0.02
    #: [s] hold-off after the first revocation, doubled with each further one
    hold_off_s: float = 2.0
    #: [s] longest hold-off
    max_hold_off_s: float = 16.0
    #: [s] after leaving the trust region the nominal model flies at least this long
    domain_dwell_s: float = 0.0

    def __post_init__(self) -> None:
        if not isinstance(self.enabled, bool):
            raise ConfigError(f"supervisor.enabled must be true or false, got {self.enabled!r}")
        for name in ("window_s", "trial_s", "tolerance", "abs_tolerance_m", "hold_off_s",
                     "max_hold_off_s", "domain_dwell_s"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not (
                    math.isfinite(v) and v >= 0.0):
                raise ConfigError(f"supervisor.{name} must be finite and >= 0, got {v!r}")
        if self.window_s <= 0.0:
            raise ConfigError("supervisor.window_s must be > 0")
        if self.max_hold_off_s < self.hold_off_s:
            raise ConfigError("supervisor.max_hold_off_s must be >= hold_off_s")


class ModelSupervisor:
    """Tracks the closed-loop error of each model in use and holds the learned one off."""

    def __init__(self, config: SupervisorConfig | None = None) -> None:
        self.config = config if config is not None else SupervisorConfig()
        self._nominal_err = math.nan
        self._learned_err = math.nan
        self._baseline = math.nan
        self._trial_start = math.nan
        self._last_t = math.nan
        self._last_learned = False
        self._hold_until = -math.inf
        #: learned models handed back because they tracked worse than the nominal one
        self.revocations = 0
        #: ticks the learned model was held off (hold-off or trust-region dwell)
        self.held_ticks = 0
        #: the last judgement: (baseline m, learned average m) when it revoked, else None
        self.last_revocation: tuple[float, float, float] | None = None

    def allows_learned(self, t_s: float) -> bool:
        """Return True if the learned model may fly at vehicle time ``t_s`` [s]."""
        return not self.config.enabled or t_s >= self._hold_until

    def dwell(self, t_s: float) -> None:
        """Keep the nominal model ``domain_dwell_s`` from ``t_s`` [s] on.

        After the state left the learned model's trust region, or the one-step watchdog
        revoked it.
        """
        if self.config.enabled:
            self._hold_until = max(self._hold_until, t_s + self.config.domain_dwell_s)

    def hold(self, t_s: float, reason: str) -> None:
        """Hold the learned model off after a revocation (``reason`` logged); escalates."""
        if not self.config.enabled:
            return
        cfg = self.config
        span = min(cfg.hold_off_s * 2.0 ** self.revocations, cfg.max_hold_off_s)
        self._hold_until = max(self._hold_until, t_s + span)
        self.revocations += 1
        _LOG.info("learned model held off for %.1f s (%s)", span, reason)

    def observe(self, t_s: float, learned_in_use: bool, error_m: float) -> bool:
        """Record the tracking error [m] of the tick at ``t_s`` [s] flown by the model given.

        Returns True if the learned model in use must be handed back now (it is then held
        off: :meth:`hold`).
        """
        cfg = self.config
        if not cfg.enabled or not math.isfinite(error_m):
            return False
        dt = t_s - self._last_t if math.isfinite(self._last_t) else 0.0
        self._last_t = t_s
        a = 1.0 - math.exp(-max(dt, 0.0) / cfg.window_s)
        if not learned_in_use:
            if not self.allows_learned(t_s):
                self.held_ticks += 1
            self._nominal_err = error_m if math.isnan(self._nominal_err) else (
                self._nominal_err + a * (error_m - self._nominal_err))
            self._last_learned = False
            return False
        if not self._last_learned:  # a hand-over: the nominal level is the baseline
            self._baseline = self._nominal_err
            self._learned_err = self._nominal_err if math.isfinite(self._nominal_err) else (
                error_m)
            self._trial_start = t_s
        else:
            self._learned_err += a * (error_m - self._learned_err)
        self._last_learned = True
        if not math.isfinite(self._baseline) or t_s - self._trial_start < cfg.trial_s:
            return False
        limit = (1.0 + cfg.tolerance) * self._baseline + cfg.abs_tolerance_m
        if self._learned_err <= limit:
            return False
        self.last_revocation = (t_s, self._baseline, self._learned_err)
        self.hold(t_s, f"tracking error {self._learned_err:.3f} m against the nominal "
                       f"model's {self._baseline:.3f} m")
        self._last_learned = False
        return True
