"""Figures of a faulted closed-loop run (worst errors during / after the fault) and their table."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pmpc_offboard.algorithm.layout import POS
from pmpc_offboard.algorithm.mpc_result import MPCStatus
from pmpc_offboard.reliability.faults.clock import FaultWindow
from pmpc_offboard.reliability.faults.harness import FaultLog

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class FaultOutcome:
    """Figures of one faulted closed-loop run (positions in m NED)."""

    name: str
    #: [m] worst position error ‖p − p_ref‖ while the fault was active
    worst_error_during_m: float
    #: [m] worst position error after the fault ended (NaN if it never ended)
    worst_error_after_m: float
    #: [m] RMS position error over the whole run
    rmse_m: float
    #: [m] RMS position error of the clean run (NaN if none given)
    clean_rmse_m: float
    #: ticks whose status was not 'solved', by status
    fallbacks: dict[str, int]
    #: setpoints that were non-finite (must be 0)
    non_finite_setpoints: int
    #: faults the wrappers injected
    faults_injected: int


def position_errors_m(state: FloatArray, reference: FloatArray) -> FloatArray:
    """Return ‖p − p_ref‖ [m] per row of (T, 12) state and reference arrays."""
    return np.asarray(np.linalg.norm(state[:, POS] - reference[:, POS], axis=1), dtype=float)


def fault_outcome(
    name: str,
    record: Any,
    log: FaultLog,
    windows: Sequence[FaultWindow],
    faults_injected: int,
    clean_rmse_m: float = math.nan,
) -> FaultOutcome:
    """Summarise a run (``experiment.report.RunRecord``) with its fault log."""
    err = position_errors_m(record.state, record.reference)
    t = np.asarray(record.t_s, dtype=float)
    during = np.array([any(w.contains(float(tt)) for w in windows) for tt in t], dtype=bool)
    end = max(w.stop_s for w in windows)
    after = t >= end
    fb = {k: v for k, v in log.counts.items() if k not in (MPCStatus.SOLVED.value,
                                                           "non_finite_setpoint")}
    return FaultOutcome(
        name=name,
        worst_error_during_m=float(err[during].max()) if during.any() else math.nan,
        worst_error_after_m=float(err[after].max()) if after.any() else math.nan,
        rmse_m=float(np.sqrt(np.mean(err**2))),
        clean_rmse_m=float(clean_rmse_m),
        fallbacks=fb,
        non_finite_setpoints=int(log.counts.get("non_finite_setpoint", 0)),
        faults_injected=int(faults_injected),
    )



def format_fault_table(outcomes: Sequence[FaultOutcome]) -> list[str]:
    """Return the in-process fault table: worst errors during / after each fault [m]."""
    head = (f"{'case':24s} {'injected':>8s} {'worst during':>12s} {'worst after':>11s} "
            f"{'rmse':>6s} {'clean':>6s} {'non-fin':>7s}  fallbacks")
    lines = [head, "-" * len(head)]
    for o in outcomes:
        fb = ", ".join(f"{k}={v}" for k, v in sorted(o.fallbacks.items())) or "-"
        lines.append(f"{o.name:24s} {o.faults_injected:8d} {o.worst_error_during_m:12.3f} "
                     f"{o.worst_error_after_m:11.3f} {o.rmse_m:6.3f} {o.clean_rmse_m:6.3f} "
                     f"{o.non_finite_setpoints:7d}  {fb}")
    return lines
