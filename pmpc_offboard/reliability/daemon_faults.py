"""Link faults through the daemon: ``fly()`` over an :class:`ImpairedRelay`, judged per impairment.

:func:`run_link_fault` flies the built-in simulator (real time, so an outage is an outage of
vehicle time too) through the relay, optionally starts an outage ``outage_at_s`` after the
track phase begins, samples the simulated autopilot every 20 ms (mode, armed, failsafe) and
returns a :class:`LinkFaultOutcome`: tracking RMSE / worst error from the control loop's track
log, OFFBOARD entries, arm events, the failsafe seen and the daemon's outcome. The simulator's
offboard-loss action is LAND (COM_OBL_RC_ACT 4), so a flight that loses the link ends.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pmpc_offboard.errors import ConfigError
from pmpc_offboard.reliability.relay import ImpairedRelay, LinkImpairment

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class LinkFaultCase:
    """One daemon flight through an impaired link."""

    name: str
    impairment: LinkImpairment = field(default_factory=LinkImpairment)
    #: [s] outage length (None: none)
    outage_s: float | None = None
    #: [s] after the start of the track phase (wall time) the outage starts
    outage_at_s: float = 1.0
    #: [s] track length
    duration_s: float = 4.0
    #: [Hz] control rate of the daemon
    rate_hz: float = 50.0
    trajectory: str = "hover"
    #: learn online (the product default); False flies the nominal MPC, so the learner's
    #: flight-to-flight variance does not mask the link's effect on tracking
    learning: bool = False
    seed: int = 0

    def __post_init__(self) -> None:
        if self.outage_s is not None and not (math.isfinite(self.outage_s) and self.outage_s > 0):
            raise ConfigError(f"outage_s must be > 0 or None, got {self.outage_s!r}")
        if not (math.isfinite(self.duration_s) and self.duration_s > 0):
            raise ConfigError(f"duration_s must be > 0, got {self.duration_s!r}")


@dataclass
class LinkFaultOutcome:
    """What happened in one :class:`LinkFaultCase` flight."""

    name: str
    #: the daemon's Outcome value and reason
    outcome: str = ""
    reason: str = ""
    #: [m] tracking RMSE / worst error over the track log (NaN: no track ticks)
    rmse_m: float = math.nan
    max_error_m: float = math.nan
    #: times the vehicle entered OFFBOARD / got armed (must be 1 and 1)
    offboard_entries: int = 0
    arm_events: int = 0
    #: the simulated autopilot's failsafe seen (e.g. 'offboard_loss') or None
    failsafe: str | None = None
    #: modes the vehicle went through, in order (consecutive duplicates removed)
    modes: list[str] = field(default_factory=list)
    #: the daemon's stale-hold ticks and whether it stopped at the stale limit
    stale_hold_ticks: int = 0
    stale_limit_hit: bool = False
    #: relay counters
    relay: dict[str, int] = field(default_factory=dict)
    #: the vehicle ended disarmed on the ground
    landed_disarmed: bool = False


def _flight_config(case: LinkFaultCase) -> Any:
    from pmpc_offboard.service.flight_config import FlightConfig

    params: dict[str, Any] = {"pos_ned_m": (0.0, 0.0, -1.0)} if case.trajectory == "hover" else {}
    return FlightConfig(
        rate_hz=case.rate_hz,
        trajectory=case.trajectory,
        trajectory_params=params,
        duration_s=case.duration_s,
        scenario="nominal",
        seed=case.seed,
        sim_time_mode="realtime",
        track_start_s=None,
        pmpc={} if case.learning else {"model_selection": "nominal", "train_every_ticks": 0},
    )


async def run_link_fault(case: LinkFaultCase, out_dir: Path) -> LinkFaultOutcome:
    """Fly ``case`` with the daemon over the relay and return its outcome (module docstring)."""
    from pmpc_offboard.service.runner import SimHooks, fly

    relay = ImpairedRelay(case.impairment, seed=case.seed)
    out = LinkFaultOutcome(case.name)
    holder: dict[str, Any] = {}
    samples: list[tuple[str, bool, str | None]] = []

    def on_start(vehicle: Any) -> None:
        holder["vehicle"] = vehicle
        vehicle.simulation.autopilot.set_param("COM_OBL_RC_ACT", 4)  # offboard loss -> LAND

    async def watch(flight: Any) -> None:
        holder["flight"] = flight
        track_t0: float | None = None
        loop = asyncio.get_running_loop()
        while True:
            veh = holder.get("vehicle")
            if veh is not None:
                ap = veh.simulation.autopilot
                samples.append((str(ap.mode), bool(ap.armed), ap.failsafe))
            phase = str(getattr(flight.supervisor, "phase", ""))
            if track_t0 is None and phase == "track":
                track_t0 = loop.time()
            if (case.outage_s is not None and track_t0 is not None and not relay.outages
                    and loop.time() - track_t0 >= case.outage_at_s):
                relay.outage(case.outage_s)
            await asyncio.sleep(0.02)

    hooks = SimHooks(relay=relay.start, on_start=on_start, tasks=[watch])
    try:
        res = await fly(_flight_config(case), vehicle_uri=None, out_dir=out_dir, sim_hooks=hooks)
    finally:
        relay.close()
    out.outcome = str(res.outcome)
    out.reason = res.reason
    flight = holder.get("flight")
    if flight is not None and flight.loop.track_log:
        err = np.array([float(np.linalg.norm(p - r)) for _, p, r in flight.loop.track_log])
        out.rmse_m = float(np.sqrt(np.mean(err**2)))
        out.max_error_m = float(err.max())
        out.stale_hold_ticks = int(flight.loop.stats.stale_hold_ticks)
        out.stale_limit_hit = flight.loop.off_reason == "stale_limit"
    prev_mode, prev_armed = "", False
    for mode, armed, fs in samples:
        if mode != prev_mode:
            out.modes.append(mode)
            if mode == "OFFBOARD":
                out.offboard_entries += 1
        if armed and not prev_armed:
            out.arm_events += 1
        if fs and out.failsafe is None:
            out.failsafe = fs
        prev_mode, prev_armed = mode, armed
    veh = holder.get("vehicle")
    if veh is not None:
        with contextlib.suppress(Exception):
            out.landed_disarmed = (not veh.simulation.autopilot.armed
                                   and bool(veh.simulation.on_ground))
    out.relay = dict(relay.counts)
    return out


def standard_link_cases(duration_s: float = 4.0) -> list[LinkFaultCase]:
    """Return the standard impairments (loss, latency, reordering, outages), the clean run first."""
    return [
        LinkFaultCase("clean", duration_s=duration_s),
        LinkFaultCase("loss_10pct", LinkImpairment(loss=0.10), duration_s=duration_s),
        LinkFaultCase("loss_30pct", LinkImpairment(loss=0.30), duration_s=duration_s),
        LinkFaultCase("latency_50ms_jitter", LinkImpairment(latency_s=0.05, jitter_s=0.02),
                      duration_s=duration_s),
        LinkFaultCase("reorder_20pct", LinkImpairment(reorder=0.2), duration_s=duration_s),
        LinkFaultCase("outage_0.3s", outage_s=0.3, duration_s=duration_s),
        LinkFaultCase("outage_2s", outage_s=2.0, duration_s=duration_s),
        LinkFaultCase("outage_10s", outage_s=10.0, duration_s=duration_s),
    ]


def format_link_table(outcomes: list[LinkFaultOutcome]) -> list[str]:
    """Return the link-fault table (RMSE against the clean run, first row)."""
    clean = outcomes[0].rmse_m if outcomes else math.nan
    head = (f"{'impairment':22s} {'outcome':11s} {'rmse':>6s} {'x clean':>7s} {'max':>6s} "
            f"{'offb':>4s} {'arms':>4s} {'stale':>5s} failsafe / modes")
    lines = [head, "-" * len(head)]
    for o in outcomes:
        ratio = o.rmse_m / clean if clean and math.isfinite(clean) else math.nan
        lines.append(f"{o.name:22s} {o.outcome:11s} {o.rmse_m:6.3f} {ratio:7.2f} "
                     f"{o.max_error_m:6.3f} {o.offboard_entries:4d} {o.arm_events:4d} "
                     f"{o.stale_hold_ticks:5d} {o.failsafe} {'>'.join(o.modes)}")
    return lines
