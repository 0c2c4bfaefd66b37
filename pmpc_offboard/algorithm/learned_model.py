"""``LearnedModel``: the artificial system's published snapshot (eq. 5–6), a ``DiscreteModel``."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pmpc_offboard.algorithm.experience_pool import PoolSnapshot
from pmpc_offboard.algorithm.features import FeatureMap
from pmpc_offboard.algorithm.layout import EULER_RATES, U_THRUST, VEL, YAW, Interface
from pmpc_offboard.algorithm.learner_config import LearnerConfig, NominalModel, PredictionError
from pmpc_offboard.algorithm.mlp import MlpNet
from pmpc_offboard.algorithm.networks import Normaliser, RandomFeatureNet, freeze
from pmpc_offboard.errors import InputError

FloatArray = NDArray[np.float64]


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
        normaliser: Normaliser,
        net: RandomFeatureNet | MlpNet,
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
        self._norm = Normaliser(
            freeze(n.z_mean), freeze(n.z_std), freeze(n.y_mean), freeze(n.y_std)
        )
        if isinstance(net, RandomFeatureNet):
            self._net: RandomFeatureNet | MlpNet = RandomFeatureNet(
                freeze(net.w_in), freeze(net.b_in), freeze(net.w_out), net.linear_skip,
                net.phi_sigmoid,
            )
        else:
            self._net = MlpNet(
                tuple(freeze(w) for w in net.weights), tuple(freeze(b) for b in net.biases)
            )
        if isinstance(self._net, RandomFeatureNet):  # build the Jacobian kernel once, here
            self._net.jacobian(np.zeros((1, feature_map.n)))
        self._nominal = nominal
        self._u_mean = freeze(u_mean)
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
