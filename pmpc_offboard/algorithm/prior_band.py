"""Prior band: the learned model may move each input only so far from the nominal model's plan.

The gate and the closed-loop supervisor judge a learned model by its predictions and by the
tracking it achieves over a second or more. A model that predicts the flown transitions well
can still be wrong where the MPC exploits it: a spurious coupling in its input Jacobian (a yaw
torque that lifts the vehicle, a roll torque that pitches it) makes the QP find a plan of
saturated torques and thrust swings that it believes is optimal. On the torque interface
such a plan tilts the vehicle within a few ticks, faster than any tracking judgement, and
leaves it in a state from which the nominal MPC itself cannot recover (measured on the 2 m/s
circle with the airframe's limits: docs/design.md, "Learner safety").

The band bounds that authority. While a learned model flies, the nominal MPC (a second
``LinearTimeVaryingMPC`` planning with the physics prior from the same state and targets,
eq. 19–25) runs alongside as a shadow, and the input sent is

    U = U_nom + clip(U_learned − U_nom, −δ, δ),   δ_j = ``fraction_j`` × 2 σ_j

with σ the MPC's input scale (``MPCConfig.input_scale``: half the range of eq. 23's bounds
U_min, U_max by default; ``U`` stays inside them). A learned model that agrees with the prior within
δ flies unchanged; one that wants far more is clipped, and a model clipped on most ticks of a
window of learned ticks is handed back to the nominal model (``should_revoke``; the supervisor
then holds it off). The learned model's benefit comes from small, persistent corrections (the
thrust of a payload, a rotor's lost efficiency), which lie inside the band.

Pure: no clock, no I/O; ticks are counted by the caller.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from pmpc_offboard.algorithm.layout import NU
from pmpc_offboard.errors import ConfigError

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class PriorBandConfig:
    """Width of the band and when a model clipped too often is handed back (module docstring)."""

    #: False: the learned model's input is sent as planned (no shadow MPC)
    enabled: bool = True
    #: per input (layout order: thrust, then the three attitude / rate / torque inputs), the
    #: band's half-width as a fraction of the input's range 2 σ (σ: ``MPCConfig.input_scale``)
    fraction: tuple[float, ...] = (0.1, 0.1, 0.1, 0.1)
    #: ticks of the sliding window over which clipped ticks are counted
    window_ticks: int = 50
    #: a learned model clipped on more than this fraction of a full window is handed back
    revoke_fraction: float = 0.5

    def __post_init__(self) -> None:
        if not isinstance(self.enabled, bool):
            raise ConfigError(f"prior_band.enabled must be true or false, got {self.enabled!r}")
        frac = tuple(self.fraction)
        if len(frac) != NU or not all(
                not isinstance(f, bool) and isinstance(f, int | float) and math.isfinite(f)
                and 0.0 < f <= 1.0 for f in frac):
            raise ConfigError(f"prior_band.fraction must be {NU} numbers in (0, 1], got "
                              f"{self.fraction!r}")
        object.__setattr__(self, "fraction", tuple(float(f) for f in frac))
        w = self.window_ticks
        if isinstance(w, bool) or not isinstance(w, int) or w < 1:
            raise ConfigError(f"prior_band.window_ticks must be an integer >= 1, got {w!r}")
        r = self.revoke_fraction
        if isinstance(r, bool) or not isinstance(r, int | float) or not 0.0 < r <= 1.0:
            raise ConfigError(f"prior_band.revoke_fraction must be in (0, 1], got {r!r}")


class PriorBand:
    """Clips the learned model's input into the band about the nominal plan's, and counts."""

    def __init__(self, config: PriorBandConfig, u_min: tuple[float, ...],
                 u_max: tuple[float, ...], input_scale: tuple[float, ...]) -> None:
        self.config = config
        lo, hi = np.asarray(u_min, dtype=float), np.asarray(u_max, dtype=float)
        scale = np.asarray(input_scale, dtype=float)
        if (lo.shape != (NU,) or hi.shape != (NU,) or scale.shape != (NU,)
                or not np.all(np.isfinite(scale) & (scale > 0.0))):
            raise ConfigError("prior band: the input bounds and a finite, positive input "
                              "scale per input are needed")
        self._u_min, self._u_max = lo, hi
        self._half_width = np.asarray(config.fraction) * 2.0 * scale
        self._window: deque[bool] = deque(maxlen=config.window_ticks)
        #: ticks the learned input was clipped into the band
        self.clipped_ticks = 0
        #: learned models handed back for being clipped on most ticks of a window
        self.revocations = 0

    @property
    def half_width(self) -> FloatArray:
        """Return δ (4,), in the inputs' units."""
        return np.array(self._half_width, dtype=np.float64)

    def apply(self, u_learned: FloatArray, u_nominal: FloatArray) -> tuple[FloatArray, bool]:
        """Return (the input to send (4,), whether it was clipped) for one learned tick."""
        dev = np.asarray(u_learned, dtype=float) - np.asarray(u_nominal, dtype=float)
        clipped_dev = np.clip(dev, -self._half_width, self._half_width)
        clipped = bool(np.any(np.abs(dev - clipped_dev) > 1e-12))
        u = np.clip(np.asarray(u_nominal, dtype=float) + clipped_dev, self._u_min, self._u_max)
        self._window.append(clipped)
        self.clipped_ticks += int(clipped)
        return u, clipped

    def should_revoke(self) -> bool:
        """Return True (and restart the window) if most ticks of a full window were clipped."""
        w = self._window
        if len(w) < (w.maxlen or 0) or sum(w) <= self.config.revoke_fraction * len(w):
            return False
        w.clear()
        self.revocations += 1
        return True
