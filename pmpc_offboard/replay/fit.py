"""Replay ``fit`` mode: run a logged flight through the experience pool and the learner offline.

The transitions of every airborne segment, in time order, go into an ``ExperiencePool`` of
capacity 𝒩 exactly as Alg. 3 steps 7–12 would have stored them online (eq. (7); with a
real-time flight's recorded input delays, the delayed transitions ``ParallelMPC.step`` stores,
``FlightSeries.tick_transitions``); the artificial
system (eq. (4)–(6)) is retrained on the pool every ``fit_every`` ticks (Alg. 3 step 13; online
it trains continuously in a worker, so every few ticks is what it achieves in practice).

Errors are *prequential*: at each evaluated tick k the model is the one trained on data up to k
only, and it predicts forward — one step (S_k, U_k) -> Ŝ_{k+1}, and N steps (the MPC horizon of
Alg. 2) from S_k under the logged inputs U_k..U_{k+N-1} — and is compared with the logged
S_{k+1}, S_{k+N}. The same predictions are made with the nominal model of eq. (1) (with the
attitude or rates inner-loop approximation of ``quadrotor.py``), its thrust map calibrated to the
log's own hover thrust so the comparison is not against a different vehicle. The figure reported
is the mean position error in metres over the airborne segments.

The final pool is saved as a checkpoint (``save_checkpoint``, in the format of
``pmpc_offboard.checkpoint``): refitting the learner on it (``checkpoint.load_checkpoint``)
reproduces the final model exactly (lstsq is a function of the pool).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from pmpc_offboard.algorithm.artificial_system import ArtificialSystem
from pmpc_offboard.algorithm.experience_pool import ExperiencePool, PoolSnapshot
from pmpc_offboard.algorithm.layout import NU, NX, POS, Interface
from pmpc_offboard.algorithm.learner_config import LearnerConfig
from pmpc_offboard.algorithm.quadrotor import QuadrotorParams, nominal_model
from pmpc_offboard.checkpoint import write_checkpoint
from pmpc_offboard.errors import ConfigError, LogFormatError
from pmpc_offboard.replay.timeseries import MODE_FIT, FlightSeries


@dataclass(frozen=True)
class FitConfig:
    """Replay fit parameters (defaults chosen by measurement on the real fixtures).

    - ``pool_capacity``: 𝒩 of Alg. 3 step 1 (2000 transitions = the latest 40 s at 50 Hz);
    - ``horizon``: N of Alg. 3 step 3 (the MPC's, ``MPCConfig.horizon``);
    - ``fit_every``: ticks between refits (Alg. 3 step 13; 25 = every 0.5 s, what a learner
      worker achieves beside the control loop; 10 is ~10 % more accurate and ~1.5x slower);
    - ``eval_every``: errors are evaluated from the ticks of every ``eval_every``-th refit block
      (1 = every tick; larger is faster but samples few stretches of the flight);
    - ``warmup_transitions``: errors count once the pool has accepted this many (before that the
      controller flies the nominal model: a learned one is used only once it predicts better);
    - ``calibrate_nominal``: the nominal thrust map is scaled to the log's median airborne thrust;
    - ``learner``: residual target on that nominal, ridge 1e-2. Measured (20-step position error
      in m, brownout / motor-failure / SITL sample, prequential): nominal 0.046 / 0.128 / 0.146;
      delta target with the learner's default ridge 1e-6 diverges from ~1 % of the states (p99
      10 m); delta + ridge 1e-3, pool 500: 0.043 / 0.144 / 0.078; residual + 1e-2, pool 2000,
      refit every 25 ticks: 0.036 / 0.097 / 0.063 (every 10 ticks: 0.034 / 0.081 / 0.056).
    """

    interface: str = "attitude"
    pool_capacity: int = 2000
    horizon: int = 20
    fit_every: int = 25
    eval_every: int = 1
    warmup_transitions: int = 250
    calibrate_nominal: bool = True
    learner: LearnerConfig = field(
        default_factory=lambda: LearnerConfig(target="residual", ridge=1e-2)
    )
    nominal_params: QuadrotorParams = field(default_factory=QuadrotorParams)

    def __post_init__(self) -> None:
        if self.interface not in ("attitude", "rates"):
            raise ConfigError(f"FitConfig.interface must be attitude|rates, got {self.interface!r}")
        if isinstance(self.warmup_transitions, bool) or not (
            isinstance(self.warmup_transitions, int) and self.warmup_transitions >= 0
        ):
            raise ConfigError(
                f"FitConfig.warmup_transitions must be an integer >= 0, got"
                f" {self.warmup_transitions!r}"
            )
        for name in ("pool_capacity", "horizon", "fit_every", "eval_every"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
                raise ConfigError(f"FitConfig.{name} must be a positive integer, got {v!r}")


@dataclass(frozen=True)
class SegmentErrors:
    """Prediction errors of one segment (mean position error in m over its evaluated ticks)."""

    segment: int
    t_start_s: float
    t_end_s: float
    n_transitions: int
    n_eval_onestep: int
    n_eval_nstep: int
    learned_onestep_error: float
    nominal_onestep_error: float
    learned_nstep_error: float
    nominal_nstep_error: float


@dataclass(frozen=True)
class FitResult:
    """Outcome of a replay fit: summary figures, per-segment errors and error time series."""

    summary: dict[str, Any]
    segments: tuple[SegmentErrors, ...]
    #: (n, 5): t_s, learned 1-step, nominal 1-step, learned N-step, nominal N-step [m]
    #: (NaN where not evaluated), one row per evaluated tick in time order
    error_series: np.ndarray
    final_pool: PoolSnapshot
    learner: ArtificialSystem
    nominal_params: QuadrotorParams


def _nanmean(v: np.ndarray) -> float:
    v = v[np.isfinite(v)]
    return float(v.mean()) if v.size else math.nan


def calibrated_params(series: FlightSeries, params: QuadrotorParams) -> QuadrotorParams:
    """Return ``params`` with T_max set so that the hover thrust_norm is the log's median.

    Normalised thrust is affine in newtons (docs/INTERFACES.md): hover = (m g − T_min)/(T_max −
    T_min), so T_max = T_min + (m g − T_min) / hover.
    """
    inside = series.segment_id >= 0
    thr = series.u[inside, 0] if series.has_input else series.u_rates[inside, 0]
    thr = thr[np.isfinite(thr) & (thr > 0.05) & (thr < 0.95)]
    if thr.size == 0:
        return params
    hover = float(np.median(thr))
    t_max = params.thrust_min_n + (params.hover_thrust_n - params.thrust_min_n) / hover
    return replace(params, thrust_max_n=t_max)


def _pos_err(pred: np.ndarray, true: np.ndarray) -> np.ndarray:
    """Return the position error norms (n,) in m of batched states (n, 12)."""
    return np.asarray(np.linalg.norm(pred[:, POS] - true[:, POS], axis=1))


def _block_errors(
    model: Any, s: np.ndarray, u: np.ndarray, ks: np.ndarray, n_h: int
) -> tuple[np.ndarray, np.ndarray]:
    """Return (one-step, N-step) position errors (len(ks),) of ``model`` from the ticks ``ks``.

    From S_k the model predicts S_{k+1} under U_k and S_{k+N} under U_k..U_{k+N-1} (open loop,
    batched over ks); NaN where the segment ends first or an input is missing.
    """
    n = s.shape[0]
    e1 = np.full(ks.size, np.nan)
    en = np.full(ks.size, np.nan)
    ok1 = (ks + 1 < n) & np.isfinite(u[ks]).all(axis=1)
    if ok1.any():
        k1 = ks[ok1]
        e1[ok1] = _pos_err(model.predict(s[k1], u[k1]), s[k1 + 1])
    okn = ks + n_h < n
    if okn.any():
        kn = ks[okn]
        win = np.stack([u[kn + j] for j in range(n_h)], axis=1)  # (m, N, 4)
        fin = np.isfinite(win).all(axis=(1, 2))
        kn = kn[fin]
        if kn.size:
            x = s[kn].copy()
            for j in range(n_h):
                x = model.predict(x, u[kn + j])
            idx = np.flatnonzero(okn)[fin]
            en[idx] = _pos_err(x, s[kn + n_h])
    return e1, en


def replay_fit(series: FlightSeries, cfg: FitConfig | None = None) -> FitResult:
    """Return the replay fit of a flight (see the module docstring).

    Raises ``LogFormatError`` if the log cannot support fit mode (no state or no input).
    """
    cfg = cfg or FitConfig()
    series.require(MODE_FIT)
    iface = Interface(cfg.interface)
    dt = series.dt_s
    params = cfg.nominal_params
    if cfg.calibrate_nominal:
        params = calibrated_params(series, params)
    nominal = nominal_model(iface, params, dt)
    pool = ExperiencePool(cfg.pool_capacity, NX, NU)
    residual = cfg.learner.target == "residual"
    learner = ArtificialSystem(
        cfg.learner, interface=iface, dt_s=dt, nominal=nominal if residual else None
    )
    n_h = cfg.horizon
    rows: list[np.ndarray] = []
    seg_results: list[SegmentErrors] = []
    for seg in series.segments():
        s = series.state[seg.start : seg.stop]
        u = (series.u if iface is Interface.ATTITUDE else series.u_rates)[seg.start : seg.stop]
        t = series.t_s[seg.start : seg.stop]
        # what the live pool stored at each tick (delayed transitions on a real-time log)
        tr_a, tr_u, tr_b = series.tick_transitions(seg, iface.value)
        seg_rows: list[np.ndarray] = []
        n_tr = 0
        # The nominal model never changes: its errors from every tick in one batch.
        nom1, nomn = _block_errors(nominal, s, u, np.arange(s.shape[0]), n_h)
        for b, k0 in enumerate(range(0, s.shape[0] - 1, cfg.fit_every)):
            ks = np.arange(k0, min(k0 + cfg.fit_every, s.shape[0] - 1))
            # Predict first with the model trained on data up to S_k0 only (prequential) ...
            if (
                learner.fitted
                and pool.accepted >= cfg.warmup_transitions
                and b % cfg.eval_every == 0
            ):
                l1, ln = _block_errors(learner.model(), s, u, ks, n_h)
                seg_rows.append(np.column_stack([t[ks], l1, nom1[ks], ln, nomn[ks]]))
            # ... then Alg. 3 steps 8-11: store (S_{k-1}, U_{k-1}, S_k), or its delayed form
            # (NaN rows: nothing stored at that tick; the pool rejects them)
            for j in ks:
                n_tr += int(pool.add(tr_a[j], tr_u[j], tr_b[j]))
            if len(pool) >= cfg.learner.min_samples:
                learner.fit(pool.snapshot())  # Alg. 3 step 13
        arr = np.concatenate(seg_rows) if seg_rows else np.empty((0, 5))
        rows.append(arr)
        seg_results.append(
            SegmentErrors(
                segment=seg.id,
                t_start_s=seg.t_start_s,
                t_end_s=seg.t_end_s,
                n_transitions=n_tr,
                n_eval_onestep=int(np.isfinite(arr[:, 1]).sum()),
                n_eval_nstep=int(np.isfinite(arr[:, 3]).sum()),
                learned_onestep_error=_nanmean(arr[:, 1]),
                nominal_onestep_error=_nanmean(arr[:, 2]),
                learned_nstep_error=_nanmean(arr[:, 3]),
                nominal_nstep_error=_nanmean(arr[:, 4]),
            )
        )
    err = np.concatenate(rows) if rows else np.empty((0, 5))
    if not learner.fitted:
        raise LogFormatError(
            f"{series.source}: fit mode: only {len(pool)} usable transitions, fewer than the"
            f" learner's min_samples={cfg.learner.min_samples}"
        )

    summary: dict[str, Any] = {
        "mode": MODE_FIT,
        "log": series.source,
        "format": series.format,
        "interface": cfg.interface,
        "rate_hz": series.rate_hz,
        "horizon": n_h,
        "pool_capacity": cfg.pool_capacity,
        "fit_every": cfg.fit_every,
        "warmup_transitions": cfg.warmup_transitions,
        "learner": {
            "method": cfg.learner.method,
            "target": cfg.learner.target,
            "ridge": cfg.learner.ridge,
        },
        "learned_onestep_error": _nanmean(err[:, 1]),
        "nominal_onestep_error": _nanmean(err[:, 2]),
        "learned_nstep_error": _nanmean(err[:, 3]),
        "nominal_nstep_error": _nanmean(err[:, 4]),
        "error_unit": "m (mean position prediction error over the airborne segments)",
        "n_eval_onestep": int(np.isfinite(err[:, 1]).sum()),
        "n_eval_nstep": int(np.isfinite(err[:, 3]).sum()),
        "segments": len(seg_results),
        "frames_skipped": series.frames_skipped,
        "airborne_s": series.airborne_duration_s,
        "flight_s": series.duration_s,
        "transitions": int(sum(r.n_transitions for r in seg_results)),
        "pool_rejected": dict(pool.rejected),
        "model_version": learner.version,
        "nominal_hover_thrust_norm": params.hover_thrust_norm,
        "per_segment": [asdict(r) for r in seg_results],
        "warnings": list(series.warnings),
    }
    return FitResult(
        summary=summary,
        segments=tuple(seg_results),
        error_series=err,
        final_pool=pool.snapshot(),
        learner=learner,
        nominal_params=params,
    )


def save_checkpoint(path: str | Path, result: FitResult, cfg: FitConfig, dt_s: float) -> Path:
    """Write the final pool and learner configuration of a replay fit to ``path``; return it."""
    return write_checkpoint(
        path,
        result.final_pool,
        interface=cfg.interface,
        dt_s=dt_s,
        learner_config=cfg.learner,
        nominal_params=result.nominal_params,
        model_version=result.learner.version,
        source=result.summary.get("log"),
    )
