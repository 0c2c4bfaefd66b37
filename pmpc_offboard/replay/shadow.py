"""Replay ``shadow`` mode: what the MPC would have commanded on the logged states.

At every ``stride``-th tick of each airborne segment the MPC of Alg. 2 (eq. (19)–(25),
``LinearTimeVaryingMPC``) is solved from the logged state S_k against a reference built from the
log's own position setpoints over the next N ticks (or from a given ``Reference``), with a model
(the nominal of eq. (1), calibrated to the log's hover thrust, or a learned one), and its first
input is compared with the input the vehicle was really given at that tick.

The reference S^d: position = the logged position setpoint, velocity = its time derivative,
yaw = the logged yaw setpoint (else the logged yaw), roll/pitch and rates 0. The paper's velocity
box (±1 m/s, eq. (24)) is widened to the fastest logged speed + 1 m/s so the comparison is about
tracking, not about a constraint the pilot never flew under.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from pmpc_offboard.algorithm.layout import NX, POS, VEL, YAW, Interface
from pmpc_offboard.algorithm.predictive_control import LinearTimeVaryingMPC, MPCConfig
from pmpc_offboard.algorithm.quadrotor import QuadrotorParams, nominal_model
from pmpc_offboard.algorithm.references import Reference
from pmpc_offboard.errors import ConfigError, LogFormatError
from pmpc_offboard.replay.fit import calibrated_params
from pmpc_offboard.replay.timeseries import MODE_SHADOW, FlightSeries

_LOG = logging.getLogger(__name__)


@dataclass(frozen=True)
class ShadowConfig:
    """Shadow-mode parameters: ``stride`` ticks between MPC solves, the MPC's configuration."""

    stride: int = 5
    mpc: MPCConfig = field(default_factory=MPCConfig)
    nominal_params: QuadrotorParams = field(default_factory=QuadrotorParams)
    widen_velocity_bounds: bool = True

    def __post_init__(self) -> None:
        if isinstance(self.stride, bool) or not isinstance(self.stride, int) or self.stride <= 0:
            raise ConfigError(
                f"ShadowConfig.stride must be a positive integer, got {self.stride!r}"
            )


@dataclass(frozen=True)
class ShadowResult:
    """Shadow comparison: summary and per-solve rows (t, u_mpc (4), u_logged (4), status)."""

    summary: dict[str, Any]
    t_s: np.ndarray
    u_mpc: np.ndarray
    u_logged: np.ndarray
    status: tuple[str, ...]


def log_reference(series: FlightSeries, idx: np.ndarray) -> np.ndarray:
    """Return S^d (len(idx), 12) from the log's setpoints at grid indices ``idx``."""
    ref = np.zeros((idx.size, NX))
    p = series.pos_sp_ned_m[idx]
    ref[:, POS] = p
    dp = np.gradient(series.pos_sp_ned_m, series.dt_s, axis=0)[idx]
    ref[:, VEL] = np.nan_to_num(dp)
    yaw = series.yaw_sp_rad[idx]
    ref[:, YAW] = np.where(np.isfinite(yaw), yaw, series.state[idx, YAW])
    return ref


def replay_shadow(
    series: FlightSeries,
    cfg: ShadowConfig | None = None,
    model: Any | None = None,
    reference: Reference | None = None,
) -> ShadowResult:
    """Return the shadow comparison of a flight (see the module docstring).

    Raises ``LogFormatError`` if the log has no airborne state, or neither position setpoints
    nor a given ``reference``.
    """
    cfg = cfg or ShadowConfig()
    series.require(MODE_SHADOW)
    iface = Interface(cfg.mpc.interface)
    if iface not in (Interface.ATTITUDE, Interface.RATES):
        raise ConfigError("shadow mode compares attitude or rates commands, not torque")
    inside = series.segment_id >= 0
    has_sp = bool(np.isfinite(series.pos_sp_ned_m[inside]).all(axis=1).any())
    if reference is None and not has_sp:
        raise LogFormatError(
            f"{series.source}: shadow mode needs a reference: the log has no position setpoints"
            " (give a trajectory instead); modes still possible: "
            + ", ".join(m for m in series.available_modes if m != MODE_SHADOW)
        )
    mpc_cfg = cfg.mpc
    if cfg.widen_velocity_bounds:
        vmax = float(np.nanmax(np.abs(series.state[inside][:, VEL]))) + 1.0
        vmax = max(vmax, max(mpc_cfg.velocity_max_m_s))
        mpc_cfg = replace(mpc_cfg, velocity_min_m_s=(-vmax,) * 3, velocity_max_m_s=(vmax,) * 3)
    if model is None:
        model = nominal_model(iface, calibrated_params(series, cfg.nominal_params), series.dt_s)
    mpc = LinearTimeVaryingMPC(mpc_cfg)
    n_h = mpc_cfg.horizon
    u_log_all = series.u if iface is Interface.ATTITUDE else series.u_rates
    ts: list[float] = []
    u_mpc: list[np.ndarray] = []
    u_log: list[np.ndarray] = []
    status: list[str] = []
    solve_ms: list[float] = []
    for seg in series.segments():
        mpc.reset()
        u_prev: np.ndarray | None = None
        for k in range(seg.start, seg.stop - n_h, cfg.stride):
            idx = np.arange(k + 1, k + n_h + 1)
            if reference is not None:
                x_ref = np.asarray(reference.target_states(series.t_s[idx]), dtype=float)
            else:
                if not np.isfinite(series.pos_sp_ned_m[idx]).all():
                    continue
                x_ref = log_reference(series, idx)
            res = mpc.solve(series.state[k], x_ref, model, u_prev)
            u_prev = res.u0
            ts.append(float(series.t_s[k]))
            u_mpc.append(np.asarray(res.u0, dtype=float))
            u_log.append(np.asarray(u_log_all[k], dtype=float))
            status.append(str(res.status))
            solve_ms.append(1e3 * res.total_time_s)
    if not ts:
        raise LogFormatError(f"{series.source}: shadow mode: no tick with a full reference window")
    um = np.asarray(u_mpc)
    ul = np.asarray(u_log)
    diff = um - ul
    if iface is Interface.ATTITUDE:
        diff[:, 3] = (diff[:, 3] + math.pi) % (2 * math.pi) - math.pi
    ok = np.isfinite(diff).all(axis=1)
    names = ("thrust_norm", "roll_sp_rad", "pitch_sp_rad", "yaw_sp_rad")
    if iface is Interface.RATES:
        names = ("thrust_norm", "p_sp_rad_s", "q_sp_rad_s", "r_sp_rad_s")
    rmse = {n: float(np.sqrt(np.mean(diff[ok, i] ** 2))) if ok.any() else math.nan
            for i, n in enumerate(names)}  # fmt: skip
    counts: dict[str, int] = {}
    for st in status:
        counts[st] = counts.get(st, 0) + 1
    summary = {
        "mode": MODE_SHADOW,
        "log": series.source,
        "interface": iface.value,
        "reference": "log setpoints" if reference is None else type(reference).__name__,
        "solves": len(ts),
        "compared": int(ok.sum()),
        "command_rmse": rmse,
        "mpc_status": counts,
        "solve_ms_p50": float(np.percentile(solve_ms, 50)),
        "solve_ms_max": float(np.max(solve_ms)),
        "segments": len(series.segment_list),
        "frames_skipped": series.frames_skipped,
    }
    return ShadowResult(summary, np.asarray(ts), um, ul, tuple(status))
