"""Control-loop benchmark: tick latency and deadline misses in real-time loopback flight.

The simulator runs in its own process (``python -m sim_bridge run``, real time, paper scenario),
as PX4 SITL would, and the daemon flies it over loopback UDP with the learner training in its
worker thread. Latency is telemetry received -> setpoint sent, per tick (``ControlLoop``).
``tools/bench_loop.py`` is the thin command line over :func:`bench_loop`.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import socket
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

from pmpc_offboard.bench.load import load_condition, stop_process
from pmpc_offboard.service.flight_config import FlightConfig
from pmpc_offboard.service.flight_summary import schedule_for
from pmpc_offboard.service.runner import fly

log = logging.getLogger(__name__)

#: [s] simulator time at which tracking (and the scenario's clock) starts: enough for the
#: daemon to start (imports), connect, take off and reach the helix start on this machine
BENCH_TRACK_START_S = 16.0


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


async def bench_loop(
    rate_hz: float = 50.0,
    duration_s: float = 20.0,
    *,
    step_in_thread: bool = True,
    out_dir: Path | None = None,
    scenario: str = "paper",
    track_start_s: float = BENCH_TRACK_START_S,
    controller_process: bool = True,
) -> dict[str, Any]:
    """Fly ``duration_s`` of the helix at ``rate_hz`` against a real-time simulator process.

    Returns the figures: tick latency p50/p99/max in ms, deadline misses (count and fraction),
    step time, learner updates, outcome, the daemon's start-up step margin.
    """
    port = _free_udp_port()
    gcs_sink = _free_udp_port()  # the simulator's GCS link sends here; nobody listens
    cmd = [
        sys.executable, "-m", "sim_bridge", "run",
        "--offboard-uri", f"udpout://127.0.0.1:{port}",
        "--gcs-uri", f"udpout://127.0.0.1:{gcs_sink}",
        "--speed", "1", "--scenario", scenario, "--no-status",
        # the scenario clock starts when tracking does (the daemon holds until then), so its
        # events fall at the same trajectory times as in the in-process reproduction
        "--scenario-start", f"{track_start_s:g}",
    ]
    # The simulator must outlive no flight: started here, terminated in ``finally``.
    proc = subprocess.Popen(  # noqa: ASYNC220 - starting a process does not block
        cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    tmp = None
    if out_dir is None:
        tmp = tempfile.TemporaryDirectory(prefix="bench_loop_")
        out_dir = Path(tmp.name)
    try:
        cfg = FlightConfig(
            rate_hz=rate_hz,
            duration_s=duration_s,
            confirm_real_vehicle=True,  # a separate process: the daemon cannot tell it is a sim
            track_start_s=track_start_s,
            scenario=scenario,  # not used on the link: names the phases of the metrics
            step_in_thread=step_in_thread,
            controller_process=controller_process,
            overrun_abort_fraction=2.0,  # measure, do not abort
        )
        # the daemon cannot know a separate simulator's scenario: the bench names its phases
        res = await fly(cfg, vehicle_uri=f"udpin://127.0.0.1:{port}", out_dir=out_dir,
                        metric_schedule=schedule_for(cfg, is_simulator=True))
        s = res.summary
        return {
            "rate_hz": rate_hz,
            "step_in_thread": step_in_thread,
            "controller_process": controller_process,
            "outcome": str(res.outcome),
            "reason": res.reason,
            "ticks": s["ticks"],
            "tick_latency_ms": s["tick_latency_ms"],
            "step_time_ms": s["step_time_ms"],
            "deadline_misses": s["deadline_misses"],
            "deadline_miss_fraction": s["deadline_miss_fraction"],
            "late_ticks": s["late_ticks"],
            "skipped_boundaries": s["skipped_boundaries"],
            "learner_updates": s["learner_updates"],
            "rmse_m": s.get("rmse_m"),
            "max_err_m": s.get("max_err_m"),
            "step_overruns": s.get("step_overruns"),
            "keepalives": s.get("keepalives"),
            # the daemon's start-up step timing against the period (service/step_margin.py)
            "step_margin": s.get("step_margin"),
        }
    finally:
        stop_process(proc)
        if tmp is not None:
            with contextlib.suppress(OSError):
                tmp.cleanup()


def run(
    rates_hz: list[float], duration_s: float, step_in_thread: bool,
    controller_process: bool | None = True, keep_dir: Path | None = None,
    load: str = "idle",
) -> list[dict[str, Any]]:
    """Run :func:`bench_loop` for each rate, one after the other, under a load condition.

    ``controller_process`` None: each rate twice, the controller in a child process and in the
    daemon's own step thread (the ratio of one run on one machine). ``keep_dir``: keep each
    flight's directory (summary, controller.csv, tlog) under it, named by rate and placement;
    None: temporary. ``load``: ``load.LOAD_CONDITIONS`` (idle, busy-core, one-core), held for
    all the flights; each result names it.
    """
    with load_condition(load) as info:
        rows = _run(rates_hz, duration_s, step_in_thread, controller_process, keep_dir)
    return [{**r, "load": info} for r in rows]


def _run(
    rates_hz: list[float], duration_s: float, step_in_thread: bool,
    controller_process: bool | None, keep_dir: Path | None,
) -> list[dict[str, Any]]:
    modes = [True, False] if controller_process is None else [controller_process]

    def flight_dir(rate: float, process: bool) -> Path | None:
        if keep_dir is None:
            return None
        return Path(keep_dir) / f"{rate:g}hz_{'process' if process else 'thread'}"

    return [asyncio.run(bench_loop(r, duration_s, step_in_thread=step_in_thread,
                                   controller_process=m, out_dir=flight_dir(r, m)))
            for r in rates_hz for m in modes]
