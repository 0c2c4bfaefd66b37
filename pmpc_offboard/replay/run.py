"""``pmpc-offboard replay LOG --mode fit|shadow|report --out DIR``: the library behind the command.

Every mode writes ``DIR/summary.json`` with at least ``learned_onestep_error``,
``nominal_onestep_error``, ``learned_nstep_error``, ``nominal_nstep_error`` (mean position
prediction error in m over the airborne segments, N = the MPC horizon; null when the log cannot
support a fit), ``segments`` and ``frames_skipped``, plus what the reader found (``log`` block).

- ``fit``: ``replay.fit`` (Alg. 3 pool + learner, prequential errors), ``DIR/model.npz`` (the
  checkpoint ``fly --model`` starts from), ``DIR/fit_errors.csv``;
- ``shadow``: ``replay.shadow`` (the MPC on the logged states against the log's setpoints, or
  against a named trajectory laid over the log, ``trajectory``: see ``shadow.align_trajectory``;
  ``summary["reference"]`` is ``"log_setpoints"`` or ``"trajectory:<name>"``, and
  ``summary["alignment"]`` says how it was laid), ``DIR/shadow_commands.csv``; the MPC's model
  is a checkpoint's (``model_path``), else the replay fit's final model when the log allows a
  fit, else the nominal;
- ``report``: figures (``flight.png``, and ``fit_errors.png``) and ``DIR/summary.md``.

``shadow`` and ``report`` run the fit too when the log allows it (so the error keys are filled).
"""

from __future__ import annotations

import csv
import json
import logging
import math
from pathlib import Path
from typing import Any

import numpy as np

from pmpc_offboard.checkpoint import load_checkpoint
from pmpc_offboard.errors import InputError
from pmpc_offboard.replay.detect import read_log
from pmpc_offboard.replay.fit import FitConfig, FitResult, replay_fit, save_checkpoint
from pmpc_offboard.replay.shadow import (
    LOG_SETPOINTS,
    ShadowConfig,
    TrajectorySpec,
    align_trajectory,
    replay_shadow,
)
from pmpc_offboard.replay.timeseries import MODE_FIT, MODE_REPORT, MODE_SHADOW, MODES, FlightSeries

_LOG = logging.getLogger(__name__)

ERROR_KEYS = (
    "learned_onestep_error",
    "nominal_onestep_error",
    "learned_nstep_error",
    "nominal_nstep_error",
)


