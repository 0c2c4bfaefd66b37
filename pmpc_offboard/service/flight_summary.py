"""summary.json of a flight: what the supervisor, the control loop and the link counted."""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Any

import numpy as np

from pmpc_offboard.metrics import PhaseSchedule, percentiles_ms, tracking_metrics
from pmpc_offboard.service.flight import Flight
from pmpc_offboard.service.flight_config import FlightConfig
from pmpc_offboard.service.flight_outcome import SupervisorReport


def schedule_for(cfg: FlightConfig, is_simulator: bool) -> PhaseSchedule:
    """Return the metric phases of a flight: the scenario's events on the built-in simulator."""
    if not is_simulator:
        return PhaseSchedule(change_t_s=None, disturbance_t_s=None)
    from sim_bridge.core.scenario import named_scenario

    sc = named_scenario(cfg.scenario, seed=cfg.seed)
    change = list(getattr(sc, "change_times_s", ()))
    impulses = [e.t_s for e in sc.events if type(e).__name__ == "Impulse"]
    return PhaseSchedule(
        change_t_s=min(change) if change else None,
        disturbance_t_s=min(impulses) if impulses else None,
    )


def summarize(flight: Flight, report: SupervisorReport, schedule: PhaseSchedule) -> dict[str, Any]:
    """Return summary.json's content (metric names as the reproduction's, ``metrics.py``)."""
    st = flight.loop.stats
    out: dict[str, Any] = {
        "outcome": str(report.outcome),
        "reason": report.reason,
        "phases": [[t if math.isfinite(t) else None, p] for t, p in report.phases],
        "mode_changes": [[t if math.isfinite(t) else None, m]
                         for t, m in flight.status.mode_changes],
        "config": jsonable(dataclasses.asdict(flight.cfg)),
        "rate_hz": flight.cfg.rate_hz,
        "interface": str(flight.cfg.interface),
        "ticks": st.ticks,
        "track_ticks": st.track_ticks,
        "tick_latency_ms": percentiles_ms(st.latencies_s),
        "step_time_ms": percentiles_ms(st.step_s),
        "deadline_misses": st.deadline_misses + st.skipped_boundaries,
        # over every tick boundary the loop should have served (ticks + those lost while busy)
        "deadline_miss_fraction": (
            (st.deadline_misses + st.skipped_boundaries) / (st.ticks + st.skipped_boundaries)
            if st.ticks else None
        ),
        "late_ticks": st.deadline_misses,
        # the MPC step timed before arming against the control period (step_margin.py)
        "step_margin": flight.step_margin,
        "skipped_boundaries": st.skipped_boundaries,
        "learner_updates": int(getattr(flight.pmpc, "fits", 0)),
        # the experience pool's and gate's counters (transitions skipped, transients dropped...)
        "learner": flight.pmpc.counters(),
        "checkpoint": flight.checkpoint,
        "model_versions": sorted(st.model_versions),
        "fallbacks": st.fallbacks,
        # steps over their budget (the plan's input flown instead) and unchanged re-sends that
        # kept the setpoint stream within one period while a step ran
        "step_overruns": st.step_overruns,
        "keepalives": st.keepalives,
        "not_sent_ticks": st.not_sent_ticks,
        "step_errors": st.step_errors,
        "safety_limited": dict(st.safety_limited),
        "stale_events": st.stale_events,
        "stale_hold_ticks": st.stale_hold_ticks,
        # lockstep: samples left unanswered because the simulator was a step ahead
        "lockstep_resyncs": st.lockstep_resyncs,
        # safety events in time order (safety filter spans, stale holds, end of commanding...)
        "events": flight.loop.events.as_list(),
        "events_dropped": flight.loop.events.dropped,
        "resumed": report.resumed,
        "mission": flight.mission_info,
        "stale_limit_hit": report.stale_limit_hit,
        # ground contact and altitude-floor breaches while tracking (ground_watch.py)
        "safety": _safety_summary(flight),
        "telemetry_dropped": dict(flight.assembler.dropped),
        "link": flight.client.link.stats.as_dict(),
        # MAVLink 2 signing of the daemon's link (None: unsigned): frames verified, drops by reason
        "signing": _signing_summary(flight.client.link),
        "wall_time_s": time.monotonic() - flight.t_wall_start,
    }
    if flight.loop.track_log:
        t, pos, ref = track_arrays(flight)
        out.update(tracking_metrics(t, pos, ref, schedule))
    else:
        out["rmse_m"] = {}
    return out


def track_arrays(flight: Flight) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return (t_traj_s (T,), pos_ned_m (T, 3), ref_ned_m (T, 3)) of the ticks flown tracking."""
    rows = flight.loop.track_log
    return (np.array([r[0] for r in rows]), np.array([r[1] for r in rows]),
            np.array([r[2] for r in rows]))


def _safety_summary(flight: Flight) -> dict[str, Any]:
    """Return summary.json's ``safety`` table: the ground watch and the hover estimate."""
    loop = flight.loop
    out: dict[str, Any] = (loop.ground_watch.summary() if loop.ground_watch is not None
                           else {"events": []})
    out["safety_stop"] = loop.safety_event.is_set()
    est = loop.hover_estimator
    if est is not None and loop.last_state is not None:
        prior = float(flight.nominal.trim_input(loop.last_state.x)[0])
        out["hover_thrust_prior_norm"] = prior
        out["hover_thrust_estimate_norm"] = est.hover_thrust(prior)
    return out


def _signing_summary(link: Any) -> dict[str, Any] | None:
    state = getattr(link, "signing", None)
    return None if state is None else state.summary()


def jsonable(v: Any) -> Any:
    """Return ``v`` as JSON can hold it: str keys, lists, None for non-finite floats, else str."""
    if isinstance(v, dict):
        return {str(k): jsonable(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [jsonable(x) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, int | float | str | bool) or v is None:
        return v
    return str(v)

