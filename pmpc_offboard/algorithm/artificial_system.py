"""Artificial system: a neural network that learns the vehicle's one-step dynamics online.

Paper Sec. 3.2: the discrete dynamics S_{k+1} = F(S_k, U_k) (eq. 3) are represented by a network
S_{k+1} = 𝒲*ᵀ Ψ(Φ(T_k)) + ε (eq. 4) with T_k = [S_k, U_k]; the artificial system (5) is its
estimate Ŝ_{k+1} = Ŵᵀ Ψ(Φ(T_k)) (eq. 6). Alg. 1 trains only the output weights Ŵ by the gradient
rule (10) on the error (8)–(9) until the stop test (11) holds; Theorem 1 proves convergence when the
learning rate obeys the bound (18).

This module offers the paper's form and better variants, selected by ``LearnerConfig``:

``method``
    ``paper_gd``  eq. (10) gradient descent on Ŵ, lr 0.01, stop test (11), bound (18) checked;
    ``lstsq``     eq. (10) minimises a linear least-squares problem in Ŵ, so solve it in closed
                  form (ridge-regularised normal equations) over the whole pool;
    ``rls``       recursive least squares with forgetting (information form), O(p²) per new
                  transition;
    ``mlp_adam``  a full 2x64 tanh MLP trained with Adam in torch (all layers trained; torch is
                  the optional ``[mlp]`` extra).
``target``
    ``state``     predict S_{k+1} itself (the paper's eq. 6);
    ``delta``     predict the normalised change S_{k+1} − S_k (angles wrapped);
    ``residual``  predict S_{k+1} − F_nom(S_k, U_k) on top of a nominal ``DiscreteModel``.

Feature map Φ's input (``features='quadrotor'``, the 12-state of ``layout.py``): absolute position
is left out because the dynamics are translation invariant, which is what lets a model learnt on one
part of a helix predict the next part; angles enter as (sin, cos); with the ``attitude`` interface
the yaw set-point enters as (sin, cos) of its error to the yaw (what the attitude loop acts on).
So z = [v_ned (3), sin/cos(φ, θ, ψ) (6), Euler rates (3), u (4, or 5 for attitude)], plus,
with ``thrust_features`` (default), u_thrust · R(Θ)e_3 (3): eq. (1)'s thrust direction times
the thrust command, the product a network of this size otherwise fits poorly (measured: 60x
lower one-step velocity error with it). The paper's ``state`` target needs position in the
input (the next position depends on it), so with ``target='state'`` the position is prepended.
``features='raw'`` uses z = [S, U] unchanged (any state/input size; the paper's T_k literally).

Inputs and outputs are normalised by the pool's mean and standard deviation. Φ is a fixed, seeded
random layer W_in ~ N(0, 1/n_z), b ~ N(0, 1) (so the sigmoids Ψ of unit-variance features are not
saturated), Ψ = sigmoid; ``linear_skip`` appends the normalised features and a constant to Ψ (the
paper's Ψ is pure sigmoid: set ``linear_skip=False`` for the paper's form).

The learned model (``LearnedModel``) is an immutable numpy snapshot implementing the
``DiscreteModel`` protocol (docs/INTERFACES.md) with analytic Jacobians batched over the horizon.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pmpc_offboard.algorithm.experience_pool import PoolSnapshot
from pmpc_offboard.algorithm.layout import (
    ANGLE_INDICES,
    EULER,
    EULER_RATES,
    NU,
    NX,
    U_THRUST,
    VEL,
    YAW,
    Interface,
)
from pmpc_offboard.algorithm.learner_conditioning import Conditioning, conditioning
from pmpc_offboard.algorithm.optional_torch import MLP_NEEDS_TORCH, require_torch, torch_available
from pmpc_offboard.errors import ConfigError, InputError, PmpcError

if TYPE_CHECKING:  # torch (the optional [mlp] extra) is imported only when an MLP is trained
    import torch

FloatArray = NDArray[np.float64]

_log = logging.getLogger(__name__)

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


# --------------------------------------------------------------------------------------------
# Configuration and reports
# --------------------------------------------------------------------------------------------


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


# --------------------------------------------------------------------------------------------
# The paper's equations as functions
# --------------------------------------------------------------------------------------------


def sigmoid(x: ArrayLike) -> FloatArray:
    """Return the logistic sigmoid 1 / (1 + e^{-x}) (the paper's Ψ and Φ, Sec. 4)."""
    a = np.asarray(x, dtype=float)
    # clipped so exp never overflows; σ(±60) is 0 / 1 to double precision anyway
    return np.asarray(1.0 / (1.0 + np.exp(-np.clip(a, -60.0, 60.0))))


def learning_rate_bound(alpha_m: float, gamma_m: float) -> float:
    """Return the learning-rate bound of eq. (18): min{1/(2α_M²), (1−γ_m)/(2γ_m α_M²)}.

    α_M bounds ‖Ψ(Φ(T))‖ (Assumption 2); γ_m ∈ (0, 1) is the constant of Assumption 1 (eq. 12).
    Theorem 1 needs l_m strictly below this value.
    """
    if not (math.isfinite(alpha_m) and alpha_m > 0):
        raise InputError(f"alpha_m must be finite and > 0, got {alpha_m!r}")
    if not (0.0 < gamma_m < 1.0):
        raise InputError(f"gamma_m must be in (0, 1), got {gamma_m!r}")
    a2 = alpha_m * alpha_m
    return min(1.0 / (2.0 * a2), (1.0 - gamma_m) / (2.0 * gamma_m * a2))


def sigmoid_feature_bound(hidden_units: int) -> float:
    """Return α_M = sqrt(h + 1), a bound of ‖Ψ‖ for h sigmoids plus a bias unit (Assumption 2)."""
    return math.sqrt(hidden_units + 1.0)


def paper_update(
    w: FloatArray, psi: FloatArray, y: FloatArray, learning_rate: float
) -> tuple[FloatArray, FloatArray]:
    """Return (Ŵ_k, S̃) after one step of eq. (10): Ŵ_k = Ŵ_{k-1} − l_m/𝒩 Σ Ψ_i S̃_iᵀ.

    ``w`` (p, ny) are the output weights, ``psi`` (N, p) the features Ψ(Φ(T_i)), ``y`` (N, ny) the
    targets; S̃ = Ŝ − S (eq. 8) is the error *before* the step, shape (N, ny).
    """
    err = psi @ w - y
    return w - (learning_rate / psi.shape[0]) * (psi.T @ err), err


def stop_test_value(w_prev: FloatArray, w_new: FloatArray, err: FloatArray) -> float:
    """Return the left side of eq. (11): ‖ΔŴ‖_F² + mean_i ‖S̃_i‖².

    The paper writes ‖ΔŴᵀΔŴ + S̃ᵀS̃‖, a matrix plus a scalar; we take the trace of the first term
    (= ‖ΔŴ‖_F²) and the mean squared error over the pool for the second.
    """
    dw = w_new - w_prev
    return float(np.sum(dw * dw) + np.mean(np.sum(err * err, axis=1)))


def lyapunov_function(err: FloatArray, w_tilde: FloatArray, learning_rate: float) -> float:
    """Return 𝓛_m of eq. (13): S̃ᵀS̃ + tr(W̃ᵀW̃)/l_m (S̃ᵀS̃ averaged over the rows of ``err``)."""
    e = np.atleast_2d(err)
    return float(np.mean(np.sum(e * e, axis=1)) + np.sum(w_tilde * w_tilde) / learning_rate)


# --------------------------------------------------------------------------------------------
# Feature map Φ's input z(x, u) with its Jacobian
# --------------------------------------------------------------------------------------------


class FeatureMap:
    """z = g(x, u) fed to the network (module docstring), with dz/d[x, u] analytic.

    Order of z: the copied components (position if asked, velocity, Euler rates, inputs), then
    sin and cos of the Euler angles, then sin and cos of (yaw_sp − yaw) for the attitude
    interface, then u_thrust · R(Θ)e_3 when ``thrust_features``.
    """

    def __init__(
        self,
        kind: str,
        nx: int,
        nu: int,
        interface: Interface,
        with_position: bool,
        thrust_features: bool = False,
    ) -> None:
        if kind == "quadrotor" and (nx != NX or nu != NU):
            raise ConfigError(
                f"LearnerConfig.features='quadrotor' needs nx={NX}, nu={NU}; got nx={nx}, nu={nu}"
            )
        self.kind = kind
        self.nx, self.nu = nx, nu
        nxu = nx + nu
        self._angles = kind == "quadrotor"
        self._yaw_err = kind == "quadrotor" and interface == Interface.ATTITUDE
        self._thrust = kind == "quadrotor" and thrust_features
        if kind == "raw":
            ident = list(range(nxu))
        else:
            ident = [*(range(3) if with_position else ()), *range(VEL.start, VEL.stop)]
            ident += list(range(EULER_RATES.start, EULER_RATES.stop))
            ident += [nx + j for j in range(nu - 1 if self._yaw_err else nu)]
        self._ident = np.array(ident, dtype=int)
        n_id = len(ident)
        self.n = n_id + (6 if self._angles else 0) + (2 if self._yaw_err else 0)
        self.n += 3 if self._thrust else 0
        g0 = np.zeros((self.n, nxu))
        g0[np.arange(n_id), self._ident] = 1.0
        self._g0_flat = g0.ravel()
        # flat indices into g (n, nxu) of the entries that depend on (x, u), in the order
        # ``_varying_values`` produces them
        idx: list[int] = []
        r = n_id
        if self._angles:
            idx += [(r + k) * nxu + EULER.start + k for k in range(3)]  # d sin / d angle
            idx += [(r + 3 + k) * nxu + EULER.start + k for k in range(3)]  # d cos / d angle
            r += 6
        if self._yaw_err:
            up, ym = nx + 3, YAW
            idx += [r * nxu + up, r * nxu + ym, (r + 1) * nxu + up, (r + 1) * nxu + ym]
            r += 2
        if self._thrust:
            idx += [(r + k) * nxu + nx + U_THRUST for k in range(3)]
            idx += [(r + k) * nxu + EULER.start + j for k in range(3) for j in range(3)]
        self._var_idx = np.array(idx, dtype=int)

    def __call__(self, xu: FloatArray) -> FloatArray:
        """Return z (B, n) for stacked [x, u] rows ``xu`` (B, nx + nu)."""
        return self._eval(xu, jacobian=False)[0]

    def jacobian(self, xu: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Return (z (B, n), dz/d[x, u] (B, n, nx + nu))."""
        z, vals = self._eval(xu, jacobian=True)
        g = np.tile(self._g0_flat, (xu.shape[0], 1))
        if self._var_idx.size:
            g[:, self._var_idx] = vals
        return z, g.reshape(xu.shape[0], self.n, self.nx + self.nu)

    def _eval(self, xu: FloatArray, jacobian: bool) -> tuple[FloatArray, FloatArray]:
        parts = [xu[:, self._ident]]
        dvals: list[FloatArray] = []
        if self._angles:
            ang = xu[:, EULER]
            s, c = np.sin(ang), np.cos(ang)
            parts += [s, c]
            dvals += [c, -s]
        if self._yaw_err:
            e = xu[:, self.nx + 3 : self.nx + 4] - xu[:, YAW : YAW + 1]
            se, ce = np.sin(e), np.cos(e)
            parts += [se, ce]
            dvals += [ce, -ce, -se, se]
        if self._thrust:
            ut = xu[:, self.nx + U_THRUST, None]
            b3, db3 = _body_z_axis(xu[:, EULER], with_jacobian=jacobian)
            parts.append(ut * b3)
            if jacobian:
                dvals += [b3, ut * db3.reshape(-1, 9)]
        z = np.concatenate(parts, axis=1)
        if not jacobian or not dvals:
            return z, np.empty((xu.shape[0], 0))
        return z, np.concatenate(dvals, axis=1)


def _body_z_axis(euler: FloatArray, with_jacobian: bool) -> tuple[FloatArray, FloatArray]:
    """Return R(Θ)e_3 (B, 3), the FRD body z axis in NED (eq. 1's thrust direction).

    With ``with_jacobian`` also its Jacobian w.r.t. (φ, θ, ψ), shape (B, 3, 3) (else empty).
    """
    cs, sn = np.cos(euler), np.sin(euler)
    cf, ct, cp = cs[:, 0], cs[:, 1], cs[:, 2]
    sf, st, sp = sn[:, 0], sn[:, 1], sn[:, 2]
    cf_st = cf * st
    b3 = np.stack([cf_st * cp + sf * sp, cf_st * sp - sf * cp, cf * ct], axis=1)
    if not with_jacobian:
        return b3, np.empty(0)
    sf_st = sf * st
    jac = np.empty((euler.shape[0], 3, 3))
    jac[:, 0, 0] = -sf_st * cp + cf * sp
    jac[:, 1, 0] = -sf_st * sp - cf * cp
    jac[:, 2, 0] = -sf * ct
    jac[:, 0, 1] = cf * ct * cp
    jac[:, 1, 1] = cf * ct * sp
    jac[:, 2, 1] = -cf_st
    jac[:, 0, 2] = -b3[:, 1]
    jac[:, 1, 2] = b3[:, 0]
    jac[:, 2, 2] = 0.0
    return b3, jac


# --------------------------------------------------------------------------------------------
# Networks in normalised coordinates (numpy, immutable once published)
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _RandomFeatureNet:
    """ŷ = Ŵᵀ Ψ(Φ(z)) (eq. 6): Φ(z) = W_in z + b fixed (σ of it with ``phi_sigmoid``), Ψ = σ.

    Optional linear skip: the normalised features and a constant appended to Ψ.
    """

    w_in: FloatArray  # (h, nz)
    b_in: FloatArray  # (h,)
    w_out: FloatArray  # (p, ny), p = h [+ nz + 1]
    linear_skip: bool
    phi_sigmoid: bool = False

    def _hidden(self, zn: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Return (Ψ(Φ(z)) (N, h), dΨ/d(W_in z) (N, h)): the sigmoid units and their slope."""
        a = sigmoid(zn @ self.w_in.T + self.b_in)
        if not self.phi_sigmoid:
            return a, a * (1.0 - a)
        s2 = sigmoid(a)
        return s2, s2 * (1.0 - s2) * a * (1.0 - a)

    def psi(self, zn: FloatArray) -> FloatArray:
        """Return Ψ(Φ(z)) (N, p)."""
        a = self._hidden(zn)[0]
        if not self.linear_skip:
            return a
        return np.concatenate([a, zn, np.ones((zn.shape[0], 1))], axis=1)

    def forward(self, zn: FloatArray) -> FloatArray:
        return self.psi(zn) @ self.w_out

    def jacobian(self, zn: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Return (ŷ (B, ny), dŷ/dz (B, ny, nz)).

        dŷ/dz = Ŵ_aᵀ diag(σ'(Φ)) W_in (+ Ŵ_skipᵀ), computed as one matrix product of σ' with the
        constant kernel K[h, (y, z)] = Ŵ_a[h, y] W_in[h, z].
        """
        h, nz = self.w_in.shape
        ny = self.w_out.shape[1]
        kernel = self.__dict__.get("_kernel")
        if kernel is None:
            kernel = (self.w_out[:h, :, None] * self.w_in[:, None, :]).reshape(h, ny * nz)
            object.__setattr__(self, "_kernel", kernel)
        a, slope = self._hidden(zn)
        y = a @ self.w_out[:h]
        jac = (slope @ kernel).reshape(zn.shape[0], ny, nz)
        if self.linear_skip:
            y = y + zn @ self.w_out[h : h + nz] + self.w_out[h + nz]
            jac = jac + self.w_out[h : h + nz].T
        return y, jac


@dataclass(frozen=True)
class _MlpNet:
    """Tanh MLP ŷ = W_L tanh(… tanh(W_1 z + b_1) …) + b_L (float64 numpy copy of the torch net)."""

    weights: tuple[FloatArray, ...]
    biases: tuple[FloatArray, ...]

    def forward(self, zn: FloatArray) -> FloatArray:
        h = zn
        for w, b in zip(self.weights[:-1], self.biases[:-1], strict=True):
            h = np.tanh(h @ w.T + b)
        return np.asarray(h @ self.weights[-1].T + self.biases[-1])

    def jacobian(self, zn: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Return (ŷ (B, ny), dŷ/dz (B, ny, nz)), reverse mode: one 2-D product per layer."""
        acts = []
        h = zn
        for w, b in zip(self.weights[:-1], self.biases[:-1], strict=True):
            h = np.tanh(h @ w.T + b)
            acts.append(h)
        w_last = self.weights[-1]
        y = h @ w_last.T + self.biases[-1]
        bsz, ny = zn.shape[0], w_last.shape[0]
        jac = np.broadcast_to(w_last, (bsz, *w_last.shape))
        for w, a in zip(reversed(self.weights[:-1]), reversed(acts), strict=True):
            jac = ((jac * (1.0 - a * a)[:, None, :]).reshape(bsz * ny, -1) @ w).reshape(bsz, ny, -1)
        return np.asarray(y), np.asarray(jac)


@dataclass(frozen=True)
class _Normaliser:
    """Affine maps z_n = (z − μ_z)/σ_z and y = μ_y + σ_y ⊙ y_n, from pool statistics."""

    z_mean: FloatArray
    z_std: FloatArray
    y_mean: FloatArray
    y_std: FloatArray

    @classmethod
    def from_data(cls, z: FloatArray, y: FloatArray, floor: float) -> _Normaliser:
        return cls(
            z.mean(axis=0),
            np.maximum(z.std(axis=0), floor),
            y.mean(axis=0),
            np.maximum(y.std(axis=0), floor),
        )


def _freeze(a: FloatArray) -> FloatArray:
    b = np.array(a, dtype=float, copy=True)
    b.setflags(write=False)
    return b


def _as_batch(name: str, a: ArrayLike, width: int) -> tuple[FloatArray, bool]:
    arr = np.asarray(a, dtype=float)
    single = arr.ndim == 1
    if single:
        arr = arr[None]
    if arr.ndim != 2 or arr.shape[1] != width:
        raise InputError(f"{name} must have shape (B, {width}) or ({width},), got {arr.shape}")
    if not np.isfinite(arr).all():
        raise InputError(f"{name} contains non-finite values")
    return arr, single


# --------------------------------------------------------------------------------------------
# The learned model (immutable, implements DiscreteModel)
# --------------------------------------------------------------------------------------------


class LearnedModel:
    """Immutable snapshot of the artificial system (eq. 5–6): a ``DiscreteModel``.

    ``predict`` and ``linearize`` take batches (B, nx), (B, nu) (or single vectors) and give the
    state one control period ``dt_s`` ahead and its Jacobians A = ∂f/∂x, B = ∂f/∂u, analytic and
    batched over the horizon. With the 'delta' target the Euler angles of a prediction are S_k +
    ΔS and are not wrapped (keeps f smooth for the MPC).
    """

    def __init__(
        self,
        *,
        interface: Interface,
        dt_s: float,
        version: int,
        config: LearnerConfig,
        feature_map: FeatureMap,
        normaliser: _Normaliser,
        net: _RandomFeatureNet | _MlpNet,
        nominal: NominalModel | None,
        u_mean: FloatArray,
        wrap_indices: tuple[int, ...],
    ) -> None:
        self.interface = interface
        self.dt_s = float(dt_s)
        self.version = int(version)
        self.config = config
        self.nx = feature_map.nx
        self.nu = feature_map.nu
        self._fm = feature_map
        n = normaliser
        self._norm = _Normaliser(
            _freeze(n.z_mean), _freeze(n.z_std), _freeze(n.y_mean), _freeze(n.y_std)
        )
        if isinstance(net, _RandomFeatureNet):
            self._net: _RandomFeatureNet | _MlpNet = _RandomFeatureNet(
                _freeze(net.w_in), _freeze(net.b_in), _freeze(net.w_out), net.linear_skip,
                net.phi_sigmoid,
            )
        else:
            self._net = _MlpNet(
                tuple(_freeze(w) for w in net.weights), tuple(_freeze(b) for b in net.biases)
            )
        if isinstance(self._net, _RandomFeatureNet):  # build the Jacobian kernel once, here
            self._net.jacobian(np.zeros((1, feature_map.n)))
        self._nominal = nominal
        self._u_mean = _freeze(u_mean)
        self._wrap = np.array(wrap_indices, dtype=int)
        self._z_scale = 1.0 / self._norm.z_std
        self._eye = np.eye(self.nx)

    @property
    def target(self) -> str:
        """Return what the network predicts: 'state', 'delta' or 'residual'."""
        return self.config.target

    def __repr__(self) -> str:
        c = self.config
        return (
            f"LearnedModel(version={self.version}, method={c.method!r}, target={c.target!r}, "
            f"interface={self.interface.value!r}, dt_s={self.dt_s})"
        )

    def _base(self, x: FloatArray, u: FloatArray) -> FloatArray | None:
        if self.config.target == "delta":
            return x
        if self.config.target == "residual":
            assert self._nominal is not None
            return np.asarray(self._nominal.predict(x, u), dtype=float)
        return None

    def predict(self, x: ArrayLike, u: ArrayLike) -> FloatArray:
        """Return Ŝ_{k+1} (B, nx) of eq. (6) for states x (B, nx) and inputs u (B, nu)."""
        xb, single = _as_batch("x", x, self.nx)
        ub, _ = _as_batch("u", u, self.nu)
        if ub.shape[0] != xb.shape[0]:
            raise InputError(f"x and u batch sizes differ: {xb.shape[0]} vs {ub.shape[0]}")
        z = self._fm(np.concatenate([xb, ub], axis=1))
        yn = self._net.forward((z - self._norm.z_mean) * self._z_scale)
        y = self._norm.y_mean + self._norm.y_std * yn
        base = self._base(xb, ub)
        out = y if base is None else base + y
        return out[0] if single else out

    def linearize(self, x: ArrayLike, u: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Return (f (B, nx), A (B, nx, nx), B (B, nx, nu)): prediction and its Jacobians.

        Analytic chain rule through the normalisation, the network and the feature map; for the
        'residual' target the nominal model's Jacobians are added.
        """
        xb, _ = _as_batch("x", x, self.nx)
        ub, _ = _as_batch("u", u, self.nu)
        if ub.shape[0] != xb.shape[0]:
            raise InputError(f"x and u batch sizes differ: {xb.shape[0]} vs {ub.shape[0]}")
        z, g = self._fm.jacobian(np.concatenate([xb, ub], axis=1))
        yn, jn = self._net.jacobian((z - self._norm.z_mean) * self._z_scale)
        y = self._norm.y_mean + self._norm.y_std * yn
        # dy/d[x,u] = diag(σ_y) · dŷ_n/dz_n · diag(1/σ_z) · dz/d[x,u]
        jac = (jn * (self._norm.y_std[:, None] * self._z_scale[None, :])) @ g
        a = jac[:, :, : self.nx]
        b = jac[:, :, self.nx :]
        if self.config.target == "delta":
            f = xb + y
            a = a + self._eye
        elif self.config.target == "residual":
            assert self._nominal is not None
            f0, a0, b0 = self._nominal.linearize(xb, ub)
            f = np.asarray(f0) + y
            a = a + np.asarray(a0)
            b = b + np.asarray(b0)
        else:
            f = y
        return f, a, b

    def trim_input(self, x: ArrayLike) -> FloatArray:
        """Return the hover input (nu,) at state x: the nominal's, or a Gauss–Newton solve.

        Without a nominal model: velocities and rates of x are zeroed and u is chosen (from the
        pool's mean input; with the attitude interface yaw_sp = yaw) so that the predicted
        change of velocity, angles and rates is least-squares zero. Thrust is clipped to 0..1.
        """
        xb, _ = _as_batch("x", x, self.nx)
        if self._nominal is not None:
            return np.asarray(self._nominal.trim_input(xb[0]), dtype=float)
        x0 = xb[0].copy()
        if self._fm.kind == "quadrotor":
            x0[VEL] = 0.0
            x0[EULER_RATES] = 0.0
            rows = np.r_[VEL.start : EULER_RATES.stop]
        else:
            rows = np.arange(self.nx)
        u = self._u_mean.copy()
        if self._fm.kind == "quadrotor" and self.interface == Interface.ATTITUDE:
            u[3] = x0[YAW]
        for _ in range(20):
            f, _a, bm = self.linearize(x0[None], u[None])
            r = (f[0] - x0)[rows]
            jb = bm[0][rows]
            # Levenberg–Marquardt step (small damping keeps unexcited input directions still)
            du = np.linalg.solve(jb.T @ jb + 1e-9 * np.eye(self.nu), -jb.T @ r)
            u = u + du
            if float(np.max(np.abs(du))) < 1e-10:
                break
        if self._fm.kind == "quadrotor" and self.interface in (Interface.ATTITUDE, Interface.RATES):
            u[U_THRUST] = float(np.clip(u[U_THRUST], 0.0, 1.0))
        return u

    # -- evaluation helpers -------------------------------------------------------------------

    def _state_error(self, pred: FloatArray, true: FloatArray) -> FloatArray:
        e = pred - true
        if self._wrap.size:
            e[:, self._wrap] = (e[:, self._wrap] + math.pi) % (2.0 * math.pi) - math.pi
        return e

    def prediction_error(
        self, data: PoolSnapshot | tuple[ArrayLike, ArrayLike, ArrayLike]
    ) -> PredictionError:
        """Return the one-step prediction error on transitions (a snapshot or (s, u, s_next))."""
        snap = data if isinstance(data, PoolSnapshot) else PoolSnapshot.from_arrays(*data)
        if len(snap) == 0:
            raise InputError("prediction_error: no transitions given")
        e = self._state_error(self.predict(snap.s, snap.u), snap.s_next)
        return PredictionError(
            np.sqrt(np.mean(e * e, axis=0)), np.max(np.abs(e), axis=0), len(snap), 1
        )

    def rollout_error(self, states: ArrayLike, inputs: ArrayLike, horizon: int) -> PredictionError:
        """Return the ``horizon``-step open-loop error along states (T+1, nx) under inputs (T, nu).

        From every start k = 0..T−horizon the model is rolled out under the recorded inputs and
        its state after ``horizon`` steps is compared with states[k + horizon].
        """
        x = np.asarray(states, dtype=float)
        u = np.asarray(inputs, dtype=float)
        if x.ndim != 2 or u.ndim != 2 or x.shape[0] != u.shape[0] + 1:
            raise InputError(
                f"rollout_error: need states (T+1, nx), inputs (T, nu); got {x.shape}, {u.shape}"
            )
        if (
            isinstance(horizon, bool)
            or not isinstance(horizon, int)
            or not 1 <= horizon <= u.shape[0]
        ):
            raise InputError(f"rollout_error: horizon must be in 1..{u.shape[0]}, got {horizon!r}")
        n = u.shape[0] - horizon + 1
        xh = x[:n].copy()
        for j in range(horizon):
            xh = self.predict(xh, u[j : j + n])
        e = self._state_error(xh, x[horizon : horizon + n])
        return PredictionError(
            np.sqrt(np.mean(e * e, axis=0)), np.max(np.abs(e), axis=0), n, horizon
        )


# --------------------------------------------------------------------------------------------
# The learner
# --------------------------------------------------------------------------------------------


@dataclass
class _RlsState:
    info: FloatArray  # (p, p) information matrix R = P⁻¹ (discounted Σ ΨΨᵀ + prior)
    cross: FloatArray  # (p, ny) discounted Σ Ψ Sᵀ
    next_seq: int = 0  # sequence number of the first transition not yet absorbed


@dataclass
class _MlpState:
    net: torch.nn.Sequential
    opt: torch.optim.Adam
    gen: torch.Generator


class ArtificialSystem:
    """The mutable learner of Alg. 1: ``fit`` on pool snapshots, ``model()`` publishes snapshots.

    Normalisation statistics: 'lstsq' recomputes them from every snapshot (it keeps no state);
    'paper_gd' and 'mlp_adam' fix them at the first fit so warm-started weights keep their
    meaning (``reset()`` starts over); 'rls' fixes them too, but restarts on the whole pool
    with fresh statistics (older rows discounted by their age) when the pool's feature mean
    moves by more than two standard deviations or its spread doubles, so the sigmoids never
    stay saturated on data far from the first fit's.

    The bound (18) warning is logged once per learner (again after ``reset()``). Training
    runs in the caller's thread: a service runs ``fit`` in a worker and hands ``model()``
    (immutable) to the control loop. numpy's BLAS threads are process-wide: with OpenBLAS
    under CPU contention a 2000-row lstsq fit took 130 ms multi-threaded vs 10 ms with
    OPENBLAS_NUM_THREADS=1 (set it at the entry point).

    Determinism: same data, config and seed give the same weights bit for bit. ``mlp_adam``
    trains in float64 with ``torch.set_num_threads(1)`` for the duration of the fit (restored
    afterwards): bitwise reproducible and it leaves the second core to the control loop.
    """

    def __init__(
        self,
        config: LearnerConfig | None = None,
        *,
        interface: Interface = Interface.ATTITUDE,
        dt_s: float = 0.02,
        nominal: NominalModel | None = None,
        nx: int = NX,
        nu: int = NU,
    ) -> None:
        self.config = cfg = config if config is not None else LearnerConfig()
        if not (isinstance(dt_s, int | float) and math.isfinite(dt_s) and dt_s > 0):
            raise ConfigError(f"ArtificialSystem.dt_s must be a finite number > 0, got {dt_s!r}")
        if cfg.target == "residual" and nominal is None:
            raise ConfigError("LearnerConfig.target='residual' needs a nominal model (nominal=...)")
        for name, v in (("nx", nx), ("nu", nu)):
            if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
                raise ConfigError(f"ArtificialSystem.{name} must be a positive integer, got {v!r}")
        self.interface = Interface(interface)
        self.dt_s = float(dt_s)
        self.nx, self.nu = nx, nu
        self._nominal = nominal
        self._fm = FeatureMap(
            cfg.features,
            nx,
            nu,
            self.interface,
            with_position=cfg.target == "state",
            thrust_features=cfg.thrust_features and cfg.features == "quadrotor",
        )
        self._wrap: tuple[int, ...] = tuple(ANGLE_INDICES) if cfg.features == "quadrotor" else ()
        self.reset()

    def reset(self) -> None:
        """Forget everything learnt: the next fit starts from the seeded initial weights."""
        cfg = self.config
        rng = np.random.default_rng(cfg.seed)
        nz, h = self._fm.n, cfg.hidden_units
        self._w_in = rng.standard_normal((h, nz)) * (cfg.input_scale / math.sqrt(nz))
        self._b_in = rng.standard_normal(h) * cfg.input_scale
        self._n_psi = h + (nz + 1 if cfg.linear_skip else 0)
        self._w_out = np.zeros((self._n_psi, self.nx))
        self._norm: _Normaliser | None = None
        self._rls: _RlsState | None = None
        self._mlp: _MlpState | None = None
        self._u_mean = np.zeros(self.nu)
        self._version = 0
        self._model: LearnedModel | None = None
        self._warned_lr = False

    @property
    def version(self) -> int:
        """Return the version of the last published model (0 = none yet)."""
        return self._version

    @property
    def fitted(self) -> bool:
        """Return True once a fit has published a model."""
        return self._model is not None

    def model(self) -> LearnedModel:
        """Return the last published model (immutable; arrays copied at publication)."""
        if self._model is None:
            raise PmpcError(
                "ArtificialSystem.model(): no model yet, call fit() on enough data first"
            )
        return self._model

    # -- data preparation ---------------------------------------------------------------------

    def _targets(self, s: FloatArray, u: FloatArray, s_next: FloatArray) -> FloatArray:
        tgt = self.config.target
        if tgt == "state":
            return s_next.copy()
        if tgt == "delta":
            y = s_next - s
        else:
            assert self._nominal is not None
            y = s_next - np.asarray(self._nominal.predict(s, u), dtype=float)
        if self._wrap:
            w = list(self._wrap)
            y[:, w] = (y[:, w] + math.pi) % (2.0 * math.pi) - math.pi
        return y

    def _check(self, snap: PoolSnapshot) -> None:
        if snap.s.shape[1] != self.nx or snap.u.shape[1] != self.nu:
            raise InputError(
                f"fit: snapshot has nx={snap.s.shape[1]}, nu={snap.u.shape[1]}; "
                f"the learner expects nx={self.nx}, nu={self.nu}"
            )
        for name in ("s", "u", "s_next"):
            if not np.isfinite(getattr(snap, name)).all():
                raise InputError(f"fit: snapshot.{name} contains non-finite values")

    def _psi(self, zn: FloatArray) -> FloatArray:
        return self._net_now().psi(zn)

    def _net_now(self) -> _RandomFeatureNet:
        cfg = self.config
        return _RandomFeatureNet(self._w_in, self._b_in, self._w_out, cfg.linear_skip,
                                 cfg.phi == "sigmoid")

    # -- fit ------------------------------------------------------------------------------------

    def fit(self, snapshot: PoolSnapshot, budget: int | None = None) -> FitReport:
        """Train on a pool snapshot (Alg. 1 steps 4–7 / Alg. 3 step 13) and publish a new model.

        ``budget`` caps the work of this call (paper_gd: gradient steps, mlp_adam: minibatch
        steps, rls: rows absorbed; default ``config.max_iterations`` for the iterative methods,
        unlimited for rls); lstsq ignores it.
        """
        cfg = self.config
        if budget is not None and (
            isinstance(budget, bool) or not isinstance(budget, int) or budget <= 0
        ):
            raise InputError(f"fit: budget must be a positive integer or None, got {budget!r}")
        self._check(snapshot)
        n = len(snapshot)
        if n < cfg.min_samples:
            return FitReport(
                cfg.method,
                n,
                0,
                math.nan,
                math.nan,
                False,
                self._version,
                skipped=f"{n} transitions < min_samples={cfg.min_samples}",
            )
        z = self._fm(np.concatenate([snapshot.s, snapshot.u], axis=1))
        y = self._targets(snapshot.s, snapshot.u, snapshot.s_next)
        self._u_mean = snapshot.u.mean(axis=0)
        lr_bound: float | None = None
        diag: Conditioning | None = None
        if cfg.method == "lstsq":
            report = self._fit_lstsq(z, y)
        elif cfg.method == "paper_gd":
            y_hold = self._targets(snapshot.s, snapshot.u, snapshot.s)
            report, lr_bound, diag = self._fit_paper_gd(z, y, y_hold,
                                                        budget or cfg.max_iterations)
        elif cfg.method == "rls":
            report = self._fit_rls(z, y, snapshot, budget)
        else:
            report = self._fit_mlp(z, y, budget or cfg.max_iterations)
        iterations, train_error, stop_value, converged = report
        self._version += 1
        self._publish()
        return FitReport(
            cfg.method,
            n,
            iterations,
            train_error,
            stop_value,
            converged,
            self._version,
            learning_rate_bound=lr_bound,
            conditioning=diag,
        )

    def _publish(self) -> None:
        assert self._norm is not None
        net: _RandomFeatureNet | _MlpNet
        if self.config.method == "mlp_adam":
            assert self._mlp is not None
            require_torch()
            import torch

            lin = [m for m in self._mlp.net if isinstance(m, torch.nn.Linear)]
            net = _MlpNet(
                tuple(m.weight.detach().numpy().copy() for m in lin),
                tuple(m.bias.detach().numpy().copy() for m in lin),
            )
        else:
            net = self._net_now()
        self._model = LearnedModel(
            interface=self.interface,
            dt_s=self.dt_s,
            version=self._version,
            config=self.config,
            feature_map=self._fm,
            normaliser=self._norm,
            net=net,
            nominal=self._nominal,
            u_mean=self._u_mean,
            wrap_indices=self._wrap,
        )

    def _normalised(
        self, z: FloatArray, y: FloatArray, refresh: bool
    ) -> tuple[FloatArray, FloatArray]:
        if refresh or self._norm is None:
            self._norm = _Normaliser.from_data(z, y, self.config.std_floor)
        nm = self._norm
        return (z - nm.z_mean) / nm.z_std, (y - nm.y_mean) / nm.y_std

    def _ls_solve(self, psi: FloatArray, yn: FloatArray) -> FloatArray:
        lam = self.config.ridge * psi.shape[0]
        if lam > 0.0:
            gram = psi.T @ psi + lam * np.eye(psi.shape[1])
            return np.asarray(np.linalg.solve(gram, psi.T @ yn))
        return np.asarray(np.linalg.lstsq(psi, yn, rcond=None)[0])

    def _fit_lstsq(self, z: FloatArray, y: FloatArray) -> tuple[int, float, float, bool]:
        """Closed-form minimiser of E_m (eq. 9) over Ŵ: the fixed point eq. (10) descends to."""
        zn, yn = self._normalised(z, y, refresh=True)
        psi = self._psi(zn)
        w_prev = self._w_out
        self._w_out = self._ls_solve(psi, yn)
        err = psi @ self._w_out - yn
        return 1, _em(err), stop_test_value(w_prev, self._w_out, err), True

    def _fit_paper_gd(
        self, z: FloatArray, y: FloatArray, y_hold: FloatArray, budget: int
    ) -> tuple[tuple[int, float, float, bool], float, Conditioning]:
        """Alg. 1: iterate eq. (10) until the stop test (11) ≤ ζ or the budget is spent.

        Also returns the bound (18) from the measured α_M and the fit's ``Conditioning``
        (``y_hold``: the targets of a no-change prediction, for comparison).
        """
        cfg = self.config
        zn, yn = self._normalised(z, y, refresh=False)
        psi = self._psi(zn)
        assert self._norm is not None
        diag = conditioning(psi, yn, (y_hold - self._norm.y_mean) / self._norm.y_std)
        alpha_m = float(np.max(np.linalg.norm(psi, axis=1)))
        bound = learning_rate_bound(alpha_m, cfg.gamma_m)
        if cfg.learning_rate >= bound and not self._warned_lr:
            _log.warning(
                "learning rate l_m=%g breaks the bound (18) l_m < %.4g (alpha_M=%.3g, gamma_m=%g): "
                "Theorem 1's convergence guarantee does not hold",
                cfg.learning_rate,
                bound,
                alpha_m,
                cfg.gamma_m,
            )
            self._warned_lr = True
        # eq. (10) in Gram form: (1/𝒩) Σ Ψ_i S̃_iᵀ = G Ŵ − C with G = ΨᵀΨ/𝒩, C = ΨᵀY/𝒩, and
        # mean ‖S̃‖² = tr(ŴᵀGŴ) − 2 tr(ŴᵀC) + mean ‖Y‖²: identical iterates at O(p²·ny) per step
        n = psi.shape[0]
        gram = psi.T @ psi / n
        cross = psi.T @ yn / n
        y2 = float(np.sum(yn * yn) / n)
        w = self._w_out
        stop = math.inf
        converged = False
        it = 0
        for it in range(1, budget + 1):  # noqa: B007 - the count is reported
            gw = gram @ w
            grad = gw - cross
            # training error (8) of the current weights, then the update (10), then test (11)
            mse = max(float(np.sum(w * gw) - 2.0 * np.sum(w * cross)) + y2, 0.0)
            step = cfg.learning_rate * grad
            w = w - step
            stop = float(np.sum(step * step)) + mse
            if stop <= cfg.zeta:
                converged = True
                break
        self._w_out = w
        err = psi @ w - yn
        return (it, _em(err), stop, converged), bound, diag

    def _fit_rls(
        self, z: FloatArray, y: FloatArray, snap: PoolSnapshot, budget: int | None
    ) -> tuple[int, float, float, bool]:
        """Recursive least squares with exponential forgetting on the rows not yet absorbed.

        Information form (R = P⁻¹, r = Σ λ^age Ψ_i S_iᵀ): each transition adds Ψ_iΨ_iᵀ (O(p²)),
        older information is discounted by λ per transition, and the prior I/v is never
        forgotten (regularised forgetting: no covariance wind-up when the data stop exciting a
        direction, so the well-excited directions keep adapting). The rows of one fit are
        absorbed in one weighted product, identical to absorbing them one by one; Ŵ = R⁻¹r is
        solved once per fit (O(p³)). With λ = 1 this is ridge regression with ridge 1/v.
        """
        cfg = self.config
        drift = False
        if self._norm is not None:
            nm = self._norm
            mu_z, sd_z = z.mean(axis=0), z.std(axis=0)
            drift = bool(
                np.any(np.abs(mu_z - nm.z_mean) > 2.0 * nm.z_std)
                or np.any(sd_z > 2.0 * nm.z_std + cfg.std_floor)
            )
        zn, yn = self._normalised(z, y, refresh=drift or self._rls is None)
        psi = self._psi(zn)
        w_prev = self._w_out.copy()
        p_dim = self._n_psi
        prior = np.eye(p_dim) / cfg.rls_initial_variance
        if self._rls is None or drift:
            if self._rls is not None:
                _log.info(
                    "RLS restarted on the pool's %d transitions (statistics drifted)", len(snap)
                )
            # (re)start: prior information only, then absorb every row of the pool
            self._rls = _RlsState(prior.copy(), np.zeros((p_dim, self.nx)), snap.first_seq)
        st = self._rls
        start = min(max(0, st.next_seq - snap.first_seq), psi.shape[0])
        stop_row = psi.shape[0] if budget is None else min(psi.shape[0], start + budget)
        m = stop_row - start
        if m > 0:
            lam = cfg.forgetting_factor
            weights = lam ** np.arange(m - 1, -1, -1, dtype=float)  # newest row weight 1
            rows = psi[start:stop_row]
            decay = lam**m
            st.info = decay * st.info + (rows.T * weights) @ rows + (1.0 - decay) * prior
            st.info = 0.5 * (st.info + st.info.T)
            st.cross = decay * st.cross + (rows.T * weights) @ yn[start:stop_row]
            st.next_seq = snap.first_seq + stop_row
            self._w_out = np.asarray(np.linalg.solve(st.info, st.cross))
        err = psi @ self._w_out - yn
        return m, _em(err), stop_test_value(w_prev, self._w_out, err), stop_row == psi.shape[0]

    def _fit_mlp(self, z: FloatArray, y: FloatArray, budget: int) -> tuple[int, float, float, bool]:
        """Full MLP, all layers trained with Adam on minibatches; stop test (11) on the params."""
        cfg = self.config
        zn, yn = self._normalised(z, y, refresh=False)
        require_torch()
        import torch

        prev_threads = torch.get_num_threads()
        torch.set_num_threads(1)
        try:
            if self._mlp is None:
                gen = torch.Generator().manual_seed(cfg.seed)
                layers: list[torch.nn.Module] = []
                width = zn.shape[1]
                for hdim in cfg.mlp_hidden:
                    layers += [torch.nn.Linear(width, hdim, dtype=torch.float64), torch.nn.Tanh()]
                    width = hdim
                layers.append(torch.nn.Linear(width, self.nx, dtype=torch.float64))
                net = torch.nn.Sequential(*layers)
                with torch.no_grad():
                    for m in net:
                        if isinstance(m, torch.nn.Linear):
                            bound = 1.0 / math.sqrt(m.in_features)
                            m.weight.uniform_(-bound, bound, generator=gen)
                            m.bias.uniform_(-bound, bound, generator=gen)
                opt = torch.optim.Adam(net.parameters(), lr=cfg.adam_learning_rate)
                self._mlp = _MlpState(net, opt, gen)
            st = self._mlp
            zt = torch.from_numpy(np.ascontiguousarray(zn))
            yt = torch.from_numpy(np.ascontiguousarray(yn))
            n = zt.shape[0]
            bs = min(cfg.batch_size, n)
            params = list(st.net.parameters())
            stop = math.inf
            converged = False
            it = 0
            for it in range(1, budget + 1):  # noqa: B007 - the count is reported
                idx = torch.randint(0, n, (bs,), generator=st.gen)
                before = torch.cat([q.detach().reshape(-1) for q in params])
                st.opt.zero_grad(set_to_none=True)
                err = st.net(zt[idx]) - yt[idx]
                loss = 0.5 * (err * err).sum(dim=1).mean()
                loss.backward()
                st.opt.step()
                with torch.no_grad():
                    after = torch.cat([q.detach().reshape(-1) for q in params])
                    dw2 = float(torch.sum((after - before) ** 2))
                stop = dw2 + 2.0 * float(loss.detach())
                if stop <= cfg.zeta:
                    converged = True
                    break
            with torch.no_grad():
                err_all = (st.net(zt) - yt).numpy()
        finally:
            torch.set_num_threads(prev_threads)
        return it, _em(err_all), stop, converged


def _em(err: FloatArray) -> float:
    """Return E_m of eq. (9): 1/(2𝒩) Σ S̃ᵀS̃."""
    return float(0.5 * np.mean(np.sum(err * err, axis=1)))
