"""Artificial system: the learner of Alg. 1, fitting the vehicle's one-step dynamics online.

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

The parts live in their own modules: ``learner_config`` (``LearnerConfig``, presets, reports),
``learning_law`` (eqs. 9–13 and 18 as functions), ``features`` (z and its Jacobian),
``networks`` (eq. 6's random-feature net, the normalisation), ``fitters`` (the paper's rule,
least squares, RLS), ``mlp`` (the Adam-trained MLP), ``learned_model`` (the published model).
"""

from __future__ import annotations

import logging
import math

import numpy as np
from numpy.typing import NDArray

from pmpc_offboard.algorithm.experience_pool import PoolSnapshot
from pmpc_offboard.algorithm.features import FeatureMap
from pmpc_offboard.algorithm.fitters import (
    FitResult,
    RlsState,
    fit_lstsq,
    fit_paper_gd,
    fit_rls,
)
from pmpc_offboard.algorithm.layout import ANGLE_INDICES, NU, NX, Interface
from pmpc_offboard.algorithm.learned_model import LearnedModel
from pmpc_offboard.algorithm.learner_conditioning import Conditioning, conditioning
from pmpc_offboard.algorithm.learner_config import FitReport, LearnerConfig, NominalModel
from pmpc_offboard.algorithm.learning_law import learning_rate_bound
from pmpc_offboard.algorithm.mlp import MlpNet, MlpState, mlp_net_of, train_mlp
from pmpc_offboard.algorithm.networks import Normaliser, RandomFeatureNet
from pmpc_offboard.errors import ConfigError, InputError, PmpcError

FloatArray = NDArray[np.float64]

_log = logging.getLogger(__name__)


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
        self._norm: Normaliser | None = None
        self._rls: RlsState | None = None
        self._mlp: MlpState | None = None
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

    def _net_now(self) -> RandomFeatureNet:
        cfg = self.config
        return RandomFeatureNet(self._w_in, self._b_in, self._w_out, cfg.linear_skip,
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
        net: RandomFeatureNet | MlpNet
        if self.config.method == "mlp_adam":
            assert self._mlp is not None
            net = mlp_net_of(self._mlp)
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
            self._norm = Normaliser.from_data(z, y, self.config.std_floor)
        nm = self._norm
        return (z - nm.z_mean) / nm.z_std, (y - nm.y_mean) / nm.y_std

    def _fit_lstsq(self, z: FloatArray, y: FloatArray) -> FitResult:
        """Closed-form least squares on the whole pool (``fitters.fit_lstsq``)."""
        zn, yn = self._normalised(z, y, refresh=True)
        self._w_out, result = fit_lstsq(self._psi(zn), yn, self._w_out, self.config.ridge)
        return result

    def _fit_paper_gd(
        self, z: FloatArray, y: FloatArray, y_hold: FloatArray, budget: int
    ) -> tuple[FitResult, float, Conditioning]:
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
        self._w_out, result = fit_paper_gd(psi, yn, self._w_out, cfg.learning_rate, cfg.zeta,
                                           budget)
        return result, bound, diag

    def _fit_rls(
        self, z: FloatArray, y: FloatArray, snap: PoolSnapshot, budget: int | None
    ) -> FitResult:
        """Recursive least squares with forgetting on the rows not yet absorbed (``fit_rls``).

        Restarts on the whole pool with fresh normalisation statistics when the pool's features
        drifted from the ones the state was built on (class docstring).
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
            self._rls = RlsState(prior.copy(), np.zeros((p_dim, self.nx)), snap.first_seq)
        self._w_out, result = fit_rls(self._rls, psi, yn, snap.first_seq, budget,
                                      cfg.forgetting_factor, prior, w_prev)
        return result

    def _fit_mlp(self, z: FloatArray, y: FloatArray, budget: int) -> FitResult:
        """Full MLP, all layers trained with Adam on minibatches (``mlp.train_mlp``)."""
        zn, yn = self._normalised(z, y, refresh=False)
        self._mlp, result = train_mlp(self._mlp, zn, yn, self.config, budget)
        return result
