"""Start-up compute margin: time a few MPC steps before arming and warn when 2x margin is missing.

Before the supervisor starts, the daemon builds a throwaway copy of the flight's parallel MPC
(the same MPC and learner configuration, nominal model, no training, no checkpoint) and times
``WARMUP_STEPS`` full steps (feedback and preparation: the controller's CPU per tick) on states
along the reference, on this computer. The first ``DISCARDED_STEPS`` are first-call costs and
are left out. The verdict compares the high percentile of the rest with the control period: a
step of more than half the period leaves less than ``MARGIN_FACTOR`` x margin, and the
daemon logs a warning naming the step time, the rate and what to do. ``summary.json`` records
the figures and the verdict (``step_margin``, docs/output-formats.md).

The probe plans with the nominal model; ticks that plan with a learned model (and its prior
band's nominal shadow) cost more, so the margin in flight is at most what is measured here.
In the built-in simulator's lockstep, vehicle time waits for every setpoint: a tick has no
wall-clock deadline, and no probe runs.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any, NamedTuple

import numpy as np

log = logging.getLogger(__name__)

#: the period must be at least this many times the high-percentile step time
MARGIN_FACTOR = 2.0
#: steps timed at start-up (about 7 ms each at N = 20 on a 2-core EPYC: ≈ 0.2 s in all)
WARMUP_STEPS = 25
#: the first steps (first solver calls, caches) are not counted
DISCARDED_STEPS = 5
#: the percentile of the counted step times the verdict uses
HIGH_PERCENTILE = 90.0

#: the ``step_margin`` table of a flight that ran no probe (lockstep)
NOT_CHECKED_LOCKSTEP: dict[str, Any] = {
    "checked": False,
    "reason": "lockstep: vehicle time waits for every setpoint, a tick has no wall deadline",
}


class StepTimes(NamedTuple):
    """Timed steps, in the order run: wall time and the stepping thread's CPU time [s]."""

    wall_s: Sequence[float]
    #: empty when not measured; wall much above CPU means the step waited for a CPU
    cpu_s: Sequence[float] = ()


@dataclass(frozen=True)
class StepMargin:
    """The start-up verdict: the measured step time against the control period."""

    rate_hz: float
    #: steps counted (after the discarded first ones)
    steps: int
    step_p50_ms: float
    #: the ``HIGH_PERCENTILE`` of the counted step times
    step_high_ms: float
    high_percentile: float
    period_ms: float
    #: period / high step time (inf for a zero step time)
    margin: float
    required_margin: float
    #: the margin is at least ``required_margin``
    ok: bool
    #: the highest rate at which the measured step keeps the required margin [Hz]
    max_rate_hz: float
    #: p50 of the counted steps' CPU time (None: not measured)
    step_cpu_p50_ms: float | None = field(default=None)

    def as_dict(self) -> dict[str, Any]:
        """Return summary.json's ``step_margin`` table (``checked`` true)."""
        d: dict[str, Any] = {"checked": True, **asdict(self)}
        for k in ("margin", "max_rate_hz"):
            if not math.isfinite(d[k]):
                d[k] = None
        return d


def judge_margin(
    step_times_s: Sequence[float],
    rate_hz: float,
    *,
    cpu_times_s: Sequence[float] = (),
    factor: float = MARGIN_FACTOR,
    discard: int = DISCARDED_STEPS,
    percentile: float = HIGH_PERCENTILE,
) -> StepMargin:
    """Return the verdict of step times [s] (in the order measured) at a control rate [Hz].

    The first ``discard`` times are left out (all are used if that would leave none); the
    margin is period / (``percentile`` of the rest) and is ok when >= ``factor``.
    ``cpu_times_s``: the same steps' CPU times, reported beside (their p50), not judged.
    Raises ValueError on no step times or a rate <= 0.
    """
    if rate_hz <= 0 or not math.isfinite(rate_hz):
        raise ValueError(f"rate_hz must be > 0, got {rate_hz!r}")
    times = np.asarray(step_times_s, dtype=float)
    if times.size == 0:
        raise ValueError("no step times to judge")
    cpu = np.asarray(cpu_times_s, dtype=float)
    if times.size > discard:
        times = times[discard:]
        cpu = cpu[discard:]
    high_s = float(np.percentile(times, percentile))
    period_s = 1.0 / rate_hz
    margin = period_s / high_s if high_s > 0 else math.inf
    return StepMargin(
        rate_hz=float(rate_hz),
        steps=int(times.size),
        step_p50_ms=float(np.percentile(times, 50)) * 1e3,
        step_high_ms=high_s * 1e3,
        high_percentile=float(percentile),
        period_ms=period_s * 1e3,
        margin=margin,
        required_margin=float(factor),
        ok=margin >= factor,
        max_rate_hz=1.0 / (factor * high_s) if high_s > 0 else math.inf,
        step_cpu_p50_ms=float(np.percentile(cpu, 50)) * 1e3 if cpu.size else None,
    )