def _json_safe(v: Any) -> Any:
    if isinstance(v, dict):
        return {str(k): _json_safe(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_json_safe(x) for x in v]
    if isinstance(v, float | np.floating):
        return None if not math.isfinite(float(v)) else float(v)
    if isinstance(v, np.integer):
        return int(v)
    return v


def log_summary(series: FlightSeries) -> dict[str, Any]:
    """Return what the reader found: format, durations, segments, modes, sources, warnings."""
    return {
        "path": series.source,
        "format": series.format,
        "rate_hz": series.rate_hz,
        "flight_s": series.duration_s,
        "airborne_s": series.airborne_duration_s,
        "segments": [
            {"id": s.id, "t_start_s": s.t_start_s, "t_end_s": s.t_end_s, "n": s.n}
            for s in series.segments()
        ],
        "available_modes": list(series.available_modes),
        "unavailable": dict(series.unavailable),
        "sources": dict(series.channel_sources),
        "frames_skipped": series.frames_skipped,
        "time_base": series.time_base,
        "warnings": list(series.warnings),
    }


def _write_csv(path: Path, header: list[str], rows: np.ndarray) -> None:
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        for r in rows:
            w.writerow(["nan" if not math.isfinite(float(x)) else repr(float(x)) for x in r])


def _fit_figure(path: Path, fit: FitResult, horizon: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    e = fit.error_series
    fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    for ax, (cl, cn, title) in zip(
        axes, ((1, 2, "one-step"), (3, 4, f"{horizon}-step")), strict=True
    ):
        ax.plot(e[:, 0] - e[0, 0] if e.size else [], e[:, cl], ".", ms=2, label="learned")
        ax.plot(e[:, 0] - e[0, 0] if e.size else [], e[:, cn], ".", ms=2, label="nominal")
        ax.set_ylabel(f"{title} position error [m]")
        ax.set_yscale("log")
        ax.legend()
    axes[-1].set_xlabel("time since the first evaluated tick [s]")
    fig.suptitle("replay fit: prequential prediction error (Alg. 3 pool + learner vs eq. (1))")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _flight_figure(path: Path, series: FlightSeries) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = series.t_s - series.t_s[0]
    inside = series.segment_id >= 0
    fig, axes = plt.subplots(4, 1, figsize=(10, 10), sharex=True)
    labels = (("x_n", "y_e", "z_d"), ("vx", "vy", "vz"), ("roll", "pitch", "yaw"))
    for ax, sl, lab, unit in zip(
        axes[:3], (slice(0, 3), slice(3, 6), slice(6, 9)), labels, ("m", "m/s", "rad"),
        strict=True,
    ):  # fmt: skip
        for j in range(3):
            ax.plot(t, series.state[:, sl][:, j], lw=0.8, label=lab[j])
        ax.set_ylabel(unit)
        ax.legend(loc="upper right", fontsize=7)
    axes[3].plot(t, series.u[:, 0], lw=0.8, label="thrust_norm (commanded)")
    axes[3].set_ylabel("0..1")
    axes[3].legend(loc="upper right", fontsize=7)
    for ax in axes:
        for seg in series.segments():
            ax.axvspan(t[seg.start], t[seg.stop - 1], color="tab:green", alpha=0.08)
    axes[-1].set_xlabel("time [s] (green: airborne segments used)")
    fig.suptitle(f"{Path(series.source).name}: {series.format}, {int(inside.sum())} samples used")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _markdown(summary: dict[str, Any]) -> str:
    lg = summary["log"]
    lines = [
        f"# Replay of `{Path(lg['path']).name}`",
        "",
        f"- format: {lg['format']}; flight {lg['flight_s']:.1f} s, airborne (used)"
        f" {lg['airborne_s']:.1f} s in {len(lg['segments'])} segment(s)",
        f"- frames skipped (corrupt): {lg['frames_skipped']}",
        f"- modes possible: {', '.join(lg['available_modes']) or 'none'}",
    ]
    for mode, why in lg["unavailable"].items():
        lines.append(f"- {mode} unavailable: {why}")
    if summary.get("learned_nstep_error") is not None:
        n = summary.get("horizon", "N")
        lines += [
            "",
            "## Model fit (mean position prediction error, m)",
            "",
            "| model | one-step | " + f"{n}-step |",
            "|---|---|---|",
            f"| learned (Alg. 3) | {summary['learned_onestep_error']:.4f} |"
            f" {summary['learned_nstep_error']:.4f} |",
            f"| nominal (eq. 1) | {summary['nominal_onestep_error']:.4f} |"
            f" {summary['nominal_nstep_error']:.4f} |",
        ]
    lines += ["", "## Reader warnings", ""] + [f"- {w}" for w in lg["warnings"]]
    return "\n".join(lines) + "\n"


def trajectory_spec(
    name: str,
    config_path: str | Path | None = None,
    t0_s: float | None = None,
    anchor: str = "start",
) -> TrajectorySpec:
    """Return the trajectory ``fly --trajectory NAME [--config F.toml]`` would fly, for shadow.

    Built exactly as ``fly`` builds it (``service.controller_setup.build_reference``: the
    ``[fly]`` table's ``trajectory_params`` and ``takeoff_alt_m`` apply, the helix is centred at
    the take-off altitude). Raises ``ConfigError`` for an unknown name or bad parameters.
    """
    from pmpc_offboard.service.controller_setup import build_reference
    from pmpc_offboard.service.flight_config import FlightConfig

    base = FlightConfig() if config_path is None else FlightConfig.from_toml(config_path)
    cfg = base.with_given(trajectory=name)
    return TrajectorySpec(name=cfg.trajectory, reference=build_reference(cfg), t0_s=t0_s,
                          anchor=anchor)  # fmt: skip


def run_replay(
    log: str | Path,
    mode: str,
    out_dir: str | Path,
    rate_hz: float = 50.0,
    include_ground: bool = False,
    model_path: str | Path | None = None,
    fit_cfg: FitConfig | None = None,
    shadow_cfg: ShadowConfig | None = None,
    trajectory: str | TrajectorySpec | None = None,
) -> dict[str, Any]:
    """Run one replay mode on a log, write DIR/summary.json (and the mode's files); return it.

    ``trajectory`` (shadow only): a trajectory name (:func:`trajectory_spec`) or spec to shadow
    against instead of the log's setpoints. Raises ``LogFormatError`` (unreadable log, or a
    mode the log cannot support: the message names what is missing and the modes still
    possible) and ``InputError`` (unknown mode, a trajectory outside shadow mode).
    """
    if mode not in MODES:
        raise InputError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
    if trajectory is not None and mode != MODE_SHADOW:
        raise InputError(f"trajectory is for shadow mode only, not mode {mode!r}")
    if isinstance(trajectory, str):
        trajectory = trajectory_spec(trajectory)
    out = Path(out_dir)
    series = read_log(log, rate_hz=rate_hz, include_ground=include_ground)
    series.require(mode)
    out.mkdir(parents=True, exist_ok=True)
    fit_cfg = fit_cfg or FitConfig()
    summary: dict[str, Any] = {"mode": mode, **dict.fromkeys(ERROR_KEYS)}
    summary["segments"] = len(series.segment_list)
    summary["frames_skipped"] = series.frames_skipped
    summary["log"] = log_summary(series)
    fit: FitResult | None = None
    if mode == MODE_FIT or (mode != MODE_FIT and MODE_FIT in series.available_modes):
        fit = replay_fit(series, fit_cfg)
        skip = ("mode", "warnings", "log", "format", "frames_skipped", "segments")
        summary.update({k: v for k, v in fit.summary.items() if k not in skip})
        summary["mode"] = mode
        e = fit.error_series
        _write_csv(
            out / "fit_errors.csv",
            ["t_s", "learned_onestep_m", "nominal_onestep_m", "learned_nstep_m", "nominal_nstep_m"],
            e,
        )
        if mode == MODE_FIT:
            ckpt = save_checkpoint(out / "model.npz", fit, fit_cfg, series.dt_s)
            summary["checkpoint"] = str(ckpt)
    if mode == MODE_SHADOW:
        model = None
        model_name = "nominal (eq. 1, calibrated hover thrust)"
        if model_path is not None:
            model = load_checkpoint(model_path)[0].model()
            model_name = f"checkpoint {model_path}"
        elif fit is not None:
            model = fit.learner.model()
            model_name = "learned (final model of the replay fit)"
        if trajectory is None:
            sh = replay_shadow(series, shadow_cfg, model=model)
            summary["reference"] = LOG_SETPOINTS
        else:
            ref, alignment = align_trajectory(series, trajectory)
            sh = replay_shadow(
                series, shadow_cfg, model=model, reference=ref,
                reference_name=alignment["reference"], t_start_s=ref.t0_s,
            )  # fmt: skip
            summary["reference"] = alignment["reference"]
            summary["alignment"] = alignment
        summary["shadow"] = {**sh.summary, "model": model_name}
        rows = np.column_stack([sh.t_s, sh.u_mpc, sh.u_logged])
        _write_csv(
            out / "shadow_commands.csv",
            ["t_s", *[f"u_mpc_{i}" for i in range(4)], *[f"u_logged_{i}" for i in range(4)]],
            rows,
        )
    if mode == MODE_REPORT:
        _flight_figure(out / "flight.png", series)
        if fit is not None:
            _fit_figure(out / "fit_errors.png", fit, fit_cfg.horizon)
        (out / "summary.md").write_text(_markdown(summary))
    summary = _json_safe(summary)
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary
