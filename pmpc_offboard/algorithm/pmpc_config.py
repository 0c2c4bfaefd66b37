"""Configuration of the parallel MPC (Alg. 3): the schedule, the pool, the layers and switches.

``PMPCConfig`` holds everything ``ParallelMPC`` is built from: the MPC (Alg. 2), the pool length
𝒩 (Alg. 3 step 1), the training schedule (step 13), the hand-over gate, the product's safety
layers and which of them are ablated.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Final

from pmpc_offboard.algorithm.gate import GateConfig
from pmpc_offboard.algorithm.model_supervisor import SupervisorConfig
from pmpc_offboard.algorithm.mpc_config import MPCConfig
from pmpc_offboard.algorithm.prior_band import PriorBandConfig
from pmpc_offboard.algorithm.transient_filter import TransientFilterConfig
from pmpc_offboard.errors import ConfigError

#: the product's layers beyond Alg. 3 that ``PMPCConfig.ablate`` can switch off, one guard each:
#: 'gate' (the held-out hand-over test: the learned model is used once a fit exists),
#: 'transient_filter' (every transition enters the pool), 'trust_region' (the learned model
#: is used whatever the state), 'watchdog' (no in-flight revocation), 'delay_compensation'
#: (inputs taken to act at the sample instants, whatever ``input_delay_s`` says)
#: 'prior_band' (the learned model's inputs are sent as planned, without the shadow nominal MPC
#: and the band about its plan: ``prior_band``)
ABLATIONS: Final = ("gate", "transient_filter", "trust_region", "watchdog",
                    "delay_compensation", "prior_band")



class TrainingMode(StrEnum):
    """Where the learner trains (module docstring)."""

    SYNC = "sync"
    WORKER = "worker"


class ModelSelection(StrEnum):
    """How the MPC's model is chosen."""

    #: held-out gate (default, docs/design.md)
    GATE = "gate"
    #: always the nominal model (the 'nominal MPC' and 'oracle MPC' baselines)
    NOMINAL = "nominal"
    #: the learned model as soon as one exists (the 'frozen-NN MPC' baseline, ablations)
    LEARNED = "learned"



