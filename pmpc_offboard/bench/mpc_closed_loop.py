"""A closed-loop timing run of the LTV-MPC on its own prediction model (``tools/bench_mpc.py``).

The plant is the prediction model itself, so the run measures the MPC step (linearise, build,
solve) along the helix (eq. 27) with nothing else in the loop.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from pmpc_offboard.algorithm.layout import NX
from pmpc_offboard.algorithm.ltv_mpc import LinearTimeVaryingMPC
from pmpc_offboard.algorithm.mpc_config import MPCConfig
from pmpc_offboard.algorithm.mpc_result import MPCStatus
from pmpc_offboard.algorithm.qp_layout import SOFT_INDICES
from pmpc_offboard.algorithm.quadrotor import DiscreteModel, nominal_model
from pmpc_offboard.algorithm.references import Helix
from pmpc_offboard.errors import ConfigError

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class BenchmarkReport:
    """Timing and tracking figures of a closed-loop run of the MPC on a model (milliseconds)."""

    steps: int
    horizon: int
    interface: str
    total_ms_p50: float
    total_ms_p99: float
    linearize_ms_p50: float
    linearize_ms_p99: float
    solve_ms_p50: float
    solve_ms_p99: float
    #: fraction of steps with status SOLVED
    solved_fraction: float
    #: [m] RMS position error over the second half of the run
    position_rms_m: float
    #: [m/s] largest velocity excess over (24) of the flown trajectory
    velocity_excess_m_s: float
    #: [rad/s] largest Euler-rate excess over (25) of the flown trajectory
    euler_rate_excess_rad_s: float
    #: QP backend (``MPCConfig.solver``)
    solver: str = "clarabel"
    #: the real-time iteration ran: each step was prepared after the previous one, so
    #: ``total_ms_*`` are the feedback phase (completion + solve) of the prepared steps
    real_time_iteration: bool = False
    #: fraction of steps that used their preparation
    prepared_fraction: float = 0.0
    #: [ms] the preparation phase (off the tick: after the setpoint went out)
    preparation_ms_p50: float = math.nan
    preparation_ms_p99: float = math.nan


def benchmark_closed_loop(
    config: MPCConfig | None = None,
    *,
    steps: int = 500,
    start_offset_ned_m: tuple[float, float, float] = (2.0, 0.0, 0.0),
    model: DiscreteModel | None = None,
    time_fn: Callable[[], float] = time.perf_counter,
    real_time_iteration: bool = False,
) -> BenchmarkReport:
    """Return p50/p99 step timings of the MPC flying the helix (eq. 27) on a model in closed loop.

    The plant is the prediction model itself (nominal by default), started at rest
    ``start_offset_ned_m`` away from the helix's first point. With ``real_time_iteration``
    each step is prepared (``prepare_next`` from the predicted state) after the previous one,
    as the daemon does, and the step times are the feedback phase (Alg. 2 steps 5–6).
    ``tools/bench_mpc.py`` wraps this.
    """
    cfg = config if config is not None else MPCConfig()
    if not (isinstance(steps, int) and steps >= 2):
        raise ConfigError(f"steps must be an integer >= 2, got {steps!r}")
    mdl = model if model is not None else nominal_model(cfg.interface)
    ref = Helix()
    mpc = LinearTimeVaryingMPC(cfg, time_fn=time_fn)
    n = cfg.horizon
    x = np.zeros(NX)
    x[:3] = ref.target_states([0.0])[0, :3] + np.asarray(start_offset_ned_m, dtype=float)
    u_prev: FloatArray | None = None
    tot, lin, sol, err, prep = [], [], [], [], []
    solved = 0
    prepared = 0
    v_exc = 0.0
    r_exc = 0.0
    soft_lo = np.r_[cfg.velocity_min_m_s, cfg.euler_rate_min_rad_s]
    soft_hi = np.r_[cfg.velocity_max_m_s, cfg.euler_rate_max_rad_s]
    for k in range(steps):
        t_s = k * mdl.dt_s
        targets = ref.target_states(t_s + mdl.dt_s * np.arange(1, n + 1))
        res = mpc.solve(x, targets, mdl, u_prev)
        prepared += res.prepared
        if res.prepared:
            prep.append(res.preparation_time_s)
        tot.append(res.total_time_s)
        lin.append(res.linearize_time_s)
        sol.append(res.solve_time_s)
        solved += res.status is MPCStatus.SOLVED
        u_prev = res.u0
        x = np.asarray(mdl.predict(x[None], res.u0[None]), dtype=float)[0]
        x_pred = mpc.predicted_state()
        if real_time_iteration and x_pred is not None:
            mpc.prepare_next(x_pred, mdl)
        over = np.maximum(np.maximum(x[SOFT_INDICES] - soft_hi, soft_lo - x[SOFT_INDICES]), 0.0)
        v_exc = max(v_exc, float(over[:3].max()))
        r_exc = max(r_exc, float(over[3:].max()))
        if k >= steps // 2:
            err.append(float(np.sum((x[:3] - ref.target_states([t_s + mdl.dt_s])[0, :3]) ** 2)))

    def pct(v: list[float], q: float) -> float:
        return float(np.percentile(np.asarray(v) * 1e3, q)) if v else math.nan

    return BenchmarkReport(
        steps=steps,
        horizon=n,
        interface=cfg.interface.value,
        total_ms_p50=pct(tot, 50),
        total_ms_p99=pct(tot, 99),
        linearize_ms_p50=pct(lin, 50),
        linearize_ms_p99=pct(lin, 99),
        solve_ms_p50=pct(sol, 50),
        solve_ms_p99=pct(sol, 99),
        solved_fraction=solved / steps,
        position_rms_m=math.sqrt(float(np.mean(err))),
        velocity_excess_m_s=v_exc,
        euler_rate_excess_rad_s=r_exc,
        solver=cfg.solver,
        real_time_iteration=real_time_iteration,
        prepared_fraction=prepared / steps,
        preparation_ms_p50=pct(prep, 50),
        preparation_ms_p99=pct(prep, 99),
    )
