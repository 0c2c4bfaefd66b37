"""The restart soak's table: a row per daemon, then the soak row (faults, survived, arms, lost)."""

from __future__ import annotations

import math

from pmpc_offboard.reliability.restarts.records import RestartSoakReport
from pmpc_offboard.reliability.restarts.scenario import ALREADY_ARMED, RestartKind


def _f(v: float, fmt: str = "5.2f") -> str:
    return format(v, fmt) if math.isfinite(v) else "-".rjust(len(format(0.0, fmt)))


def format_restart_table(report: RestartSoakReport) -> list[str]:
    """Return the per-restart table and the soak row (faults, survived, second arms, lost)."""
    cfg = report.config
    head = (f"{'#':>3s} {'stop':10s} {'exit':>4s} {'recon s':>7s} {'track s':>7s} "
            f"{'err m':>6s} {'max m':>6s} {'arms':>4s} {'tdown':>5s} {'csv':>5s} {'tlog':>5s} "
            f"outcome / problems")
    lines = [f"daemon restarts ({cfg.kind}, K={cfg.restarts}, {cfg.scenario}, COM_OBL_RC_ACT="
             f"{cfg.offboard_loss_action}, seed={cfg.seed}, {report.wall_s:.0f} s wall):",
             head, "-" * len(head)]
    for r in report.records:
        end = r.outcome or ("killed" if r.stopped_by == "killed" else "")
        if r.reason:
            end += " (refused: already armed)" if ALREADY_ARMED in r.reason else \
                f" ({r.reason[:44]})"
        if cfg.kind is RestartKind.RESUME and r.index > 0:
            end += f"; resumed, moved {_f(r.switch_dev_m, '.3f').strip()} m until the approach"
        if r.failsafe:
            end += f"; vehicle {r.mode_at_end} (failsafe {r.failsafe})"
        tail = "; ".join(r.problems) if r.problems else f"ok  {end}"
        rc = "-" if r.returncode is None else str(r.returncode)
        lines.append(f"{r.index:3d} {r.stopped_by:10s} {rc:>4s} {_f(r.reconnect_s, '7.2f')} "
                     f"{_f(r.back_to_tracking_s, '7.2f')} {_f(r.pos_error_m, '6.3f')} "
                     f"{_f(r.pos_error_max_m, '6.3f')} {r.arm_commands:4d} {r.touchdowns:5d} "
                     f"{r.logs.csv_rows:5d} {r.logs.tlog_frames:5d} {tail}")
    lines += [
        f"{'faults injected':28s} {report.faults_injected}",
        f"{'survived':28s} {report.survived}/{cfg.restarts}",
        f"{'second arms':28s} {report.second_arms} (must be 0)",
        f"{'data lost':28s} {report.data_lost} (must be none)",
    ]
    if report.error or report.vehicle_failure:
        lines.append(f"{'run stopped':28s} {report.error or report.vehicle_failure}")
    return lines


def format_restart_row(report: RestartSoakReport) -> str:
    """Return the one-line soak summary of a restart run."""
    cfg = report.config
    return (f"restarts {cfg.kind:8s} K={cfg.restarts:<3d} faults injected "
            f"{report.faults_injected:3d}  survived {report.survived:3d}/{cfg.restarts:<3d} "
            f"second arms {report.second_arms}  data lost {report.data_lost}"
            f"{'' if report.ok else '  FAILED'}")
