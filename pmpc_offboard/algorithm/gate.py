"""The hand-over gate: is a fitted model fit to plan with (Alg. 3, where the paper is silent).

After every fit the learned model is judged on the newest held-out transitions of the pool
(never trained on in that fit) against the nominal model (:func:`gate_error`), and its input
Jacobian against the physics prior's (:func:`input_gain_deviation`, :func:`input_gain_ratios`):
the MPC acts through ∂F/∂U, which one-step errors on data of narrow excitation barely check.
``ParallelMPC`` flies the learned model only after ``GateConfig.passes_to_fly`` consecutive
fits passed every test (:func:`hysteresis`). Pure functions and frozen configuration; no state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final

import numpy as np
from numpy.typing import NDArray

from pmpc_offboard.algorithm.experience_pool import PoolSnapshot
from pmpc_offboard.algorithm.layout import ANGLE_INDICES, NU, Interface
from pmpc_offboard.algorithm.quadrotor import DiscreteModel
from pmpc_offboard.errors import ConfigError

FloatArray = NDArray[np.float64]

_ANGLES: Final = np.array(ANGLE_INDICES)
#: Floor of the per-component standard deviation of the one-step state change in the gate error:
#: position 0.1 mm, velocity 1 mm/s, angles 0.1 mrad, Euler rates 1 mrad/s (a component that
#: barely changes, e.g. a constant climb rate, must not turn a tiny error into a huge ratio).
_GATE_STD_FLOOR: Final = np.array([1e-4] * 3 + [1e-3] * 3 + [1e-4] * 3 + [1e-3] * 3)
#: Newest held-out points on which the input Jacobians are compared.
GAIN_POINTS: Final = 10


@dataclass(frozen=True)
class GateConfig:
    """Hand-over gate from the nominal to the learned model (docs/design.md)."""

    #: newest fraction of the pool held out of each fit and used to validate it
    holdout_fraction: float = 0.1
    #: the learned model is used when its held-out error < margin × the nominal model's
    margin: float = 0.9
    #: fewest held-out transitions for a gate decision (fewer: the decision stays as it was)
    min_holdout: int = 20
    #: hysteresis: a learned model flies only once this many consecutive fits passed every
    #: test (it included); one failure starts the count again. Measured on the 2 m/s circle
    #: with the paper's limits, where the learner is never good: single passes between failures
    #: flew the learned model on 4 % of the ticks and lowered the lowest height by 0.12-0.15 m
    passes_to_fly: int = 3
    #: largest relative deviation ‖B_learned − B_nominal‖_F / ‖B_nominal‖_F of the input
    #: Jacobian on the newest held-out points: a model whose input gains left the physics prior
    #: this far (e.g. extrapolating to inputs it never saw) is not handed to the MPC, however
    #: well it predicts one step ahead (measured: it makes the MPC command thrust 0.8 in hover)
    max_input_gain_deviation: float = 2.0
    #: per input (layout order), the (low, high) bounds of the learned gain along the nominal
    #: model's input direction, median over the newest held-out points (:func:`input_gain_ratios`).
    #: None: ``default_input_gain_bounds`` of the interface
    input_gain_bounds: tuple[tuple[float, float], ...] | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.holdout_fraction) and 0.0 < self.holdout_fraction < 1.0):
            raise ConfigError(f"gate.holdout_fraction must be in (0, 1), got "
                              f"{self.holdout_fraction!r}")
        if not (math.isfinite(self.margin) and self.margin > 0.0):
            raise ConfigError(f"gate.margin must be finite and > 0, got {self.margin!r}")
        if not (isinstance(self.min_holdout, int) and self.min_holdout >= 1):
            raise ConfigError(f"gate.min_holdout must be an integer >= 1, got {self.min_holdout!r}")
        if isinstance(self.passes_to_fly, bool) or not (
                isinstance(self.passes_to_fly, int) and self.passes_to_fly >= 1):
            raise ConfigError(f"gate.passes_to_fly must be an integer >= 1, got "
                              f"{self.passes_to_fly!r}")
        dev = self.max_input_gain_deviation
        if not (math.isfinite(dev) and dev > 0.0):
            raise ConfigError(f"gate.max_input_gain_deviation must be finite and > 0, got {dev!r}")
        bounds = self.input_gain_bounds
        if bounds is not None:
            try:
                pairs = tuple((float(lo), float(hi)) for lo, hi in bounds)
            except (TypeError, ValueError) as exc:
                raise ConfigError(f"gate.input_gain_bounds must be {NU} (low, high) pairs, got "
                                  f"{bounds!r}") from exc
            if len(pairs) != NU or any(not (0.0 <= lo < hi) or math.isnan(hi)
                                       for lo, hi in pairs):
                raise ConfigError(f"gate.input_gain_bounds must be {NU} pairs with "
                                  f"0 <= low < high, got {bounds!r}")
            object.__setattr__(self, "input_gain_bounds", pairs)


@dataclass(frozen=True)
class GateReport:
    """Outcome of one gate evaluation (after a fit)."""

    #: version of the learned model evaluated
    version: int
    #: gate error (module docstring) of the learned model on the held-out transitions
    learned_error: float
    #: gate error of the nominal model on the same transitions
    nominal_error: float
    #: number of held-out transitions
    n_holdout: int
    #: whether the learned model flies: every test below passed, ``passes_to_fly`` fits running
    use_learned: bool
    #: median relative deviation of the learned input Jacobian from the nominal one
    input_gain_deviation: float = math.nan
    #: per input, the learned gain along the nominal model's direction (``input_gain_ratios``)
    input_gains: tuple[float, ...] = ()
    #: consecutive fits that passed every test, this one included (``passes_to_fly``)
    consecutive_passes: int = 0


def gate_error(model: DiscreteModel, holdout: PoolSnapshot) -> float:
    """Return Σ_i MSE_i / var_i of the one-step predictions on held-out transitions (unitless)."""
    pred = np.asarray(model.predict(holdout.s, holdout.u), dtype=float)
    err = pred - holdout.s_next
    change = holdout.s_next - holdout.s
    for a in (err, change):
        a[:, _ANGLES] = (a[:, _ANGLES] + math.pi) % (2.0 * math.pi) - math.pi
    var = np.maximum(change.var(axis=0), _GATE_STD_FLOOR**2)
    value = float(np.sum(np.mean(err * err, axis=0) / var))
    return value if math.isfinite(value) else math.inf


def input_gain_deviation(
    model: DiscreteModel, nominal: DiscreteModel, s: FloatArray, u: FloatArray
) -> float:
    """Return the median of ‖B_model − B_nominal‖_F / ‖B_nominal‖_F over the points (s, u)."""
    _, _, b_m = model.linearize(s, u)
    _, _, b_n = nominal.linearize(s, u)
    num = np.linalg.norm(np.asarray(b_m) - np.asarray(b_n), axis=(1, 2))
    den = np.maximum(np.linalg.norm(np.asarray(b_n), axis=(1, 2)), 1e-12)
    value = float(np.median(num / den))
    return value if math.isfinite(value) else math.inf


def default_input_gain_bounds(interface: Interface) -> tuple[tuple[float, float], ...]:
    """Return the gate's default bounds on each input's learned/nominal gain ratio.

    A gain the learner underestimates makes the MPC command larger inputs than the vehicle
    needs (module docstring). Collective thrust and, with ``torque``, the torques: 0.5–2, a
    payload or a thrust loss of up to a factor 2 (the paper's change is 1/1.3 on the thrust
    gain); the upper bound matters for the torques (measured on the paper scenario: learned
    yaw-torque gains of 2.3–3.6 x the nominal's came with the runs that lost the attitude on
    the 2 m/s circle and figure-8, 1.2–2.0 with the helix). Attitude and body-rate set-points:
    0.75–1.5; PX4's inner loops make the vehicle's response to them independent of its mass
    and inertia, so a learned gain far from the nominal one is the learner's error (or the
    autopilot saturating), not the vehicle's.
    """
    wide = (0.5, 2.0)
    if Interface(interface) is Interface.TORQUE:
        return (wide,) * NU
    return (wide, *((0.75, 1.5),) * (NU - 1))


def input_gain_ratios(
    model: DiscreteModel, nominal: DiscreteModel, s: FloatArray, u: FloatArray
) -> FloatArray:
    """Return per input j the median over the points (s, u) of ⟨B_m e_j, B_n e_j⟩ / ‖B_n e_j‖².

    The learned input gain along the nominal model's direction (1: as the physics prior;
    0.5: half as strong; negative: reversed), shape (nu,); NaN where undefined.
    """
    _, _, b_m = model.linearize(s, u)
    _, _, b_n = nominal.linearize(s, u)
    bm, bn = np.asarray(b_m, dtype=float), np.asarray(b_n, dtype=float)
    den = np.sum(bn * bn, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = np.where(den > 1e-18, np.sum(bm * bn, axis=1) / den, np.nan)
    return np.asarray(np.median(ratio, axis=0))


def gains_within(gains: FloatArray, bounds: tuple[tuple[float, float], ...]) -> bool:
    """Return True if every finite gain lies within its bounds (a NaN input: no evidence)."""
    return all(not math.isfinite(g) or lo <= g <= hi
               for g, (lo, hi) in zip(gains.tolist(), bounds, strict=True))


def hysteresis(passed: bool, consecutive: int, passes_to_fly: int, *,
               once: bool = False) -> tuple[int, bool]:
    """Return (consecutive passes, fly the learned model) after a fit that ``passed`` or not.

    ``consecutive``: the passes in a row before this fit. A failure starts the count again and
    flies the nominal model; a pass flies the learned model once the count reaches
    ``passes_to_fly`` (``GateConfig``). ``once``: a warm start, one fit on a whole earlier
    flight judged on its own: passing, it flies at once and stands for ``passes_to_fly``
    passes, so the online fits that follow keep a learned model flying while they pass (as
    after ``passes_to_fly`` online passes) instead of handing back to the nominal model
    until they have counted up again.
    """
    if not passed:
        return 0, False
    count = consecutive + 1
    if once:
        count = max(count, passes_to_fly)
    return count, count >= passes_to_fly
