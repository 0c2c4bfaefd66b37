"""Figures, ``results.md`` and ``summary.json`` of a set of closed-loop runs (paper Figs. 3–5)."""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pmpc_offboard.algorithm import layout
from pmpc_offboard.frames import wrap_angle

FloatArray = NDArray[np.float64]
log = logging.getLogger(__name__)


@dataclass
class RunRecord:
    """Time series of one closed-loop run at the controller rate (SI, NED, layout order)."""

    controller: str
    t_s: FloatArray
    state: FloatArray  # (T, 12)
    reference: FloatArray  # (T, 12)
    u: FloatArray  # (T, 4)
    step_time_s: FloatArray  # (T,) controller compute per tick (MPC + training + bookkeeping)
    mpc_time_s: FloatArray  # (T,) the MPC step alone: linearise + build + solve (NaN: no MPC)
    onestep_error_m: FloatArray  # (T,) position error of the model used, one step ahead (NaN: n/a)
    model_version: NDArray[np.int64]
    learned_in_use: NDArray[np.bool_]
    fallbacks: int = 0
    metrics: dict[str, Any] = field(default_factory=dict)
    #: (T,) the plant rested on or touched the ground at the sample (physical contact)
    on_ground: NDArray[np.bool_] = field(default_factory=lambda: np.zeros(0, dtype=bool))
    #: why the simulation stopped before the end (the plant left its physical bounds), or None;
    #: the series then end at the last sample before it
    sim_failure: str | None = None


def fmt_number(v: Any, digits: int = 3, spec: str = "f") -> str:
    """Return ``v`` for a markdown table ("—" for None or NaN).

    Floats get ``digits`` decimals (``spec`` 'f') or significant digits ('g').
    """
    if v is None:
        return "—"
    if isinstance(v, float):
        return "—" if math.isnan(v) else f"{v:.{digits}{spec}}"
    return str(v)


_fmt = fmt_number


def write_summary(out_dir: Path, summary: Mapping[str, Any]) -> Path:
    """Write ``summary.json`` (NaN written as null) and return its path."""

    def clean(o: Any) -> Any:
        if isinstance(o, float) and not math.isfinite(o):
            return None
        if isinstance(o, Mapping):
            return {str(k): clean(v) for k, v in o.items()}
        if isinstance(o, list | tuple):
            return [clean(v) for v in o]
        if isinstance(o, np.generic):
            return clean(o.item())
        return o

    path = out_dir / "summary.json"
    path.write_text(json.dumps(clean(dict(summary)), indent=2, sort_keys=False) + "\n")
    return path


def results_table(per_controller: Mapping[str, Mapping[str, Any]]) -> str:
    """Return a markdown table of the headline figures, one row per controller."""
    head = (
        "| controller | RMSE full (m) | pre-change | change transient | post-change "
        "| dist. transient | post-disturbance | max err (m) | convergence (s) "
        "| recovery change (s) | recovery dist. (s) | diverged at (s) | MPC step p50 / p99 (ms) |"
    )
    rows = [head, "|" + "---|" * 13]
    for name, m in per_controller.items():
        r = m.get("rmse_m", {})
        rec = m.get("recovery_time_s", {})
        st = m.get("step_time_ms", {})
        rows.append(
            f"| {name} | {_fmt(r.get('full'))} | {_fmt(r.get('pre_change'))} | "
            f"{_fmt(r.get('change_transient'))} | {_fmt(r.get('post_change'))} | "
            f"{_fmt(r.get('disturbance_transient'))} | {_fmt(r.get('post_disturbance'))} | "
            f"{_fmt(m.get('max_err_m'))} | {_fmt(m.get('convergence_time_s'), 2)} | "
            f"{_fmt(rec.get('change'), 2)} | {_fmt(rec.get('disturbance'), 2)} | "
            f"{_fmt(m.get('diverged_at_s'), 2) if m.get('diverged') else 'no'} | "
            f"{_fmt(st.get('p50'), 2)} / {_fmt(st.get('p99'), 2)} |"
        )
    return "\n".join(rows) + "\n"


def _label(r: RunRecord) -> str:
    if r.metrics.get("diverged"):
        return f"{r.controller} (diverged {r.metrics.get('diverged_at_s', math.nan):.1f} s)"
    return r.controller


def _fit_to(ax: Any, series: Sequence[FloatArray], floor: float) -> None:
    """Limit the y axis to ``series`` (the runs that did not diverge and the reference).

    A diverged run's curve then leaves the axes instead of flattening every other curve.
    """
    vals = [np.asarray(v)[np.isfinite(v)] for v in series]
    vals = [v for v in vals if v.size]
    if not vals:
        return
    lo = min(float(v.min()) for v in vals)
    hi = max(float(v.max()) for v in vals)
    pad = max(0.1 * (hi - lo), floor)
    ax.set_ylim(lo - pad, hi + pad)


