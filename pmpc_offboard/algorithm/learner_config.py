"""The artificial system's configuration (``LearnerConfig``, its presets) and its reports.

``method`` (the training rule: the paper's gradient rule (10), closed-form least squares,
recursive least squares, an Adam-trained MLP), ``target`` (the paper's eq. 6 state, the state
change, or the residual of a nominal model) and ``features`` (the input map of Φ) are described
in ``artificial_system``'s module docstring.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from pmpc_offboard.algorithm.layout import Interface
from pmpc_offboard.algorithm.learner_conditioning import Conditioning
from pmpc_offboard.algorithm.optional_torch import MLP_NEEDS_TORCH, torch_available
from pmpc_offboard.errors import ConfigError

FloatArray = NDArray[np.float64]

METHODS = ("paper_gd", "lstsq", "rls", "mlp_adam")
TARGETS = ("state", "delta", "residual")
FEATURES = ("quadrotor", "raw")
PHIS = ("linear", "sigmoid")


class NominalModel(Protocol):
    """The part of the ``DiscreteModel`` protocol (docs/INTERFACES.md) the learner uses."""

    interface: Interface
    dt_s: float

    def predict(self, x: FloatArray, u: FloatArray) -> FloatArray:
        """Return next states (B, nx) one control period ahead."""
        ...

    def linearize(self, x: FloatArray, u: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Return (f (B, nx), A (B, nx, nx), B (B, nx, nu)) at (x, u)."""
        ...

    def trim_input(self, x: FloatArray) -> FloatArray:
        """Return the hover input (nu,) at state x."""
        ...




