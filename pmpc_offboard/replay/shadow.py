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

With a given trajectory (``TrajectorySpec``, e.g. the helix of eq. (27)) instead of the log's
setpoints, the trajectory is laid over the log by :func:`align_trajectory`: trajectory time 0 is
the first instant the vehicle is in OFFBOARD inside an airborne segment (logs that record the
flight mode: PX4 ULog ``vehicle_status.nav_state``, a PX4 tlog's HEARTBEAT, our controller
log), else the start of the first airborne segment, unless ``t0_s`` is given; ``anchor="start"``
translates the trajectory so that its start is the logged position at that instant,
``"origin"`` keeps it where ``fly`` flies it (in the log's NED frame). Only ticks at or after
trajectory time 0 are solved.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pmpc_offboard.algorithm.layout import NX, POS, VEL, YAW, Interface
from pmpc_offboard.algorithm.ltv_mpc import LinearTimeVaryingMPC
from pmpc_offboard.algorithm.mpc_config import MPCConfig
from pmpc_offboard.algorithm.quadrotor import QuadrotorParams, nominal_model
from pmpc_offboard.algorithm.references import Reference, ReferenceSample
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


#: ``TrajectorySpec.anchor`` values (see the module docstring).
ANCHORS = ("start", "origin")
#: ``summary["reference"]`` when the reference is built from the log's own setpoints.
LOG_SETPOINTS = "log_setpoints"


@dataclass(frozen=True)
class TrajectorySpec:
    """A named trajectory to shadow against, and how it is laid over the log.

    ``name``: what the summary reports (``"trajectory:<name>"``); ``reference``: the trajectory
    over its own time (``references.Reference``, trajectory time 0 = its start); ``t0_s``: [s]
    the log's vehicle time of trajectory time 0 (None: aligned, :func:`align_trajectory`);
    ``anchor``: ``start`` (translated to the logged position at t0) or ``origin`` (as is).
    """

    name: str
    reference: Reference
    t0_s: float | None = None
    anchor: str = "start"

    def __post_init__(self) -> None:
        if not self.name:
            raise ConfigError("TrajectorySpec.name must not be empty")
        if self.anchor not in ANCHORS:
            raise ConfigError(
                f"TrajectorySpec.anchor must be one of {', '.join(ANCHORS)}, got {self.anchor!r}"
            )
        if self.t0_s is not None and not math.isfinite(self.t0_s):
            raise ConfigError(f"TrajectorySpec.t0_s must be finite, got {self.t0_s!r}")


@dataclass(frozen=True)
class AlignedReference:
    """A trajectory over a log's vehicle time: ``inner`` at t - ``t0_s``, shifted by an offset."""

    inner: Reference
    #: [s] vehicle time of trajectory time 0
    t0_s: float
    #: [m] NED translation added to every position
    offset_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def target_states(self, t_s: ArrayLike) -> NDArray[np.float64]:
        """Return the 12-state targets S^d (N, 12) at vehicle times ``t_s`` (N,) in s."""
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        x = np.array(self.inner.target_states(t - self.t0_s), dtype=float)
        x[:, POS] += np.asarray(self.offset_ned_m)
        return x

    def sample(self, t_s: float) -> ReferenceSample:
        """Return the reference at vehicle time ``t_s`` (s)."""
        r = self.inner.sample(t_s - self.t0_s)
        return replace(r, pos_ned_m=np.asarray(r.pos_ned_m, float) + self.offset_ned_m)


def align_trajectory(
    series: FlightSeries, spec: TrajectorySpec
) -> tuple[AlignedReference, dict[str, Any]]:
    """Return the trajectory over the log's vehicle time and a description of the alignment.

    See the module docstring for the rule. Raises ``LogFormatError`` if the log has no airborne
    segment (nothing to align to).
    """
    segs = series.segment_list
    if not segs:
        raise LogFormatError(f"{series.source}: shadow mode: no airborne segment to align to")
    if spec.t0_s is not None:
        t0, how = float(spec.t0_s), "given"
    else:
        t0, how = segs[0].t_start_s, "start of the first airborne segment"
        if series.offboard is not None:
            inside = np.flatnonzero(series.offboard & (series.segment_id >= 0))
            if inside.size:
                t0 = float(series.t_s[inside[0]])
                how = "first OFFBOARD sample in an airborne segment"
    offset = (0.0, 0.0, 0.0)
    if spec.anchor == "start":
        k = int(np.clip(np.searchsorted(series.t_s, t0 - 1e-9), 0, series.t_s.size - 1))
        p_log = series.state[k, POS]
        if not np.isfinite(p_log).all():
            fin = np.flatnonzero(np.isfinite(series.state[:, POS]).all(axis=1) & (series.t_s >= t0))
            if fin.size == 0:
                raise LogFormatError(f"{series.source}: no logged position after t0 = {t0:.3f} s")
            p_log = series.state[fin[0], POS]
        p_traj = np.asarray(spec.reference.target_states(np.array([0.0]))[0, POS], dtype=float)
        d = p_log - p_traj
        offset = (float(d[0]), float(d[1]), float(d[2]))
    info = {
        "reference": f"trajectory:{spec.name}",
        "t0_s": t0,
        "t0_rule": how,
        "anchor": spec.anchor,
        "offset_ned_m": list(offset),
    }
    return AlignedReference(spec.reference, t0, offset), info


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
    *,
    reference_name: str | None = None,
    t_start_s: float | None = None,
) -> ShadowResult:
    """Return the shadow comparison of a flight (see the module docstring).

    ``reference``: a reference over the log's vehicle time (e.g. ``align_trajectory``'s)
    instead of the log's setpoints, reported as ``reference_name``; ``t_start_s``: [s] solve
    only at ticks at or after this vehicle time (trajectory time 0). Raises ``LogFormatError``
    if the log has no airborne state, or neither position setpoints nor a given ``reference``.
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
            if t_start_s is not None and series.t_s[k] < t_start_s - 1e-9:
                continue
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
        "reference": LOG_SETPOINTS if reference is None else (
            reference_name or f"reference:{type(reference).__name__}"),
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
