"""Condensed active-set QP backend: the MPC's QP in its inputs alone, solved exactly by DAQP.

Eliminating the states with the linearised dynamics (eq. 19), x = Γ u + c with Γ the block
lower-triangular map of A_k, B_k, leaves a dense QP in the N·4 inputs. With every slack of the
soft rows (24)–(25) and the altitude floor at zero, the problem is::

    min ½ uᵀ H u + fᵀ u   s.t.   U_min ≤ u_k ≤ U_max,   lo − C c_k ≤ C Γ_k u ≤ hi − C c_k

(H = P_uu + Γᵀ W Γ, f = q_u + Γᵀ (q_x + W c)), which DAQP, a dual active-set solver, solves to
machine precision. Its solution is the soft-constrained QP's exactly when it is feasible and
every soft row's multiplier is at most that row's L1 weight ρ₁ (the exact-penalty condition: at
s = 0 the slack's stationarity ρ₁ + 2ρ₂ s − λ ≥ 0 holds). Otherwise (the limits cannot all hold,
or holding one costs more than its penalty) the full QP with slacks goes to the fallback backend.
The dual active set starts from the previous plan shifted by one step (``QPProblem.z_guess``).
"""

from __future__ import annotations

from typing import Any, Final

import numpy as np
from numpy.typing import NDArray

from pmpc_offboard.algorithm.layout import NU, NX
from pmpc_offboard.algorithm.mpc_config import MPCConfig
from pmpc_offboard.algorithm.qp_backends.base import QPBackend, QPProblem, QPSolution
from pmpc_offboard.algorithm.qp_layout import QPLayout
from pmpc_offboard.errors import ConfigError

FloatArray = NDArray[np.float64]

#: DAQP's infinity (bounds at or beyond it are absent)
_INF: Final = 1e30
#: a soft row's multiplier may reach this fraction of its L1 weight on the fast path
_PENALTY_MARGIN: Final = 1.0 - 1e-9
#: solves with a growing set of slacked rows before the full QP goes to the fallback
_ROUNDS: Final = 3


class _Constant:
    """The parts of the condensed QP fixed by the layout (built once per layout)."""

    def __init__(self, problem: QPProblem) -> None:
        """Take them from a QP of the layout (its input block of P is the layout's constant)."""
        layout = problem.layout
        n = layout.n
        p = problem.p_matrix().toarray()
        p = p + np.triu(p, 1).T
        self.p_uu = p[: layout.ix, : layout.ix].copy()
        #: diagonal stage weights of x_1..x_{N-1} (2 R), as a column
        self.w_stage = (2.0 * layout.r_stage[:-1].ravel())[:, None]
        self.soft_c = layout.soft_c
        self.soft_lo = np.where(np.isfinite(layout.soft_lo), layout.soft_lo, -_INF)
        self.soft_hi = np.where(np.isfinite(layout.soft_hi), layout.soft_hi, _INF)
        self.u_lo = np.tile(np.where(np.isfinite(layout.u_lo), layout.u_lo, -_INF), n)
        self.u_hi = np.tile(np.where(np.isfinite(layout.u_hi), layout.u_hi, _INF), n)
        #: the L1 weight of every soft row, stage-major
        self.rho = layout.q_slack
        #: the L2 curvature (2 ρ₂) of every soft row's slack, stage-major
        self.slack_curv = np.diag(p)[layout.is_ :].copy()


