"""Assembles the QP of one real-time iteration (eq. 19–25) and keeps the per-model data it needs.

:class:`QPAssembler` turns a linearisation trajectory (x̄, ū) into the QP of
:mod:`~pmpc_offboard.algorithm.qp_layout`: the model's Jacobians of eq. (19) along it, the
constraint data (hard input bounds (23), soft limits (24)–(25) and the altitude floor), and the
cost vector of (20)–(21) about the trim input and the targets S^d (angles wrapped about the
linearisation point). Per model it keeps the 'lqr' terminal weight
(:mod:`~pmpc_offboard.algorithm.terminal_cost`) and the structural Jacobian sparsity the QP's
pattern follows (probed once per model and widened whenever an entry outside it is non-zero,
so the QP stays exact). It solves nothing: ``ltv_mpc.LinearTimeVaryingMPC`` does.
"""

from __future__ import annotations

import logging
import math
from typing import Final

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pmpc_offboard.algorithm.layout import ANGLE_INDICES, NU, NX, YAW, Interface
from pmpc_offboard.algorithm.mpc_config import MPCConfig
from pmpc_offboard.algorithm.qp_backends import QPProblem
from pmpc_offboard.algorithm.qp_layout import QPLayout
from pmpc_offboard.algorithm.quadrotor import DiscreteModel, nominal_model
from pmpc_offboard.algorithm.rti import PreparedModel, model_key, remember, state_deviation
from pmpc_offboard.algorithm.terminal_cost import lqr_terminal, rotated_terminal
from pmpc_offboard.errors import InputError

FloatArray = NDArray[np.float64]

_LOG = logging.getLogger(__name__)
_ANGLES: Final = np.array(ANGLE_INDICES)


def _check_finite(name: str, a: FloatArray) -> None:
    if not np.all(np.isfinite(a)):
        bad = np.argwhere(~np.isfinite(a))
        raise InputError(f"{name} must be finite; non-finite entries at {bad[:4].tolist()}")


