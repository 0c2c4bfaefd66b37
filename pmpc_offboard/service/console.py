"""The live console view (rich): phase, mode, tracking error, solve time, model, progress.

Optional (``fly(..., console=True)`` runs it in the flight's task group); refreshed at 4 Hz from
the flight's objects, read only, through the ``FlightView`` protocol (the console does not know
the flight's class).
"""

from __future__ import annotations

import asyncio
import math
from typing import Any, Protocol

from pmpc_offboard.service.control_loop import ControlLoop
from pmpc_offboard.service.flight_config import FlightConfig
from pmpc_offboard.service.plan import FlightPlan
from pmpc_offboard.service.state_assembly import StateAssembler
from pmpc_offboard.service.supervisor import Supervisor
from pmpc_offboard.service.vehicle_status import VehicleStatus


class FlightView(Protocol):
    """What the console reads of a flight (``service.flight.Flight`` is one)."""

    @property
    def cfg(self) -> FlightConfig:
        """The flight's configuration (its tracking duration)."""
        ...

    @property
    def loop(self) -> ControlLoop:
        """The control loop (last step, statistics, tracking error)."""
        ...

    @property
    def supervisor(self) -> Supervisor:
        """The supervisor (its phase)."""
        ...

    @property
    def status(self) -> VehicleStatus:
        """The vehicle's mode and arming state."""
        ...

    @property
    def assembler(self) -> StateAssembler:
        """The state assembly (vehicle time)."""
        ...

    @property
    def plan(self) -> FlightPlan:
        """The flight plan (trajectory time of a vehicle time)."""
        ...


def status_rows(flight: FlightView) -> list[tuple[str, str]]:
    """Return (label, value) rows describing the flight now (pure, testable)."""
    loop = flight.loop
    step: Any = loop.last_step
    stats = loop.stats
    solve_ms = stats.step_s[-1] * 1e3 if stats.step_s else math.nan
    pred = getattr(step, "onestep_pred_error_m", math.nan) if step is not None else math.nan
    source = str(getattr(step, "model_source", "-")) if step is not None else "-"
    version = getattr(step, "model_version", 0) if step is not None else 0
    return [
        ("phase", str(flight.supervisor.phase)),
        ("mode", f"{flight.status.mode} ({'armed' if flight.status.armed else 'disarmed'})"),
        ("vehicle time", f"{flight.assembler.vehicle_time_s:8.2f} s"),
        ("tracking error", f"{loop.last_error_m:6.3f} m"),
        ("solve time", f"{solve_ms:6.2f} ms"),
        ("model", f"{source} v{version}, pred. error {pred:.4f} m"),
        ("ticks / misses", f"{stats.ticks} / {stats.deadline_misses + stats.skipped_boundaries}"),
        ("stale / fallbacks", f"{stats.stale_events} / {stats.fallbacks}"),
    ]


def track_progress(flight: FlightView) -> float:
    """Return the fraction 0..1 of the trajectory flown."""
    t = flight.plan.trajectory_time_s(flight.assembler.vehicle_time_s)
    if t is None or not math.isfinite(t):
        return 0.0
    return float(min(max(t / flight.cfg.duration_s, 0.0), 1.0))


async def run_console(flight: FlightView, refresh_s: float = 0.25) -> None:
    """Show the live view until cancelled."""
    from rich.console import Group
    from rich.live import Live
    from rich.progress import BarColumn, Progress, TextColumn
    from rich.table import Table

    progress = Progress(
        TextColumn("trajectory"), BarColumn(), TextColumn("{task.percentage:>3.0f}%")
    )
    task = progress.add_task("track", total=1.0)

    def render() -> Group:
        table = Table(show_header=False, box=None)
        for k, v in status_rows(flight):
            table.add_row(k, v)
        progress.update(task, completed=track_progress(flight))
        return Group(table, progress)

    with Live(render(), refresh_per_second=int(1 / refresh_s)) as live:
        while True:
            await asyncio.sleep(refresh_s)
            live.update(render())