def condense(problem: QPProblem, const: _Constant) -> tuple[FloatArray, FloatArray, FloatArray,
                                                           FloatArray]:
    """Return (Γ (N·12, N·4), c (N·12,), H (N·4, N·4), f (N·4,)) of x = Γ u + c and the cost."""
    layout = problem.layout
    n = layout.n
    a, b = problem.a, problem.b
    beq = problem.rhs[: layout.n_eq].reshape(n, NX)
    gamma = np.zeros((n, NX, n * NU))
    c = np.empty((n, NX))
    gamma[0, :, :NU] = b[0]
    c[0] = beq[0]
    for k in range(1, n):  # x_{k+1} = A_k x_k + B_k u_k + b_k
        gamma[k, :, : NU * k] = a[k] @ gamma[k - 1, :, : NU * k]
        gamma[k, :, NU * k : NU * (k + 1)] = b[k]
        c[k] = a[k] @ c[k - 1] + beq[k]
    g2 = gamma.reshape(n * NX, n * NU)
    c2 = c.ravel()
    wg = np.empty_like(g2)
    wg[: -NX] = const.w_stage * g2[: -NX]
    p_term2 = 2.0 * problem.p_terminal
    wg[-NX:] = p_term2 @ g2[-NX:]
    wc = np.empty_like(c2)
    wc[: -NX] = const.w_stage[:, 0] * c2[: -NX]
    wc[-NX:] = p_term2 @ c2[-NX:]
    h = const.p_uu + g2.T @ wg
    q = problem.q
    f = q[: layout.ix] + g2.T @ (q[layout.ix : layout.is_] + wc)
    return g2, c2, h, f


def _state_constant(problem: QPProblem, c: FloatArray, const: _Constant) -> float:
    """Return the full QP's objective at u = 0, s = 0 (x = c): ½ cᵀ W c + q_xᵀ c.

    The condensed objective plus this is ½zᵀPz + qᵀz of the full QP (P has no u–x coupling).
    """
    layout = problem.layout
    last = c.size - NX
    quad = (c[:last] @ (const.w_stage[:, 0] * c[:last])
            + c[last:] @ (2.0 * problem.p_terminal) @ c[last:])
    return float(0.5 * quad + problem.q[layout.ix : layout.is_] @ c)


