"""The LTV-MPC's QP layout: its variables, cost pattern and constraint rows (paper eq. 19–25).

The QP is in z = [u_0..u_{N−1}, x_1..x_N, s_1..s_N] (scipy CSC built directly: the sparsity
pattern and a permutation into its data array are built once, per structural Jacobian sparsity,
and only the data arrays are refreshed per solve)::

    min  Σ_{k=1..N} e_kᵀ R e_k  +  Σ_{k=0..N−1} ‖(u_k − ū_k^trim)/σ‖²_Q + ‖(u_k − u_{k−1})/σ‖²_Q̇
         + ρ₁ Σ s + ρ₂ Σ s²
    s.t. x_{k+1} = f_k + A_k (x_k − x̄_k) + B_k (u_k − ū_k)          (linearised eq. 19)
         U_min ≤ u_k ≤ U_max                                         (23), hard
         v_min − s ≤ v_k ≤ v_max + s,  η̇_min − s ≤ η̇_k ≤ η̇_max + s   (24), (25), soft
         z_k + τ_f ẑ_k ≤ −h_floor + s                                 altitude floor, soft
         s ≥ 0

with e_k = x_k − S^d_k. The constraint matrix M = [A_eq; G] stacks the dynamics equalities and
the inequalities G z ≤ h; ``rhs = [b_eq; h]``.
"""

from __future__ import annotations

from typing import Final

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from pmpc_offboard.algorithm.layout import EULER_RATES, NU, NX, VEL
from pmpc_offboard.algorithm.mpc_config import MPCConfig

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int_]

#: Soft-constrained state components of every stage: velocity (24) and Euler rates (25), both
#: sides; with a floor, the altitude rows (upper side only) follow (``soft_rows``).
SOFT_INDICES: Final = np.r_[np.arange(NX)[VEL], np.arange(NX)[EULER_RATES]]
_DOWN: Final = 2
_V_DOWN: Final = 5


def soft_rows(cfg: MPCConfig) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Return the soft constraints lo ≤ C x ≤ hi of every stage: (C (ns, 12), lo, hi, ρ₁).

    Rows: velocity (24), Euler rates (25), then with ``altitude_floor_m`` set
    z + τ_f ẑ ≤ −h (NED down position and velocity).
    """
    c = np.zeros((SOFT_INDICES.size, NX))
    c[np.arange(SOFT_INDICES.size), SOFT_INDICES] = 1.0
    lo = np.r_[cfg.velocity_min_m_s, cfg.euler_rate_min_rad_s]
    hi = np.r_[cfg.velocity_max_m_s, cfg.euler_rate_max_rad_s]
    weight = np.full(SOFT_INDICES.size, cfg.slack_l1_weight)
    floor = cfg.altitude_floor_m
    if floor is not None:
        # one row, z + τ_f ẑ ≤ −h: the floor itself at rest, τ_f ẑ higher while descending (a
        # climbing state may be below the floor by τ_f |ẑ|: it is leaving it). One row rather
        # than the floor and its margin as two: each costs ~0.3 ms of solve time at N = 20
        row = np.eye(NX)[_DOWN].copy()
        row[_V_DOWN] = cfg.floor_time_margin_s
        c = np.vstack([c, row])
        lo = np.r_[lo, -np.inf]
        hi = np.r_[hi, -float(floor)]
        weight = np.r_[weight, cfg.altitude_slack_l1_weight]
    return c, lo, hi, weight


class QPLayout:
    """Fixed index layout and sparsity pattern of the QP for horizon N (built once)."""

    def __init__(self, cfg: MPCConfig) -> None:
        n = cfg.horizon
        self.n = n
        self.iu = 0
        self.ix = NU * n
        self.is_ = self.ix + NX * n
        #: soft constraints lo ≤ C x_k ≤ hi of every stage (``soft_rows``)
        self.soft_c, soft_lo, soft_hi, weight = soft_rows(cfg)
        ns = self.n_soft = int(self.soft_c.shape[0])
        self.nz = self.is_ + ns * n
        assert cfg.input_scale is not None and cfg.u_min is not None and cfg.u_max is not None
        sigma2 = np.asarray(cfg.input_scale) ** 2
        wq = np.asarray(cfg.input_weights) / sigma2
        wr = np.asarray(cfg.input_rate_weights) / sigma2
        self.wq, self.wr = wq, wr
        r = np.asarray(cfg.state_weights)
        self.r_stage = np.tile(r, (n, 1))
        #: diagonal terminal weight of 'scaled' (and the fallback of 'lqr')
        self.p_scaled = np.diag(r * cfg.terminal_weight_scale)

        # --- Hessian P (constant), upper triangle, of ½ zᵀ P z -----------------------------
        rows: list[IntArray] = []
        cols: list[IntArray] = []
        vals: list[FloatArray] = []
        # input block: Σ wq (u_k)² + Σ_{k≥0} wr (u_k − u_{k−1})², u_{−1} fixed
        diag_u = np.tile(wq + wr, n)
        diag_u[: NU * (n - 1)] += np.tile(wr, n - 1)
        iu_all = np.arange(NU * n)
        rows.append(iu_all)
        cols.append(iu_all)
        vals.append(2.0 * diag_u)
        if n > 1:
            a = np.arange(NU * (n - 1))
            rows.append(a)
            cols.append(a + NU)
            vals.append(-2.0 * np.tile(wr, n - 1))
        ix_all = self.ix + np.arange(NX * (n - 1))
        rows.append(ix_all)
        cols.append(ix_all)
        vals.append(2.0 * self.r_stage[:-1].ravel())
        is_all = self.is_ + np.arange(ns * n)
        rows.append(is_all)
        cols.append(is_all)
        vals.append(np.full(ns * n, 2.0 * cfg.slack_l2_weight))
        # terminal block on x_N: dense upper triangle, refreshed per solve
        self.tri_i, self.tri_j = np.triu_indices(NX)
        ix_n = self.ix + NX * (n - 1)
        rows.append(ix_n + self.tri_i)
        cols.append(ix_n + self.tri_j)
        self.p_const = np.concatenate(vals)
        p_rows = np.concatenate(rows)
        p_cols = np.concatenate(cols)
        marker = np.arange(1, p_rows.size + 1, dtype=float)
        p_mat = sp.csc_matrix((marker, (p_rows, p_cols)), shape=(self.nz, self.nz))
        p_mat.sort_indices()
        self.p_perm = np.rint(p_mat.data).astype(np.int64) - 1
        self.P = p_mat

        # --- inequalities G z ≤ h (constant) ------------------------------------------------
        gr: list[IntArray] = []
        gc: list[IntArray] = []
        gv: list[FloatArray] = []
        h: list[FloatArray] = []
        row = 0
        u_lo = np.asarray(cfg.u_min)
        u_hi = np.asarray(cfg.u_max)
        up = np.flatnonzero(np.isfinite(u_hi))
        dn = np.flatnonzero(np.isfinite(u_lo))
        for k in range(n):
            gr += [row + np.arange(up.size), row + up.size + np.arange(dn.size)]
            gc += [self.iu + NU * k + up, self.iu + NU * k + dn]
            gv += [np.ones(up.size), -np.ones(dn.size)]
            h += [u_hi[up], -u_lo[dn]]
            row += up.size + dn.size
        self.soft_lo, self.soft_hi = soft_lo, soft_hi
        hi_i = np.flatnonzero(np.isfinite(soft_hi))
        lo_i = np.flatnonzero(np.isfinite(soft_lo))
        c_row, c_col = np.nonzero(self.soft_c)
        c_val = self.soft_c[c_row, c_col]
        for k in range(n):
            cs = self.is_ + ns * k + np.arange(ns)
            # C x − s ≤ hi ; −C x − s ≤ −lo ; −s ≤ 0
            nh, nl = hi_i.size, lo_i.size
            for rows_i, sign, r0 in ((hi_i, 1.0, row), (lo_i, -1.0, row + nh)):
                pos = np.full(ns, -1)
                pos[rows_i] = np.arange(rows_i.size)
                use = pos[c_row] >= 0
                gr += [r0 + pos[c_row[use]], r0 + np.arange(rows_i.size)]
                gc += [self.ix + NX * k + c_col[use], cs[rows_i]]
                gv += [sign * c_val[use], -np.ones(rows_i.size)]
            gr.append(row + nh + nl + np.arange(ns))
            gc.append(cs)
            gv.append(-np.ones(ns))
            h += [soft_hi[hi_i], -soft_lo[lo_i], np.zeros(ns)]
            row += nh + nl + ns
        self.n_ineq = row
        self.g_rows = np.concatenate(gr)
        self.g_cols = np.concatenate(gc)
        self.g_vals = np.concatenate(gv)
        self.h = np.concatenate(h)
        self.n_eq = NX * n
        self.q_slack = np.tile(weight, n)
        self.u_lo, self.u_hi = u_lo, u_hi
        #: structural sparsity of the Jacobians used in the constraint pattern
        self.a_mask = np.ones((NX, NX), dtype=bool)
        self.b_mask = np.ones((NX, NU), dtype=bool)
        self.pattern_version = 0
        self._build_constraints()

    def _build_constraints(self) -> None:
        """Build the pattern of M = [A_eq; G] (equalities x_{k+1} − A_k x_k − B_k u_k = b_k)."""
        n = self.n
        a_i, a_j = np.nonzero(self.a_mask)
        b_i, b_j = np.nonzero(self.b_mask)
        self.a_flat = np.flatnonzero(self.a_mask.ravel())
        self.b_flat = np.flatnonzero(self.b_mask.ravel())
        er: list[IntArray] = []
        ec: list[IntArray] = []
        for k in range(n):  # +I on x_{k+1}
            er.append(NX * k + np.arange(NX))
            ec.append(self.ix + NX * k + np.arange(NX))
        for k in range(1, n):  # −A_k on x_k (masked entries, row-major)
            er.append(NX * k + a_i)
            ec.append(self.ix + NX * (k - 1) + a_j)
        for k in range(n):  # −B_k on u_k
            er.append(NX * k + b_i)
            ec.append(self.iu + NU * k + b_j)
        rows = np.concatenate([*er, self.n_eq + self.g_rows])
        cols = np.concatenate([*ec, self.g_cols])
        marker = np.arange(1, rows.size + 1, dtype=float)
        m = sp.csc_matrix((marker, (rows, cols)), shape=(self.n_eq + self.n_ineq, self.nz))
        m.sort_indices()
        #: CSC data position -> index into [ones (12N), −A_1..A_{N−1}, −B_0..B_{N−1}, G]
        self.m_perm = np.rint(m.data).astype(np.int64) - 1
        self.M = m
        self.pattern_version += 1

    def widen_pattern(self, a: FloatArray, b: FloatArray) -> bool:
        """Add Jacobian entries that are non-zero outside the current masks; True if changed."""
        a_nz = np.any(a[1:] != 0.0, axis=0) if a.shape[0] > 1 else np.zeros((NX, NX), bool)
        b_nz = np.any(b != 0.0, axis=0)
        new_a = self.a_mask | a_nz
        new_b = self.b_mask | b_nz
        if np.array_equal(new_a, self.a_mask) and np.array_equal(new_b, self.b_mask):
            return False
        self.a_mask, self.b_mask = new_a, new_b
        self._build_constraints()
        return True

    def set_pattern(self, a_mask: NDArray[np.bool_], b_mask: NDArray[np.bool_]) -> None:
        """Set the structural masks (a probe of the model) and rebuild the pattern."""
        if np.array_equal(a_mask, self.a_mask) and np.array_equal(b_mask, self.b_mask):
            return
        self.a_mask, self.b_mask = a_mask.copy(), b_mask.copy()
        self._build_constraints()

    def hessian_data(self, p_terminal: FloatArray) -> FloatArray:
        """Return the CSC data of the Hessian (upper triangle) with terminal weight (12, 12)."""
        raw = np.concatenate([self.p_const, 2.0 * p_terminal[self.tri_i, self.tri_j]])
        return np.asarray(raw[self.p_perm])

    def constraint_data(self, a: FloatArray, b: FloatArray) -> FloatArray:
        """Return the CSC data of M = [A_eq; G] for Jacobians A (N,12,12), B (N,12,4)."""
        n = self.n
        raw = np.concatenate(
            [
                np.ones(self.n_eq),
                -a[1:].reshape(n - 1, NX * NX)[:, self.a_flat].ravel(),
                -b.reshape(n, NX * NU)[:, self.b_flat].ravel(),
                self.g_vals,
            ]
        )
        return np.asarray(raw[self.m_perm])