class QPAssembler:
    """Builds each step's QP for one MPC configuration (module docstring).

    Not thread-safe, but for :meth:`prepare`, which reads only the configuration.
    """

    def __init__(self, config: MPCConfig) -> None:
        self.config = config
        self.qp = QPLayout(config)
        #: 'lqr' terminal P0 (at yaw 0) per model key, newest last (a few: the nominal model and
        #: the learned versions the gate alternates with must not each cost a DARE per switch)
        self._terminal: dict[object, FloatArray] = {}
        #: keys of the models whose Jacobian sparsity is in the QP's constraint pattern
        self._probed: dict[object, None] = {}

    def _probe_pattern(self, model: DiscreteModel, x_bar: FloatArray, u_bar: FloatArray) -> None:
        """Set the QP pattern to the Jacobians' structural sparsity (seeded random probe).

        Each solve still widens the pattern if an entry outside it is non-zero, so the QP is
        exact whatever the probe missed.
        """
        a_mask, b_mask = self.sparsity(model, x_bar[:3], u_bar[:3])
        self.add_pattern(model_key(model), a_mask, b_mask)

    def sparsity(
        self, model: DiscreteModel, x_pts: FloatArray, u_pts: FloatArray
    ) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
        """Return the structural masks of A and B probed about 3 points (reads config only)."""
        rng = np.random.default_rng(0)
        assert self.config.input_scale is not None
        xs = x_pts + 0.1 * rng.standard_normal((3, NX))
        us = u_pts + 0.1 * np.asarray(self.config.input_scale) * rng.standard_normal((3, NU))
        try:
            _, a, b = (np.asarray(v, dtype=float) for v in model.linearize(xs, us))
            a_mask = np.any(a != 0.0, axis=0) | ~np.isfinite(a).all(axis=0)
            b_mask = np.any(b != 0.0, axis=0) | ~np.isfinite(b).all(axis=0)
        except Exception:
            _LOG.exception("Jacobian sparsity probe failed; using a dense pattern")
            a_mask = np.ones((NX, NX), dtype=bool)
            b_mask = np.ones((NX, NU), dtype=bool)
        return a_mask, b_mask

    def add_pattern(
        self, key: object, a_mask: NDArray[np.bool_], b_mask: NDArray[np.bool_]
    ) -> None:
        """Make the QP pattern cover a model's Jacobian masks (the first model sets it)."""
        qp = self.qp
        if self._probed:  # later models: grow only (no pattern churn)
            a_mask, b_mask = a_mask | qp.a_mask, b_mask | qp.b_mask
        qp.set_pattern(a_mask, b_mask)
        remember(self._probed, key, None)

    def prepare(self, model: DiscreteModel) -> PreparedModel:
        """Compute what a solve needs per model, away from the control tick.

        The 'lqr' terminal weight (a DARE) and the Jacobian sparsity probe cost a few ms each
        time the MPC meets a model it has not planned with; a learner publishing a new version
        every few ticks would put that on the tick. This reads only the configuration (safe to
        call from the learner's thread); hand the result to :meth:`adopt` on the control thread.
        """
        x_h = np.zeros((3, NX))
        try:
            u_h = np.tile(np.asarray(model.trim_input(x_h[0]), dtype=float).reshape(NU), (3, 1))
        except Exception:
            u_h = np.zeros((3, NU))
        a_mask, b_mask = self.sparsity(model, x_h, u_h)
        p0 = (lqr_terminal(model, self.config.state_weights, self.qp)
              if self.config.terminal_cost == "lqr" else None)
        return PreparedModel(model_key(model), p0, a_mask, b_mask)

    def adopt(self, prepared: PreparedModel) -> None:
        """Install a :meth:`prepare` result (control thread; cheap: caches and a mask union)."""
        if prepared.terminal_p0 is not None:
            remember(self._terminal, prepared.key, prepared.terminal_p0)
        if prepared.key not in self._probed:
            self.add_pattern(prepared.key, prepared.a_mask, prepared.b_mask)

    def terminal_weight(self, model: DiscreteModel, yaw_rad: float) -> FloatArray:
        """Return the terminal weight (12, 12) on e_N for a model at reference yaw (rad).

        'lqr': P(ψ) = Tᵀ P0 T with T rotating the north/east position and velocity errors by
        −ψ (the models are yaw-equivariant); P0 is cached per model object.
        """
        if self.config.terminal_cost == "scaled":
            return self.qp.p_scaled
        key = model_key(model)
        p0 = self._terminal.get(key)
        if p0 is None:
            p0 = lqr_terminal(model, self.config.state_weights, self.qp)
            remember(self._terminal, key, p0)
        return rotated_terminal(p0, yaw_rad)

    def hover_input(self, x0: FloatArray, model: DiscreteModel) -> FloatArray:
        """Return the model's trim input at x0, clipped to the bounds (nominal if not finite)."""
        qp = self.qp
        try:
            u = np.asarray(model.trim_input(x0), dtype=float).reshape(NU)
        except Exception:  # a broken learned model must not take the fallback down with it
            _LOG.exception("model.trim_input failed; using the nominal hover input")
            u = np.full(NU, np.nan)
        if not np.all(np.isfinite(u)):
            x_safe = np.where(np.isfinite(x0), x0, 0.0)
            u = nominal_model(self.config.interface).trim_input(x_safe)
        return np.asarray(np.clip(u, qp.u_lo, qp.u_hi), dtype=np.float64)

    def linearize(
        self, model: DiscreteModel, x_bar: FloatArray, u_bar: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray] | None:
        """Return (f (N,12), A (N,12,12), B (N,12,4)) of eq. (19) at (x̄, ū), or None.

        None if the model raised (logged) or returned mis-shaped or non-finite values.
        """
        n = len(x_bar)
        try:
            f, a, b = (np.asarray(v, dtype=float) for v in model.linearize(x_bar, u_bar))
        except Exception:
            _LOG.exception("model.linearize failed")
            return None
        ok = (f.shape == (n, NX) and a.shape == (n, NX, NX) and b.shape == (n, NX, NU)
              and all(bool(np.isfinite(v).all()) for v in (f, a, b)))
        return (f, a, b) if ok else None

    def structure(
        self, model: DiscreteModel, x_bar: FloatArray, u_bar: FloatArray, a: FloatArray,
        b: FloatArray,
    ) -> tuple[FloatArray, FloatArray]:
        """Return (M data, the Jacobian terms of b_eq (N, 12)) of the QP linearised at (x̄, ū).

        The terms are −A_k x̄_k − B_k ū_k (k ≥ 1) and −B_0 ū_0; ``problem`` adds f_k and the
        initial-state term A_0 (x_0 − x̄_0).
        """
        qp = self.qp
        beq = -np.einsum("kij,kj->ki", b, u_bar)
        beq[1:] -= np.einsum("kij,kj->ki", a[1:], x_bar[1:])
        if model_key(model) not in self._probed:
            self._probe_pattern(model, x_bar, u_bar)
        qp.widen_pattern(a, b)
        return qp.constraint_data(a, b), beq

    def problem(
        self,
        x0: FloatArray,
        ref: FloatArray,
        x_bar: FloatArray,
        u_bar: FloatArray,
        f: FloatArray,
        a: FloatArray,
        b: FloatArray,
        model: DiscreteModel,
        u_prev: FloatArray | None,
        p_terminal: FloatArray,
        m_data: FloatArray,
        beq_jac: FloatArray,
    ) -> tuple[QPProblem | None, float, str]:
        """Return (QP, cost constant, "") of eq. 19–25 at the linearisation (x̄, ū, f, A, B).

        For measured x0 and targets ``ref`` (N, 12); the constant makes the backend's
        objective the cost (20)–(21) of the plan. (None, NaN, why) if the model's trim fails.
        """
        qp = self.qp
        n = self.config.horizon
        # angles of the targets wrapped about the predicted linearisation point
        anchor = f
        ref_adj = ref.copy()
        d = ref[:, _ANGLES] - anchor[:, _ANGLES]
        ref_adj[:, _ANGLES] = anchor[:, _ANGLES] + (d + np.pi) % (2.0 * np.pi) - np.pi
        # one trim per solve (a learned model's trim may be an iterative solve): level hover is
        # translation-invariant; with the attitude interface its yaw set-point follows S^d_k
        try:
            trim = np.asarray(model.trim_input(ref_adj[0]), dtype=float).reshape(NU)
        except Exception:  # a broken model's trim is a fallback, like its linearisation
            _LOG.exception("model.trim_input failed")
            return None, math.nan, "model.trim_input failed"
        u_trim = np.tile(trim, (n, 1))
        if self.config.interface is Interface.ATTITUDE:
            u_trim[:, 3] += ref_adj[:, YAW] - ref_adj[0, YAW]
        if not np.all(np.isfinite(u_trim)):
            return None, math.nan, "non-finite trim input"
        q = np.zeros(qp.nz)
        q_u = -2.0 * qp.wq * u_trim
        u_first = u_prev if u_prev is not None else u_bar[0]
        q_u[0] += -2.0 * qp.wr * u_first
        q[: qp.ix] = q_u.ravel()
        q_x = -2.0 * qp.r_stage * ref_adj
        q_x[-1] = -2.0 * (p_terminal @ ref_adj[-1])
        q[qp.ix : qp.is_] = q_x.ravel()
        q[qp.is_ :] = qp.q_slack
        # b_k = f_k − A_k x̄_k − B_k ū_k (k ≥ 1); b_0 = f_0 − B_0 ū_0 + A_0 (x_0 − x̄_0): the
        # measured x_0 enters linearly (x̄_0 = x_0 unless the QP was prepared about a prediction)
        beq = f + beq_jac
        beq[0] += a[0] @ state_deviation(x0, x_bar[0])
        p_data = qp.hessian_data(p_terminal)
        const = float(
            np.sum(qp.r_stage[:-1] * ref_adj[:-1] ** 2)
            + ref_adj[-1] @ p_terminal @ ref_adj[-1]
            + np.sum(qp.wq * u_trim**2)
            + np.sum(qp.wr * u_first**2)
        )
        # primal guess: the inputs and the states (f_k) of the linearisation trajectory, i.e.
        # the previous plan shifted by one step; no slack
        z_guess = np.concatenate([u_bar.ravel(), f.ravel(), np.zeros(qp.nz - qp.is_)])
        problem = QPProblem(qp, p_data, q, m_data, np.concatenate([beq.ravel(), qp.h]), a, b,
                            p_terminal, z_guess)
        return problem, const, ""

    def validate(
        self, x0: ArrayLike, x_ref: ArrayLike, model: DiscreteModel, u_prev: ArrayLike | None
    ) -> tuple[FloatArray, FloatArray, FloatArray | None]:
        """Return (x0 (12,), targets (N, 12), u_prev (4,) or None) checked; InputError if bad."""
        n = self.config.horizon
        x = np.asarray(x0, dtype=float)
        if x.shape != (NX,):
            raise InputError(f"x0 must have shape ({NX},), got {x.shape}")
        _check_finite("x0", x)
        ref = np.asarray(x_ref, dtype=float)
        if ref.shape == (n + 1, NX):
            ref = ref[1:]
        if ref.shape != (n, NX):
            raise InputError(
                f"x_ref must have shape ({n}, {NX}) or ({n + 1}, {NX}), got {ref.shape}"
            )
        _check_finite("x_ref", ref)
        up: FloatArray | None = None
        if u_prev is not None:
            up = np.asarray(u_prev, dtype=float)
            if up.shape != (NU,):
                raise InputError(f"u_prev must have shape ({NU},), got {up.shape}")
            _check_finite("u_prev", up)
        if Interface(model.interface) is not self.config.interface:
            raise InputError(
                f"model.interface {model.interface!r} does not match the MPC's "
                f"{self.config.interface.value!r}"
            )
        return x, ref, up