def plot_runs(out_dir: Path, runs: Sequence[RunRecord], events: Sequence[float] = ()) -> list[Path]:
    """Draw the paper-style figures (Fig. 3 tracks, Fig. 4 states, Fig. 5 errors) and return paths.

    Fig. 5 is the paper's: the tracking errors of x, y, z (m) and φ, θ, ψ (deg, wrapped), state
    minus target (the targets S^d of eq. 20). Also draws the 3-D position error, the model's
    one-step prediction error and the MPC step time over time. Altitude is plotted as −z (NED z
    points down). Runs that diverged are marked in the legends, and the axes are scaled to the
    runs that did not, so their curves stay readable.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths: list[Path] = []
    if not runs:
        return paths
    ref = max(runs, key=lambda r: r.t_s.size)
    kept = [r for r in runs if not r.metrics.get("diverged")]

    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    rp = ref.reference
    ax.plot(rp[:, 0], rp[:, 1], -rp[:, 2], "k--", label="reference")
    for r in runs:
        ax.plot(r.state[:, 0], r.state[:, 1], -r.state[:, 2], label=_label(r), lw=1.2)
    ax.set_xlabel("north x (m)")
    ax.set_ylabel("east y (m)")
    ax.set_zlabel("altitude −z (m)")
    ax.set_title("Tracking histories (cf. paper Fig. 3)")
    ax.legend(fontsize=7)
    paths.append(_save(fig, out_dir / "fig3_tracks_3d.png"))

    deg = 180 / math.pi
    names = [("x north (m)", layout.X_N, 1.0), ("y east (m)", layout.Y_E, 1.0),
             ("altitude −z (m)", layout.Z_D, -1.0), ("roll φ (deg)", layout.ROLL, deg),
             ("pitch θ (deg)", layout.PITCH, deg), ("yaw ψ (deg)", layout.YAW, deg)]
    fig, axes = plt.subplots(3, 2, figsize=(11, 8), sharex=True)
    for ax, (label, idx, scale) in zip(axes.T.ravel(), names, strict=True):
        ax.plot(ref.t_s, scale * ref.reference[:, idx], "k--", lw=1, label="reference")
        for r in runs:
            ax.plot(r.t_s, scale * r.state[:, idx], lw=1, label=_label(r))
        ground = [np.zeros(1)] if idx == layout.Z_D else []  # a fall to the ground shows
        _fit_to(ax, [scale * ref.reference[:, idx]] + [scale * r.state[:, idx] for r in kept]
                + ground, 0.05)
        for e in events:
            ax.axvline(e, color="grey", lw=0.6, ls=":")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("t (s)")
    axes[0, 0].legend(fontsize=7)
    fig.suptitle("System response of x, y, z, φ, θ, ψ (cf. paper Fig. 4)")
    paths.append(_save(fig, out_dir / "fig4_states.png"))

    fig, axes = plt.subplots(3, 2, figsize=(11, 8), sharex=True)
    err_names = [("x error (m)", layout.X_N, 1.0), ("y error (m)", layout.Y_E, 1.0),
                 ("z error (m)", layout.Z_D, 1.0), ("φ error (deg)", layout.ROLL, deg),
                 ("θ error (deg)", layout.PITCH, deg), ("ψ error (deg)", layout.YAW, deg)]
    for ax, (label, idx, scale) in zip(axes.T.ravel(), err_names, strict=True):
        def err(r: RunRecord, i: int = idx, k: float = scale) -> FloatArray:
            e = r.state[:, i] - r.reference[:, i]
            return k * (wrap_angle(e) if i in layout.ANGLE_INDICES else e)

        for r in runs:
            ax.plot(r.t_s, err(r), lw=1, label=_label(r))
        _fit_to(ax, [err(r) for r in kept], 0.005 * scale)
        for e in events:
            ax.axvline(e, color="grey", lw=0.6, ls=":")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    for a in axes[-1]:
        a.set_xlabel("t (s)")
    axes[0, 0].legend(fontsize=7)
    fig.suptitle("Tracking errors of x, y, z, φ, θ, ψ (cf. paper Fig. 5)")
    paths.append(_save(fig, out_dir / "fig5_errors.png"))

    fig, axes = plt.subplots(3, 1, figsize=(10, 8), sharex=True)
    for r in runs:
        pos_err = np.linalg.norm(r.state[:, :3] - r.reference[:, :3], axis=1)
        axes[0].semilogy(r.t_s, pos_err + 1e-4, lw=0.8, label=_label(r))
        if np.any(np.isfinite(r.onestep_error_m)):
            axes[1].semilogy(r.t_s, np.maximum(r.onestep_error_m, 1e-7), lw=0.8,
                             label=_label(r))
        if np.any(np.isfinite(r.mpc_time_s)):
            axes[2].plot(r.t_s, 1e3 * r.mpc_time_s, lw=0.6, label=_label(r))
    axes[0].set_ylabel("3-D position\nerror (m)")
    axes[1].set_ylabel("one-step position\nprediction error (m)")
    axes[2].set_ylabel("MPC step: linearise\n+ QP (ms)")
    axes[2].set_xlabel("t (s)")
    for a in axes:
        a.grid(alpha=0.3, which="both")
        if a.get_legend_handles_labels()[0]:
            a.legend(fontsize=7)
        for e in events:
            a.axvline(e, color="grey", lw=0.6, ls=":")
    fig.suptitle("Position error, model prediction error and MPC step time")
    paths.append(_save(fig, out_dir / "model_error_and_step_time.png"))
    return paths


def _save(fig: Any, path: Path) -> Path:
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    log.info("wrote %s", path)
    return path