@dataclass(frozen=True)
class PMPCConfig:
    """Configuration of the parallel MPC (paper Alg. 3)."""

    #: the predictive control (Alg. 2)
    mpc: MPCConfig = field(default_factory=MPCConfig)
    #: 𝒩, the experience-pool length (Alg. 3 step 1): 5 s at 50 Hz (measured against 10 s on the
    #: paper scenario: the shorter pool follows a dynamics change faster, CHANGELOG.md)
    pool_capacity: int = 250
    #: train every k control ticks (Alg. 3 step 13); 0 = never train (frozen model)
    train_every_ticks: int = 10
    #: work budget per fit, passed to ``ArtificialSystem.fit(budget=...)``
    train_budget: int = 200
    #: fewest pool transitions before the first fit
    min_train_samples: int = 100
    #: the nominal -> learned hand-over gate
    gate: GateConfig = field(default_factory=GateConfig)
    #: 'sync' (in-process, reproducible) or 'worker' (live, a training thread)
    mode: TrainingMode = TrainingMode.SYNC
    #: worker mode: 0 = adopt each fit as soon as it is published (wall time); k in
    #: [1, train_every_ticks] = adopt the fit handed over at tick n at tick n + k, waiting for
    #: the worker if needed (virtual time: lockstep; reproducible, module docstring)
    adopt_after_ticks: int = 0
    #: 'gate' | 'nominal' | 'learned'
    model_selection: ModelSelection = ModelSelection.GATE
    #: keeps transient disturbances out of the pool
    transient_filter: TransientFilterConfig = field(default_factory=TransientFilterConfig)
    #: ground guard of the pool (product safety, not in the paper's Alg. 3, which stores every
    #: transition): a transition touching the ground never enters the pool (counted as
    #: ``pool_rejected_ground_contact``): the caller's ``step(ground_contact=True)`` for either
    #: of its samples, or a start or end state lower than ``pool_ground_height_m`` above the
    #: NED origin (the take-off ground). False: every transition is stored (the paper's method)
    pool_ground_guard: bool = True
    #: closed-loop supervisor of the learned model (``model_supervisor``): hands it back when it
    #: tracks worse than the nominal model did, and holds it off
    supervisor: SupervisorConfig = field(default_factory=SupervisorConfig)
    #: band about the nominal plan's inputs within which a learned model's inputs are sent
    #: (``prior_band``: a shadow nominal MPC runs while the learned model flies)
    prior_band: PriorBandConfig = field(default_factory=PriorBandConfig)
    #: [m] transitions with a state below this height count as ground contact: within 5 σ of
    #: a 2 cm estimator noise of the ground a landing gear may touch it, and the rotors work in
    #: ground effect (the altitude floor the MPC keeps is 0.3 m)
    pool_ground_height_m: float = 0.1
    #: layers switched off, names from ``ABLATIONS`` (empty: the product as it flies); the
    #: closed-loop supervisor counts as 'watchdog', the input-gain test and the gate's
    #: hysteresis as 'gate'; the pool's ground guard and the MPC's altitude floor are product
    #: safety and have their own switches (``pool_ground_guard``, ``MPCConfig.altitude_floor_m``)
    ablate: frozenset[str] = frozenset()

    def __post_init__(self) -> None:
        names = self.ablate
        if isinstance(names, str) or not all(isinstance(n, str) for n in names):
            raise ConfigError(f"ablate must be a set of layer names from {ABLATIONS}, got "
                              f"{names!r}")
        unknown = sorted(set(names) - set(ABLATIONS))
        if unknown:
            raise ConfigError(f"ablate: unknown layer(s) {', '.join(unknown)}; known: "
                              f"{', '.join(ABLATIONS)}")
        object.__setattr__(self, "ablate", frozenset(names))
        if not isinstance(self.transient_filter, TransientFilterConfig):
            raise ConfigError("transient_filter must be a TransientFilterConfig, got "
                              f"{type(self.transient_filter).__name__}")
        if not isinstance(self.mpc, MPCConfig):
            raise ConfigError(f"mpc must be an MPCConfig, got {type(self.mpc).__name__}")
        if not isinstance(self.gate, GateConfig):
            raise ConfigError(f"gate must be a GateConfig, got {type(self.gate).__name__}")
        if not isinstance(self.prior_band, PriorBandConfig):
            raise ConfigError("prior_band must be a PriorBandConfig, got "
                              f"{type(self.prior_band).__name__}")
        if not isinstance(self.supervisor, SupervisorConfig):
            raise ConfigError("supervisor must be a SupervisorConfig, got "
                              f"{type(self.supervisor).__name__}")
        if not isinstance(self.pool_ground_guard, bool):
            raise ConfigError(f"pool_ground_guard must be true or false, got "
                              f"{self.pool_ground_guard!r}")
        h = self.pool_ground_height_m
        if isinstance(h, bool) or not isinstance(h, int | float) or not (
                math.isfinite(h) and 0.0 <= h <= 10.0):
            raise ConfigError(f"pool_ground_height_m must be in [0, 10] m, got {h!r}")
        for name, lo in (
            ("pool_capacity", 2),
            ("train_every_ticks", 0),
            ("train_budget", 1),
            ("min_train_samples", 1),
            ("adopt_after_ticks", 0),
        ):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < lo:
                raise ConfigError(f"{name} must be an integer >= {lo}, got {v!r}")
        if self.min_train_samples > self.pool_capacity:
            raise ConfigError(
                f"min_train_samples ({self.min_train_samples}) exceeds pool_capacity "
                f"({self.pool_capacity})"
            )
        if self.adopt_after_ticks > max(self.train_every_ticks, 1):
            raise ConfigError(
                f"adopt_after_ticks ({self.adopt_after_ticks}) exceeds train_every_ticks "
                f"({self.train_every_ticks}): a fit must be adopted before the next hand-over"
            )
        for name, enum in (("mode", TrainingMode), ("model_selection", ModelSelection)):
            try:
                object.__setattr__(self, name, enum(getattr(self, name)))
            except ValueError as exc:
                raise ConfigError(
                    f"{name} must be one of {[e.value for e in enum]}, got {getattr(self, name)!r}"
                ) from exc