def warning_text(m: StepMargin) -> str:
    """Return the start-up warning for a verdict that failed (what was measured, what to do)."""
    cpu = ("" if m.step_cpu_p50_ms is None
           else f", CPU time p50 {m.step_cpu_p50_ms:.1f} ms: the rest is waiting for a CPU")
    return (
        f"compute margin below {m.required_margin:g}x: the MPC step takes "
        f"{m.step_high_ms:.1f} ms (p{m.high_percentile:g} of {m.steps} warm-up steps; p50 "
        f"{m.step_p50_ms:.1f} ms{cpu}) against a {m.period_ms:.1f} ms period at {m.rate_hz:g} Hz "
        f"({m.margin:.2f}x). Ticks may miss their deadline under any other load: lower --rate "
        f"(this computer keeps {m.required_margin:g}x up to about {m.max_rate_hz:.0f} Hz), and "
        "check the rate with `pmpc-offboard bench --check-rate`")


def report_margin(m: StepMargin) -> None:
    """Log the verdict: a warning when the margin is short, else one info line."""
    if m.ok:
        log.info("compute margin %.1fx at %g Hz: MPC step p%g %.1f ms of a %.1f ms period",
                 m.margin, m.rate_hz, m.high_percentile, m.step_high_ms, m.period_ms)
    else:
        log.warning("%s", warning_text(m))


def time_steps(
    controller: Any,
    reference: Any,
    dt_s: float,
    n_steps: int = WARMUP_STEPS,
    clock: Callable[[], float] = time.perf_counter,
    cpu_clock: Callable[[], float] = time.thread_time,
) -> StepTimes:
    """Return the wall and CPU time [s] of ``n_steps`` calls of ``controller.step``.

    One period apart in vehicle time; ``clock`` and ``cpu_clock`` are read before and after
    each step.

    The states are the reference's own target states at t = k dt (a vehicle on its reference:
    the QP is as hard as on a tracked trajectory, not an artificial worst case).
    """
    t = np.arange(n_steps) * dt_s
    states = np.asarray(reference.target_states(t), dtype=float)
    wall: list[float] = []
    cpu: list[float] = []
    for k in range(n_steps):
        t0, c0 = clock(), cpu_clock()
        controller.step(states[k], float(t[k]))
        wall.append(clock() - t0)
        cpu.append(cpu_clock() - c0)
    return StepTimes(wall, cpu)


def probe_step_times(
    cfg: Any,
    reference: Any,
    model_params: Any = None,
    *,
    is_simulator: bool,
    n_steps: int = WARMUP_STEPS,
    clock: Callable[[], float] = time.perf_counter,
) -> StepTimes:
    """Build a throwaway parallel MPC like the flight's and time ``n_steps`` steps of it [s].

    ``controller_setup.build_controller`` with ``train=False``: the same MPC, nominal model
    and learner, no training (no worker thread) and no checkpoint; the flight's own
    controller and its experience pool are not touched.
    """
    from pmpc_offboard.service.controller_setup import build_controller

    pm, _ = build_controller(cfg, reference, model_params, is_simulator=is_simulator,
                             train=False)
    with pm:
        return time_steps(pm, reference, cfg.period_s, n_steps, clock)


def check_step_margin(measure: Callable[[], StepTimes], rate_hz: float) -> dict[str, Any]:
    """Measure (``measure()``: the timed steps), judge, log; return ``step_margin``'s table.

    A probe that raises is logged and recorded (``checked`` false, ``reason``): the check
    informs, it never stops a flight.
    """
    try:
        times = measure()
        m = judge_margin(times.wall_s, rate_hz, cpu_times_s=times.cpu_s)
    except Exception as exc:
        log.warning("compute margin not measured: %s", exc)
        return {"checked": False, "reason": f"probe failed: {type(exc).__name__}: {exc}"}
    report_margin(m)
    return m.as_dict()


__all__ = ["DISCARDED_STEPS", "HIGH_PERCENTILE", "MARGIN_FACTOR", "NOT_CHECKED_LOCKSTEP",
           "WARMUP_STEPS", "StepMargin", "StepTimes", "check_step_margin", "judge_margin",
           "probe_step_times", "report_margin", "time_steps", "warning_text"]