@dataclass(frozen=True)
class LearnerConfig:
    """Configuration of the artificial system (paper Sec. 3.2 and Sec. 4 where it gives values)."""

    #: training rule: 'paper_gd' (eq. 10) | 'lstsq' | 'rls' | 'mlp_adam'
    method: str = "lstsq"
    #: what the net predicts: 'state' (eq. 6) | 'delta' | 'residual' (needs a nominal model)
    target: str = "delta"
    #: input map of Φ: 'quadrotor' (translation-invariant, sin/cos angles) | 'raw' ([S, U])
    features: str = "quadrotor"
    #: with 'quadrotor' features, add u_thrust · R(Θ)e_3: eq. (1)'s thrust direction (3 features)
    thrust_features: bool = True
    #: h, number of sigmoid units of Ψ(Φ(·)) (eq. 6)
    hidden_units: int = 64
    #: append the normalised features and a constant 1 to Ψ (False = the paper's pure Ψ)
    linear_skip: bool = True
    #: Φ, the fixed random input layer: 'linear' (Φ(z) = W z + b, Ψ = σ(Φ): one sigmoid
    #: layer) or 'sigmoid' (Φ(z) = σ(W z + b), Ψ = σ(Φ): both activations sigmoid, Sec. 4)
    phi: str = "linear"
    #: l_m of eq. (10); paper Sec. 4: lr = 0.01
    learning_rate: float = 0.01
    #: ζ of the stop test (11), in normalised output units
    zeta: float = 1e-6
    #: iteration budget per fit (paper_gd: gradient steps; mlp_adam: minibatch steps)
    max_iterations: int = 500
    #: γ_m of Assumption 1 (eq. 12), used in the bound (18); must be in (0, 1)
    gamma_m: float = 0.1
    #: ridge λ of the least-squares solve (lstsq: λ·N·I added to ΨᵀΨ; rls: P₀ = I/λ_rls)
    ridge: float = 1e-6
    #: RLS forgetting factor in (0, 1]; 1 = no forgetting; effective memory 1/(1 − λ) samples
    forgetting_factor: float = 0.999
    #: RLS prior covariance P₀ = v·I (the prior information I/v is never forgotten)
    rls_initial_variance: float = 1e3
    #: scale of the random input layer Φ (pre-activation std ≈ scale for unit-variance features)
    input_scale: float = 1.0
    #: floor of the normalisation standard deviations (feature and output units)
    std_floor: float = 1e-3
    #: hidden widths of the MLP (mlp_adam)
    mlp_hidden: tuple[int, ...] = (64, 64)
    #: Adam step size (mlp_adam)
    adam_learning_rate: float = 1e-3
    #: minibatch size (mlp_adam)
    batch_size: int = 256
    #: fewer transitions than this: ``fit`` skips and reports why
    min_samples: int = 10
    #: seed of Φ's random weights and of the MLP's initialisation and minibatches
    seed: int = 0

    def __post_init__(self) -> None:
        def bad(name: str, why: str) -> ConfigError:
            return ConfigError(f"LearnerConfig.{name} {why}, got {getattr(self, name)!r}")

        if self.method not in METHODS:
            raise bad("method", f"must be one of {METHODS}")
        if self.method == "mlp_adam" and not torch_available():
            raise ConfigError(f"LearnerConfig.method: {MLP_NEEDS_TORCH}")
        if self.target not in TARGETS:
            raise bad("target", f"must be one of {TARGETS}")
        if self.features not in FEATURES:
            raise bad("features", f"must be one of {FEATURES}")
        if self.phi not in PHIS:
            raise bad("phi", f"must be one of {PHIS}")
        for name in ("hidden_units", "max_iterations", "batch_size", "min_samples"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
                raise bad(name, "must be a positive integer")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise bad("seed", "must be a non-negative integer")
        for name in (
            "learning_rate",
            "zeta",
            "rls_initial_variance",
            "input_scale",
            "std_floor",
            "adam_learning_rate",
        ):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise bad(name, "must be a finite number > 0")
        if not (math.isfinite(self.ridge) and self.ridge >= 0):
            raise bad("ridge", "must be a finite number >= 0")
        if not (0.0 < self.gamma_m < 1.0):
            raise bad("gamma_m", "must be in (0, 1)")
        if not (0.0 < self.forgetting_factor <= 1.0):
            raise bad("forgetting_factor", "must be in (0, 1]")
        if not self.mlp_hidden or any(
            isinstance(w, bool) or not isinstance(w, int) or w <= 0 for w in self.mlp_hidden
        ):
            raise bad("mlp_hidden", "must be a non-empty tuple of positive integers")

    @classmethod
    def product(cls, **overrides: object) -> LearnerConfig:
        """Return the configuration the product flies (lstsq, residual target, ridge 1e-2).

        Why this learner: docs/design.md ("The learner"); a residual needs the nominal model
        passed to ``ArtificialSystem``.
        """
        kw: dict[str, object] = {"target": "residual", "ridge": 1e-2}
        kw.update(overrides)
        return cls(**kw)  # type: ignore[arg-type]

    @classmethod
    def paper(cls, **overrides: object) -> LearnerConfig:
        """Return the paper's artificial system: Sec. 3.2 and Sec. 4 as written.

        Eq. (6) on T_k = [S_k, U_k] as they are (``features='raw'``) predicting S_{k+1} itself
        (``target='state'``), Φ and Ψ both sigmoid (``phi='sigmoid'``, pure Ψ without a linear
        skip), output weights trained by the gradient rule (10) with l_m = 0.01 until the stop
        test (11) holds or the budget is spent, the bound (18) checked. Inputs and targets are
        normalised by the pool's statistics of the first fit (a scaling the paper does not
        state; without it the sigmoids of raw positions and torques saturate).
        """
        kw: dict[str, object] = {
            "thrust_features": False,
            "features": "raw",
            "phi": "sigmoid",
            "method": "paper_gd",
            "target": "state",
            "linear_skip": False,
            "learning_rate": 0.01,
        }
        kw.update(overrides)
        return cls(**kw)  # type: ignore[arg-type]

    @classmethod
    def preset(cls, name: str, **overrides: object) -> LearnerConfig:
        """Return the learner called ``name`` (``LEARNER_PRESETS``) with fields overridden.

        'product': :meth:`product`; 'paper': :meth:`paper`; 'lstsq_delta': the closed-form
        solve on the state change, no nominal model; 'rls': the product's with recursive least
        squares; 'mlp': a 2x64 tanh MLP trained with Adam on the state change (needs torch,
        the optional ``[mlp]`` extra: ConfigError naming it otherwise).
        """
        kw: dict[str, object]
        if name == "product":
            return cls.product(**overrides)
        if name == "paper":
            return cls.paper(**overrides)
        if name == "lstsq_delta":
            kw = {}
        elif name == "rls":
            kw = {"target": "residual", "ridge": 1e-2, "method": "rls"}
        elif name == "mlp":
            kw = {"method": "mlp_adam", "target": "delta"}
        else:
            raise ConfigError(f"learner: unknown preset {name!r}; choose from "
                              f"{', '.join(LEARNER_PRESETS)}")
        kw.update(overrides)
        return cls(**kw)  # type: ignore[arg-type]

    @classmethod
    def from_table(
        cls, value: object, default: str = "product", where: str = "learner"
    ) -> LearnerConfig:
        """Return the learner a configuration value describes (TOML ``learner = ...``).

        A preset name (``"paper"``), a table of fields overriding a preset (its ``preset`` key,
        else ``default``), or a ``LearnerConfig`` as it is. ConfigError names a bad key.
        """
        if isinstance(value, LearnerConfig):
            return value
        if isinstance(value, str):
            return cls.preset(value)
        if not isinstance(value, dict):
            raise ConfigError(f"{where} must be a preset name or a table, got {value!r}")
        from pmpc_offboard.config import dataclass_from_dict

        table = dict(value)
        name = table.pop("preset", default)
        if not isinstance(name, str):
            raise ConfigError(f"{where}.preset must be a name, got {name!r}")
        base = vars(cls.preset(name))
        return dataclass_from_dict(cls, {**base, **table}, where)


#: Named learner configurations (``LearnerConfig.preset``): the product's, the paper's, and the
#: variants the learning benchmark compares.
LEARNER_PRESETS = ("product", "paper", "lstsq_delta", "rls", "mlp")


@dataclass(frozen=True)
class FitReport:
    """Outcome of one ``ArtificialSystem.fit`` (no wall-clock figures: the core has no clock)."""

    method: str
    #: transitions in the snapshot
    n_samples: int
    #: gradient / minibatch steps (paper_gd, mlp_adam), solves (lstsq: 1), rows absorbed (rls)
    iterations: int
    #: E_m of eq. (9) on the snapshot after the fit, normalised output units
    train_error: float
    #: left side of eq. (11): ‖ΔŴ‖_F² + mean ‖S̃‖² (normalised units)
    stop_test_value: float
    #: the method's termination criterion held (paper_gd/mlp_adam: (11) ≤ ζ; lstsq: exact solve;
    #: rls: every new row absorbed)
    converged: bool
    #: version of the model this fit published (unchanged if skipped)
    version: int
    #: l_m bound of eq. (18) from the measured α_M (paper_gd only)
    learning_rate_bound: float | None = None
    #: why nothing was fitted (None when a model was published)
    skipped: str | None = None
    #: how well eq. (10) can descend on this pool (paper_gd only; ``learner_conditioning``)
    conditioning: Conditioning | None = None


@dataclass(frozen=True)
class PredictionError:
    """Prediction error of a learned model per state component (angles wrapped)."""

    #: RMS error per state component, state units (layout.py), shape (nx,)
    rms: FloatArray
    #: largest absolute error per component, shape (nx,)
    max_abs: FloatArray
    #: number of predictions compared
    n: int
    #: steps predicted ahead (1 = one-step error)
    horizon: int