class CondensedDaqpBackend:
    """Condensed inputs-only QP by DAQP, the full QP by a fallback backend when slacks are needed.

    ``MPCConfig(solver='condensed_daqp')``. ``fast_solves`` counts the QPs solved on the
    condensed path, ``fallback_solves`` those handed to the fallback.
    """

    name = "condensed_daqp"

    def __init__(self, fallback: QPBackend, settings: dict[str, Any] | None = None) -> None:
        """``fallback``: the backend of the full QP; ``settings``: DAQP keyword settings."""
        self.fallback = fallback
        self._settings = dict(settings or {})
        self._const: _Constant | None = None
        self._layout: QPLayout | None = None
        self.fast_solves = 0
        self.fallback_solves = 0

    @classmethod
    def from_config(cls, cfg: MPCConfig) -> CondensedDaqpBackend:
        """Return the backend with the exact PIQP backend as its fallback.

        Neither DAQP nor PIQP has a time limit: ``solver_time_limit_s`` must be None.
        """
        from pmpc_offboard.algorithm.qp_backends.piqp import PiqpBackend

        if cfg.solver_time_limit_s is not None:
            raise ConfigError("solver 'condensed_daqp' has no time limit: "
                              "solver_time_limit_s must be None (use solver='clarabel')")
        return cls(PiqpBackend.from_config(cfg), {"iter_limit": max(cfg.solver_max_iter, 1000)})

    def reset(self) -> None:
        """Reset the fallback (DAQP keeps no state between solves)."""
        self.fallback.reset()

    def load_constraints(self, layout: QPLayout, m_data: FloatArray) -> None:
        """Pass the preparation's constraint data on to the fallback."""
        self.fallback.load_constraints(layout, m_data)

    def solve(self, problem: QPProblem) -> QPSolution:
        """Solve the condensed QP, giving slacks to the soft rows that need them (see module)."""
        layout = problem.layout
        if self._layout is not layout:
            self._const = _Constant(problem)
            self._layout = layout
        const = self._const
        assert const is not None
        if not np.array_equal(problem.rhs[layout.n_eq :], layout.h):
            # inequality data other than the layout's bounds (the MPC never sends such a QP):
            # the condensed form reads its bounds from the layout, so the general path solves it
            self.fallback_solves += 1
            return self.fallback.solve(problem)
        n = layout.n
        gamma, c, h, f = condense(problem, const)
        ns = layout.n_soft
        cx = (c.reshape(n, NX) @ const.soft_c.T).ravel()  # (N·ns,) stage-major
        a_soft = np.einsum("ij,kjl->kil", const.soft_c,
                           gamma.reshape(n, NX, n * NU)).reshape(n * ns, n * NU)
        lo = np.tile(const.soft_lo, n) - cx
        hi = np.tile(const.soft_hi, n) - cx
        u_start = None if problem.z_guess is None else problem.z_guess[: layout.ix]
        slacked = np.zeros(n * ns, dtype=bool)
        if u_start is not None:  # rows the shifted plan violates start with a slack
            r = a_soft @ u_start
            slacked = (r > hi) | (r < lo)
        iterations = 0
        seeded = False
        for _ in range(_ROUNDS):
            res = self._solve_with_slacks(h, f, a_soft, lo, hi, slacked, u_start)
            if res is None:
                if seeded:
                    break
                # the limits cannot all hold: slack the rows the input-bounded optimum violates
                seeded = True
                box = self._solve_with_slacks(h, f, a_soft[:0], lo[:0], hi[:0],
                                              slacked[:0], None)
                if box is None:
                    break
                r = a_soft @ box[0]
                slacked |= (r > hi) | (r < lo)
                continue
            u, s_rows, lam, fval, iters = res
            iterations += iters
            over = ~slacked & (np.abs(lam) > _PENALTY_MARGIN * const.rho)
            if not over.any():
                self.fast_solves += 1
                x = gamma @ u + c
                slack = np.zeros(n * ns)
                slack[slacked] = s_rows
                z = np.concatenate([u, x, slack])
                return QPSolution(z, "Solved", True, iterations,
                                  fval + _state_constant(problem, c, const))
            slacked |= over
        self.fallback_solves += 1
        return self.fallback.solve(problem)

    def _solve_with_slacks(
        self, h: FloatArray, f: FloatArray, a_soft: FloatArray, lo: FloatArray, hi: FloatArray,
        slacked: NDArray[np.bool_], u_start: FloatArray | None,
    ) -> tuple[FloatArray, FloatArray, FloatArray, float, int] | None:
        """Solve with slack variables on the ``slacked`` rows; None if infeasible or failed.

        Returns (u, the slacks of the slacked rows, every soft row's multiplier (signed, the
        hard rows'; 0 on slacked rows), objective of the reduced QP, DAQP iterations).
        """
        import daqp

        const = self._const
        assert const is not None
        nu = h.shape[0]
        idx = np.flatnonzero(slacked)
        k = idx.size
        hard = np.flatnonzero(~slacked)
        h_aug = np.zeros((nu + k, nu + k))
        h_aug[:nu, :nu] = h
        h_aug[nu + np.arange(k), nu + np.arange(k)] = const.slack_curv[idx]
        f_aug = np.concatenate([f, const.rho[idx]])
        # rows: hard soft rows (two-sided), then per slacked row  a u − s ≤ hi  and  a u + s ≥ lo
        rows = [np.hstack([a_soft[hard], np.zeros((hard.size, k))])]
        up = [hi[hard]]
        dn = [lo[hard]]
        if k:
            eye = np.eye(k)
            rows += [np.hstack([a_soft[idx], -eye]), np.hstack([a_soft[idx], eye])]
            up += [hi[idx], np.full(k, _INF)]
            dn += [np.full(k, -_INF), lo[idx]]
        a_aug = np.vstack(rows)
        upper = np.concatenate([const.u_hi, np.full(k, _INF), *up])
        lower = np.concatenate([const.u_lo, np.zeros(k), *dn])
        kw = dict(self._settings)
        if u_start is not None:
            kw["primal_start"] = np.concatenate([u_start, np.zeros(k)])
        w, fval, flag, info = daqp.solve(h_aug, f_aug, a_aug, upper, lower, **kw)
        if flag != 1:
            return None
        w = np.asarray(w, dtype=float)
        lam = np.zeros(slacked.size)
        lam[hard] = np.asarray(info["lam"])[nu + k : nu + k + hard.size]
        return w[:nu], w[nu:], lam, float(fval), int(info["iterations"])
