"""CasADi + IPOPT multiple-shooting nonlinear MPC: the benchmarks' baseline (what do-mpc users run).

Same problem as :class:`pmpc_offboard.algorithm.ltv_mpc.LinearTimeVaryingMPC` (paper
eq. 19–25, Alg. 2), but the model is not linearised: the nominal model's equations (eq. 1 for the
``torque`` interface, the PX4-like inner-loop models for ``attitude`` / ``rates``, see
``quadrotor.py``) are written symbolically in CasADi, integrated with the same RK4 (same
``dt_s`` and ``substeps``), and the nonlinear program is solved by IPOPT with exact Hessians.

Decision variables (multiple shooting) w = [u_0..u_{N−1}, x_1..x_N, s_1..s_N]::

    min  Σ_{k=1..N−1} e_kᵀ R e_k + e_Nᵀ P_N e_N
         + Σ_{k=0..N−1} wq (u_k − u_k^trim)² + wr (u_k − u_{k−1})²
         + ρ₁ Σ s + ρ₂ Σ s²                                           (20)–(21), as the LTV-MPC
    s.t. x_{k+1} = F_RK4(x_k, u_k)                                     (19), nonlinear, x_0 fixed
         U_min ≤ u_k ≤ U_max                                           (23), hard
         v_min − s ≤ v_k ≤ v_max + s,  η̇_min − s ≤ η̇_k ≤ η̇_max + s    (24), (25), soft, s ≥ 0

with exactly the weights, bounds and slack penalties of the ``MPCConfig`` (input weights divided
by σ²), the LTV-MPC's trim inputs, and its terminal weight P_N (``terminal_cost``: the LQ
cost-to-go or the scaled R, from ``LinearTimeVaryingMPC.terminal_weight``, passed in per solve).
Each solve is warm-started with the previous solution shifted by one step (primal and,
optionally, the multipliers).

CasADi is an optional dependency (the ``bench`` extra); it is imported when an NMPC is built.
The wall clock is read only through the injected ``time_fn`` (timings are data).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from typing import Any, Final

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pmpc_offboard.algorithm.layout import ANGLE_INDICES, EULER_RATES, NU, NX, VEL, YAW, Interface
from pmpc_offboard.algorithm.ltv_mpc import LinearTimeVaryingMPC
from pmpc_offboard.algorithm.mpc_config import MPCConfig
from pmpc_offboard.algorithm.mpc_result import MPCResult, MPCStatus
from pmpc_offboard.algorithm.quadrotor import (
    AttitudeLoopModel,
    NominalModel,
    RatesLoopModel,
    TorqueModel,
    nominal_model,
)
from pmpc_offboard.errors import ConfigError, InputError, PmpcError

FloatArray = NDArray[np.float64]

_LOG = logging.getLogger(__name__)

_NSOFT: Final = 6
_SOFT_INDICES: Final = np.r_[np.arange(NX)[VEL], np.arange(NX)[EULER_RATES]]
_ANGLES: Final = np.array(ANGLE_INDICES)
#: IPOPT return statuses whose iterate is used (the rest fall back like a failed QP).
_ACCEPTED: Final = frozenset({"Solve_Succeeded", "Solved_To_Acceptable_Level"})
_INSTALL_HINT: Final = "pip install -e '.[bench]'"


def import_casadi() -> Any:
    """Return the ``casadi`` module, or raise PmpcError naming the extra that provides it."""
    try:
        import casadi
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise PmpcError(f"the CasADi NMPC needs casadi: {_INSTALL_HINT}") from exc
    return casadi


def casadi_rhs(model: NominalModel) -> Any:
    """Return a CasADi ``Function`` f(x (12), u (4)) -> dS/dt (12) of a nominal model.

    Symbolic copy of ``quadrotor._RK4Model.derivative``: translation is eq. (1) in NED/FRD
    (``ẍ = −(U1/m) R e_3 + g e_3``); rotation per interface (eq. 1 torques, the 2nd-order
    attitude loop with wrapped yaw error, or the 1st-order rate loop through W(φ, θ)).
    """
    ca = import_casadi()
    p = model.params
    x = ca.SX.sym("x", NX)
    u = ca.SX.sym("u", NU)
    phi, th, psi = x[6], x[7], x[8]
    cf, sf = ca.cos(phi), ca.sin(phi)
    ct, st = ca.cos(th), ca.sin(th)
    cp, sp = ca.cos(psi), ca.sin(psi)
    r3 = ca.vertcat(cf * st * cp + sf * sp, cf * st * sp - sf * cp, cf * ct)
    if isinstance(model, TorqueModel):
        thrust = u[0]
    else:
        thrust = p.thrust_min_n + u[0] * (p.thrust_max_n - p.thrust_min_n)
    acc_lin = -(thrust / p.mass_kg) * r3 + ca.vertcat(0.0, 0.0, p.gravity_m_s2)
    rates = x[9:12]
    if isinstance(model, TorqueModel):
        ix, iy, iz = p.inertia_kg_m2
        lever = p.arm_length_m
        rot = ca.vertcat(
            x[10] * x[11] * (iy - iz) / ix + lever * u[1] / ix,
            x[9] * x[11] * (iz - ix) / iy + lever * u[2] / iy,
            x[9] * x[10] * (ix - iy) / iz + u[3] / iz,
        )
    elif isinstance(model, AttitudeLoopModel):
        wn = [p.attitude_natural_freq_rad_s] * 2 + [p.yaw_natural_freq_rad_s]
        zeta = [p.attitude_damping] * 2 + [p.yaw_damping]
        err = u[1:4] - x[6:9]
        # the numeric model wraps the yaw error to [−π, π); atan2(sin, cos) is the smooth form
        err_yaw = ca.atan2(ca.sin(err[2]), ca.cos(err[2]))
        err = ca.vertcat(err[0], err[1], err_yaw)
        rot = ca.vertcat(*[wn[i] ** 2 * err[i] - 2.0 * zeta[i] * wn[i] * rates[i]
                           for i in range(3)])
    elif isinstance(model, RatesLoopModel):
        inv_tau = [1.0 / p.rate_time_constant_s] * 2 + [1.0 / p.yaw_rate_time_constant_s]
        tt = st / ct
        w = ca.vertcat(
            ca.horzcat(1.0, sf * tt, cf * tt),
            ca.horzcat(0.0, cf, -sf),
            ca.horzcat(0.0, sf / ct, cf / ct),
        )
        target = ca.mtimes(w, u[1:4])
        rot = ca.vertcat(*[inv_tau[i] * (target[i] - rates[i]) for i in range(3)])
    else:
        raise ConfigError(f"model must be a nominal model, got {type(model).__name__}")
    xdot = ca.vertcat(x[3:6], acc_lin, rates, rot)
    return ca.Function("rhs", [x, u], [xdot], ["x", "u"], ["xdot"])


def casadi_step(model: NominalModel) -> Any:
    """Return a CasADi ``Function`` F(x, u) -> S_{k+1}: RK4 over ``dt_s``, ``substeps`` (eq. 19)."""
    ca = import_casadi()
    rhs = casadi_rhs(model)
    x = ca.SX.sym("x", NX)
    u = ca.SX.sym("u", NU)
    h = model.dt_s / model.substeps
    xk = x
    for _ in range(model.substeps):
        k1 = rhs(xk, u)
        k2 = rhs(xk + 0.5 * h * k1, u)
        k3 = rhs(xk + 0.5 * h * k2, u)
        k4 = rhs(xk + h * k3, u)
        xk = xk + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return ca.Function("F", [x, u], [xk], ["x", "u"], ["x_next"])


class CasadiNMPC:
    """Multiple-shooting NMPC with CasADi + IPOPT on a nominal model (module docstring).

    ``solve`` has the LTV-MPC's contract (``MPCResult``, fallbacks as values) without the
    ``model`` argument: the model is fixed symbolically at construction. Not thread-safe.
    """

    def __init__(
        self,
        config: MPCConfig | None = None,
        model: NominalModel | None = None,
        *,
        max_iter: int = 100,
        tol: float = 1e-6,
        warm_start_multipliers: bool = True,
        time_fn: Callable[[], float] = time.perf_counter,
    ) -> None:
        """Build the NLP of ``config`` (horizon, weights, bounds) on ``model`` (default nominal)."""
        ca = import_casadi()
        self.config = config if config is not None else MPCConfig()
        cfg = self.config
        self.model: NominalModel = (
            model if model is not None else nominal_model(cfg.interface)
        )
        if Interface(self.model.interface) is not cfg.interface:
            raise ConfigError(
                f"model.interface {self.model.interface!r} does not match the config's "
                f"{cfg.interface.value!r}"
            )
        if not (isinstance(max_iter, int) and max_iter >= 1):
            raise ConfigError(f"max_iter must be an integer >= 1, got {max_iter!r}")
        if not (math.isfinite(tol) and 0.0 < tol < 1.0):
            raise ConfigError(f"tol must be in (0, 1), got {tol!r}")
        self._time_fn = time_fn
        self._warm_mult = bool(warm_start_multipliers)
        n = cfg.horizon
        self.n = n
        self._iu, self._ix, self._is = 0, NU * n, NU * n + NX * n
        self._nw = self._is + _NSOFT * n
        assert cfg.input_scale is not None and cfg.u_min is not None and cfg.u_max is not None
        sigma2 = np.asarray(cfg.input_scale) ** 2
        wq = np.asarray(cfg.input_weights) / sigma2
        wr = np.asarray(cfg.input_rate_weights) / sigma2
        r_stage = np.tile(np.asarray(cfg.state_weights), (n, 1))
        # the terminal weight is the LTV-MPC's own (same cost); only its method is used
        self._terminal_src = LinearTimeVaryingMPC(cfg)
        self._u_lo = np.asarray(cfg.u_min, dtype=float)
        self._u_hi = np.asarray(cfg.u_max, dtype=float)
        self._soft_lo = np.r_[cfg.velocity_min_m_s, cfg.euler_rate_min_rad_s]
        self._soft_hi = np.r_[cfg.velocity_max_m_s, cfg.euler_rate_max_rad_s]

        step = casadi_step(self.model)
        w = ca.SX.sym("w", self._nw)
        o_ref, o_trim, o_first = NX, NX + NX * n, NX + NX * n + NU * n
        o_term = o_first + NU
        par = ca.SX.sym("p", o_term + NX * NX)
        x0 = par[:NX]
        refs = ca.reshape(par[o_ref:o_trim], NX, n)
        u_trim = ca.reshape(par[o_trim:o_first], NU, n)
        u_first = par[o_first:o_term]
        p_term = ca.reshape(par[o_term:], NX, NX)
        us = ca.reshape(w[: self._ix], NU, n)
        xs = ca.reshape(w[self._ix : self._is], NX, n)
        ss = ca.reshape(w[self._is :], _NSOFT, n)
        cost = 0
        g_dyn = []
        g_soft = []
        x_prev = x0
        u_prev = u_first
        for k in range(n):
            uk, xk, sk = us[:, k], xs[:, k], ss[:, k]
            g_dyn.append(xk - step(x_prev, uk))
            e = xk - refs[:, k]
            if k < n - 1:
                cost += ca.dot(ca.DM(r_stage[k]), e * e)
            else:
                cost += ca.dot(e, ca.mtimes(p_term, e))
            du = uk - u_trim[:, k]
            cost += ca.dot(ca.DM(wq), du * du)
            dr = uk - u_prev
            cost += ca.dot(ca.DM(wr), dr * dr)
            cost += cfg.slack_l1_weight * ca.sum1(sk) + cfg.slack_l2_weight * ca.dot(sk, sk)
            soft = xk[[int(i) for i in _SOFT_INDICES]]
            g_soft.append(soft - sk)  # ≤ hi
            g_soft.append(soft + sk)  # ≥ lo
            x_prev, u_prev = xk, uk
        g = ca.vertcat(*g_dyn, *g_soft)
        opts = {
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "print_time": False,
            "ipopt.max_iter": max_iter,
            "ipopt.tol": tol,
        }
        if self._warm_mult:
            opts["ipopt.warm_start_init_point"] = "yes"
            opts["ipopt.warm_start_bound_push"] = 1e-6
            opts["ipopt.warm_start_mult_bound_push"] = 1e-6
            opts["ipopt.mu_init"] = 1e-4
        self._solver = ca.nlpsol("nmpc", "ipopt", {"x": w, "p": par, "f": cost, "g": g}, opts)
        # bounds on w and g (fixed)
        lbw = np.full(self._nw, -np.inf)
        ubw = np.full(self._nw, np.inf)
        lbw[: self._ix] = np.tile(self._u_lo, n)
        ubw[: self._ix] = np.tile(self._u_hi, n)
        lbw[self._is :] = 0.0
        self._lbw, self._ubw = lbw, ubw
        ng = NX * n + 2 * _NSOFT * n
        lbg = np.zeros(ng)
        ubg = np.zeros(ng)
        for k in range(n):
            r0 = NX * n + 2 * _NSOFT * k
            lbg[r0 : r0 + _NSOFT] = -np.inf
            ubg[r0 : r0 + _NSOFT] = self._soft_hi
            lbg[r0 + _NSOFT : r0 + 2 * _NSOFT] = self._soft_lo
            ubg[r0 + _NSOFT : r0 + 2 * _NSOFT] = np.inf
        self._lbg, self._ubg = lbg, ubg
        self._ng = ng
        self._w_prev: FloatArray | None = None
        self._lam_x: FloatArray | None = None
        self._lam_g: FloatArray | None = None
        self._plan_age = 0

    @property
    def horizon(self) -> int:
        """Return the horizon N."""
        return self.n

    def reset(self) -> None:
        """Forget the warm start (next solve starts from the trim input and its rollout)."""
        self._w_prev = None
        self._lam_x = None
        self._lam_g = None
        self._plan_age = 0

    def _validate(
        self, x0: ArrayLike, x_ref: ArrayLike, u_prev: ArrayLike | None
    ) -> tuple[FloatArray, FloatArray, FloatArray | None]:
        n = self.n
        x = np.asarray(x0, dtype=float)
        if x.shape != (NX,) or not np.all(np.isfinite(x)):
            raise InputError(f"x0 must be finite with shape ({NX},), got shape {x.shape}")
        ref = np.asarray(x_ref, dtype=float)
        if ref.shape == (n + 1, NX):
            ref = ref[1:]
        if ref.shape != (n, NX) or not np.all(np.isfinite(ref)):
            raise InputError(f"x_ref must be finite with shape ({n}, {NX}), got {ref.shape}")
        up: FloatArray | None = None
        if u_prev is not None:
            up = np.asarray(u_prev, dtype=float)
            if up.shape != (NU,) or not np.all(np.isfinite(up)):
                raise InputError(f"u_prev must be finite with shape ({NU},), got {up.shape}")
        return x, ref, up

    def _trim(self, x: FloatArray) -> FloatArray:
        return np.clip(np.asarray(self.model.trim_input(x), dtype=float), self._u_lo, self._u_hi)

    def _guess(self, x: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Return the initial guess (u (N,4), x (N,12), s (N,6)): the shifted plan, else trim."""
        n = self.n
        if self._w_prev is not None and self._plan_age < n - 1:
            s = self._plan_age + 1
            w = self._w_prev
            u = w[: self._ix].reshape(n, NU)
            xs = w[self._ix : self._is].reshape(n, NX)
            sl = w[self._is :].reshape(n, _NSOFT)
            u_g = np.vstack([u[s:], np.repeat(u[-1:], s, axis=0)])
            x_g = np.vstack([xs[s:], np.repeat(xs[-1:], s, axis=0)])
            s_g = np.vstack([sl[s:], np.repeat(sl[-1:], s, axis=0)])
            d = x_g[:, _ANGLES] - x[_ANGLES]
            x_g[:, _ANGLES] = x[_ANGLES] + (d + np.pi) % (2.0 * np.pi) - np.pi
            if self.config.interface is Interface.ATTITUDE:
                du = u_g[:, 3] - x[YAW]
                u_g[:, 3] = x[YAW] + (du + np.pi) % (2.0 * np.pi) - np.pi
            return u_g, x_g, s_g
        u_t = self._trim(x)
        xs_list = []
        xk = x
        for _ in range(n):
            xk = np.asarray(self.model.predict(xk, u_t), dtype=float)
            xs_list.append(xk)
        return np.tile(u_t, (n, 1)), np.asarray(xs_list), np.zeros((n, _NSOFT))

    def _shift_multipliers(self, lam: FloatArray, blocks: list[tuple[int, int, int]]) -> FloatArray:
        """Return multipliers shifted by one stage within each (offset, width, N) block."""
        out = lam.copy()
        for off, width, n in blocks:
            seg = lam[off : off + width * n].reshape(n, width)
            out[off : off + width * n] = np.vstack([seg[1:], seg[-1:]]).ravel()
        return out

    def solve(
        self, x0: ArrayLike, x_ref: ArrayLike, u_prev: ArrayLike | None = None
    ) -> MPCResult:
        """Return the NMPC step for measured state x0 (12,) and targets x_ref (N or N+1, 12).

        Same meaning of the arguments as ``LinearTimeVaryingMPC.solve``; ``linearize_time_s`` is
        0 (there is no linearisation) and ``solve_time_s`` is the IPOPT call. Raises InputError
        on bad input; IPOPT failure gives the shifted previous plan or the hover input.
        """
        t_start = self._time_fn()
        x, ref, up = self._validate(x0, x_ref, u_prev)
        n = self.n
        u_g, x_g, s_g = self._guess(x)
        # targets' angles wrapped about the guess (the LTV-MPC wraps about its linearisation)
        ref_adj = ref.copy()
        d = ref[:, _ANGLES] - x_g[:, _ANGLES]
        ref_adj[:, _ANGLES] = x_g[:, _ANGLES] + (d + np.pi) % (2.0 * np.pi) - np.pi
        # trim as the LTV-MPC: level hover at S^d_0, the attitude yaw set-point following S^d_k
        u_trim = np.tile(np.asarray(self.model.trim_input(ref_adj[0]), dtype=float), (n, 1))
        if self.config.interface is Interface.ATTITUDE:
            u_trim[:, 3] += ref_adj[:, YAW] - ref_adj[0, YAW]
        p_term = self._terminal_src.terminal_weight(self.model, float(ref[-1, YAW]))
        u_first = up if up is not None else u_g[0]
        par = np.concatenate([x, ref_adj.ravel(), u_trim.ravel(), u_first,
                              np.asarray(p_term, dtype=float).ravel(order="F")])
        w0 = np.concatenate([u_g.ravel(), x_g.ravel(), s_g.ravel()])
        args: dict[str, Any] = {
            "x0": w0, "p": par, "lbx": self._lbw, "ubx": self._ubw,
            "lbg": self._lbg, "ubg": self._ubg,
        }
        if self._warm_mult and self._lam_x is not None and self._lam_g is not None:
            args["lam_x0"] = self._shift_multipliers(
                self._lam_x, [(0, NU, n), (self._ix, NX, n), (self._is, _NSOFT, n)])
            args["lam_g0"] = self._shift_multipliers(
                self._lam_g, [(0, NX, n), (NX * n, 2 * _NSOFT, n)])
        t1 = self._time_fn()
        try:
            sol = self._solver(**args)
            stats = self._solver.stats()
        except Exception as exc:  # IPOPT trouble is an outcome, not a crash
            _LOG.warning("IPOPT raised %s: %s", type(exc).__name__, exc)
            sol, stats = None, {"return_status": f"error: {type(exc).__name__}"}
        t2 = self._time_fn()
        status = str(stats.get("return_status", ""))
        iters = int(stats.get("iter_count", 0))
        if sol is not None and status in _ACCEPTED:
            w = np.asarray(sol["x"], dtype=float).ravel()
            if np.all(np.isfinite(w)):
                self._w_prev = w
                self._lam_x = np.asarray(sol["lam_x"], dtype=float).ravel()
                self._lam_g = np.asarray(sol["lam_g"], dtype=float).ravel()
                self._plan_age = 0
                u_plan = np.clip(w[: self._ix].reshape(n, NU), self._u_lo, self._u_hi)
                x_plan = np.vstack([x[None], w[self._ix : self._is].reshape(n, NX)])
                soft = x_plan[1:, _SOFT_INDICES]
                over = np.maximum(np.maximum(soft - self._soft_hi, self._soft_lo - soft), 0.0)
                return MPCResult(
                    u0=u_plan[0].copy(),
                    status=MPCStatus.SOLVED,
                    u_plan=u_plan,
                    x_plan=x_plan,
                    linearize_time_s=0.0,
                    solve_time_s=t2 - t1,
                    total_time_s=self._time_fn() - t_start,
                    constraint_violation={
                        "velocity_m_s": float(over[:, :3].max()),
                        "euler_rate_rad_s": float(over[:, 3:].max()),
                        "velocity_first_m_s": float(over[0, :3].max()),
                        "euler_rate_first_rad_s": float(over[0, 3:].max()),
                        "input_bound": 0.0,
                    },
                    iterations=1,
                    solver_status=status,
                    solver_iterations=iters,
                    cost=float(sol["f"]),
                )
        return self._fallback(x, t_start, t2 - t1, status, iters)

    def _fallback(
        self, x: FloatArray, t_start: float, solve_s: float, status: str, iters: int
    ) -> MPCResult:
        n = self.n
        if self._w_prev is not None and self._plan_age < n - 1:
            self._plan_age += 1
            s = self._plan_age
            u = np.clip(self._w_prev[: self._ix].reshape(n, NU), self._u_lo, self._u_hi)
            xs = self._w_prev[self._ix : self._is].reshape(n, NX)
            u_plan = np.vstack([u[s:], np.repeat(u[-1:], s, axis=0)])
            x_plan = np.vstack([x[None], xs[s:], np.repeat(xs[-1:], s, axis=0)])
            mstatus = MPCStatus.FALLBACK_PREVIOUS
        else:
            self.reset()
            u_plan = np.tile(self._trim(x), (n, 1))
            x_plan = np.tile(x, (n + 1, 1))
            mstatus = MPCStatus.FALLBACK_HOVER
        _LOG.warning("NMPC fallback %s (%s)", mstatus.value, status)
        return MPCResult(
            u0=u_plan[0].copy(),
            status=mstatus,
            u_plan=u_plan,
            x_plan=x_plan,
            linearize_time_s=0.0,
            solve_time_s=solve_s,
            total_time_s=self._time_fn() - t_start,
            constraint_violation={},
            iterations=1,
            solver_status=status,
            solver_iterations=iters,
        )
