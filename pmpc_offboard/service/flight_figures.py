"""``tracking.png`` of a flight: the track, altitude against its reference, error, safety events.

Three panels over the tracking phase: the horizontal track (north against east) with the
reference; altitude (−z, NED down is positive) against the reference's, so a fall or a ground
contact shows; the 3-D position error. Scenario events (dynamics change, push) are black dotted
lines; safety events (``events.EventLog``: safety-filter interventions, stale holds, the end of
commanding, any other kind) are shaded spans or marked instants on the altitude and error
panels, one colour per kind.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pmpc_offboard.metrics import PhaseSchedule

FloatArray = NDArray[np.float64]
log = logging.getLogger(__name__)

#: file name of the figure in the flight's output directory
TRACKING_PNG = "tracking.png"


def tracking_figure(
    out_dir: Path,
    t_s: FloatArray,
    pos_ned_m: FloatArray,
    ref_ned_m: FloatArray,
    schedule: PhaseSchedule,
    events: Sequence[dict[str, Any]] = (),
) -> str | None:
    """Draw ``tracking.png`` and return its name (None if matplotlib is missing).

    ``t_s`` (T,) trajectory time; ``pos_ned_m``, ``ref_ned_m`` (T, 3); ``events``: dicts of
    ``FlightEvent.as_dict`` (placed by their trajectory times; those outside tracking are left
    out).
    """
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:  # pragma: no cover - matplotlib is a dependency
        return None
    fig = plt.figure(figsize=(12, 7))
    grid = fig.add_gridspec(2, 2, width_ratios=(1.0, 1.6))
    ax_xy = fig.add_subplot(grid[:, 0])
    ax_alt = fig.add_subplot(grid[0, 1])
    ax_err = fig.add_subplot(grid[1, 1], sharex=ax_alt)
    ax_xy.plot(ref_ned_m[:, 1], ref_ned_m[:, 0], "k--", label="reference")
    ax_xy.plot(pos_ned_m[:, 1], pos_ned_m[:, 0], "C0", label="vehicle")
    ax_xy.set_xlabel("east [m]")
    ax_xy.set_ylabel("north [m]")
    ax_xy.set_aspect("equal", adjustable="datalim")
    ax_xy.legend()
    ax_alt.plot(t_s, -ref_ned_m[:, 2], "k--", label="reference")
    ax_alt.plot(t_s, -pos_ned_m[:, 2], "C0", label="vehicle")
    ax_alt.axhline(0.0, color="saddlebrown", lw=1.0, label="ground")
    ax_alt.set_ylabel("altitude −z [m]")
    err = np.linalg.norm(pos_ned_m - ref_ned_m, axis=1)
    ax_err.plot(t_s, err, "C0")
    ax_err.set_xlabel("trajectory time [s]")
    ax_err.set_ylabel("3-D position error [m]")
    for ev, name in ((schedule.change_t_s, "dynamics change"),
                     (schedule.disturbance_t_s, "push")):
        if ev is not None:
            ax_alt.axvline(ev, color="k", ls=":", lw=0.8, label=name)
            ax_err.axvline(ev, color="k", ls=":", lw=0.8)
    tick = float(np.median(np.diff(t_s))) if t_s.size > 1 else 0.0
    _mark_events(ax_alt, ax_err, events, float(t_s[0]) if t_s.size else 0.0,
                 float(t_s[-1]) if t_s.size else 0.0, tick)
    ax_alt.legend(fontsize=8, loc="best")
    for a in (ax_alt, ax_err):
        a.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out_dir / TRACKING_PNG, dpi=100)
    plt.close(fig)
    log.info("wrote %s", out_dir / TRACKING_PNG)
    return TRACKING_PNG


def _mark_events(ax_alt: Any, ax_err: Any, events: Sequence[dict[str, Any]], t0: float,
                 t1: float, tick_s: float) -> None:
    """Shade the spans and mark the instants of ``events`` within [t0, t1] (trajectory time).

    A span covers at least one control period ``tick_s`` (a single limited tick is a span of
    one tick); an instant (no end) is a vertical line.
    """
    colours: dict[str, str] = {}
    for ev in events:
        start = ev.get("t_traj_s")
        if start is None or not t0 <= start <= t1:
            continue
        kind = str(ev.get("kind"))
        label = None if kind in colours else kind  # one legend entry per kind
        colour = colours.setdefault(kind, f"C{len(colours) + 1}")
        end = ev.get("t_traj_end_s")
        for a, lab in ((ax_alt, label), (ax_err, None)):
            if end is not None:
                a.axvspan(start, max(end, start) + tick_s, color=colour, alpha=0.25, lw=0,
                          label=lab)
            else:
                a.axvline(start, color=colour, lw=1.2, label=lab)
