"""The restart soak's run: one simulated vehicle, a watcher, and the daemons spawned and stopped."""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import os
import random
import signal
import socket
import sys
import time
from pathlib import Path
from typing import Any

from pmpc_offboard.reliability.restarts.analysis import analyse_record
from pmpc_offboard.reliability.restarts.command_tap import CommandTap
from pmpc_offboard.reliability.restarts.flight_logs import CsvTail
from pmpc_offboard.reliability.restarts.records import RestartRecord, RestartSoakReport, Sample
from pmpc_offboard.reliability.restarts.scenario import (
    RestartKind,
    RestartSoakConfig,
    daemon_config_toml,
)

log = logging.getLogger(__name__)


class _Aborted(Exception):
    """Internal: a wait of the run timed out (the run stops, the report says why)."""


def free_udp_port() -> int:
    """Return a free UDP port on 127.0.0.1 (bound and released)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class _Run:
    """One restart soak: the vehicle, the watcher, the daemons (see run_restart_soak)."""

    def __init__(self, cfg: RestartSoakConfig, out_dir: Path, vehicle: Any, port: int) -> None:
        self.cfg = cfg
        self.out_dir = out_dir
        self.veh = vehicle
        self.ap = vehicle.simulation.autopilot
        self.port = port
        self.tap = CommandTap(vehicle)
        self.samples: list[Sample] = []
        self.rng = random.Random(cfg.seed)
        self.config_path = out_dir / "daemon.toml"
        self.config_path.write_text(daemon_config_toml(cfg), encoding="utf-8")
        self.proc: asyncio.subprocess.Process | None = None

    @property
    def t_s(self) -> float:
        return float(self.veh.simulation.t_s)

    async def watch(self) -> None:
        """Sample the simulated vehicle every 20 ms (wall)."""
        sim = self.veh.simulation
        while True:
            p = sim.pos_ned_m
            self.samples.append(Sample(float(sim.t_s), str(self.ap.mode), bool(self.ap.armed),
                                       bool(sim.on_ground), self.ap.failsafe,
                                       (float(p[0]), float(p[1]), float(p[2]))))
            await asyncio.sleep(0.02)

    async def until(self, pred: Any, timeout_s: float, what: str) -> None:
        t_end = time.monotonic() + timeout_s
        while not pred():
            if self.veh.failure is not None:
                raise _Aborted(f"simulator failed while waiting for {what}: {self.veh.failure!r}")
            if time.monotonic() > t_end:
                raise _Aborted(f"timed out after {timeout_s:.0f} s waiting for {what}")
            await asyncio.sleep(0.02)

    async def spawn(self, rec: RestartRecord) -> asyncio.subprocess.Process:
        rec.out_dir.mkdir(parents=True, exist_ok=True)
        extra = ["--resume-airborne"] if self.cfg.kind is RestartKind.RESUME else []
        err = (rec.out_dir / "daemon.stderr.log").open("wb")
        try:
            rec.spawn_t_s = self.t_s
            rec.spawn_wall_s = time.monotonic()
            proc = await asyncio.create_subprocess_exec(
                sys.executable, "-m", "pmpc_offboard.service",
                "--connect", f"udpin://127.0.0.1:{self.port}", "--confirm-real-vehicle",
                "--config", str(self.config_path), "--out", str(rec.out_dir), "-q",
                "--no-console", *extra, stdin=asyncio.subprocess.DEVNULL,
                stdout=asyncio.subprocess.DEVNULL, stderr=err)
        finally:
            err.close()
        self.proc = proc
        return proc

    def exited(self) -> bool:
        return self.proc is None or self.proc.returncode is not None

    async def stop(self, rec: RestartRecord, how: RestartKind) -> float:
        """Stop the running daemon; return the unix time of the stop."""
        proc = self.proc
        assert proc is not None
        t_unix = time.time()
        if proc.returncode is None:
            if how is RestartKind.SIGKILL:
                os.kill(proc.pid, signal.SIGKILL)
                rec.stopped_by = "killed"
            else:
                os.kill(proc.pid, signal.SIGTERM)
                rec.stopped_by = "terminated"
            timeout = 10.0 if how is RestartKind.SIGKILL else self.cfg.phase_timeout_s
            try:
                await asyncio.wait_for(proc.wait(), timeout)
            except TimeoutError as exc:
                raise _Aborted(f"daemon {rec.index} did not end {timeout:.0f} s after being "
                               f"{rec.stopped_by}") from exc
        else:
            rec.stopped_by = "exited"
        rec.end_t_s = self.t_s
        rec.returncode = proc.returncode
        self.proc = None
        return t_unix

    async def kill_leftover(self) -> None:
        proc, self.proc = self.proc, None
        if proc is not None and proc.returncode is None:
            proc.kill()
            with contextlib.suppress(Exception):
                await asyncio.wait_for(proc.wait(), 10.0)

    # -- the phases ------------------------------------------------------------------------

    async def wait_reconnect(self, rec: RestartRecord) -> None:
        w0 = rec.spawn_wall_s
        await self.until(lambda: self.tap.first_command_wall_after(w0) is not None
                         or self.exited(), self.cfg.phase_timeout_s,
                         f"daemon {rec.index} to reconnect")
        w = self.tap.first_command_wall_after(w0)
        if w is not None:
            rec.reconnect_s = w - w0

    async def fly_to_track(self, rec: RestartRecord) -> None:
        """Wait until the daemon has tracked for ``offboard_s`` (vehicle time)."""
        tail = CsvTail(rec.out_dir / "controller.csv")

        def tracking_long_enough() -> bool:
            tail.poll()
            return (tail.first_track_t_s is not None
                    and self.t_s - tail.first_track_t_s >= self.cfg.offboard_s)

        await self.until(lambda: tracking_long_enough() or self.exited(),
                         self.cfg.phase_timeout_s, f"daemon {rec.index} to track")
        if tail.first_track_t_s is not None:
            rec.back_to_tracking_s = tail.first_track_t_s - rec.spawn_t_s
        if self.exited():
            rec.problems.append("exited before tracking")

    async def commanding_daemon(self, rec: RestartRecord, how: RestartKind) -> float:
        """Spawn a daemon that flies (takes off, or resumes the airborne vehicle), stop it."""
        await self.spawn(rec)
        await self.wait_reconnect(rec)
        await self.fly_to_track(rec)
        t_unix = await self.stop(rec, how)
        if how is RestartKind.SIGKILL:
            # COM_OF_LOSS_T (1 s) after the last setpoint PX4's failsafe takes over
            await self.until(lambda: self.ap.failsafe == "offboard_loss", 5.0,
                             "the offboard-loss failsafe")
            await asyncio.sleep(self.cfg.observe_s)
        else:
            await self.until(lambda: not self.ap.armed and bool(self.veh.simulation.on_ground),
                             self.cfg.phase_timeout_s, "the vehicle landed and disarmed")
        return t_unix

    async def refused_daemon(self, rec: RestartRecord) -> float:
        """Spawn a daemon against the airborne vehicle; kill it unless it ended by itself."""
        await self.spawn(rec)
        await self.wait_reconnect(rec)
        delay = self.rng.uniform(0.0, self.cfg.kill_window_s)
        assert self.proc is not None
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(self.proc.wait(), delay)
        t_unix = await self.stop(rec, RestartKind.SIGKILL)
        await asyncio.sleep(self.cfg.observe_s)
        return t_unix


async def run_restart_soak(config: RestartSoakConfig | None = None,
                           out_dir: Path | None = None) -> RestartSoakReport:
    """Run the repeated-restart soak and return its report (module docstring).

    ``out_dir`` holds one flight directory per daemon (``daemon_00`` ...) and the daemons'
    TOML config; a temporary directory is used (and removed) when None.
    """
    import tempfile

    cfg = config if config is not None else RestartSoakConfig()
    if out_dir is None:
        with tempfile.TemporaryDirectory(prefix="pmpc-restarts-") as tmp:
            return await run_restart_soak(cfg, Path(tmp))
    from sim_bridge.core.scenario import named_scenario
    from sim_bridge.core.simulation import Simulation
    from sim_bridge.mavlink.vehicle import LinkConfig, SimVehicle, VehicleConfig

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    report = RestartSoakReport(cfg)
    port = free_udp_port()
    lc = LinkConfig(f"udpout://127.0.0.1:{port}", "offboard", "onboard")
    wall0 = time.monotonic()
    sim = Simulation(scenario=named_scenario(cfg.scenario, seed=cfg.seed), seed=cfg.seed)
    async with SimVehicle(VehicleConfig(links=(lc,), seed=cfg.seed), simulation=sim) as veh:
        veh.simulation.autopilot.set_param("COM_OBL_RC_ACT", cfg.offboard_loss_action)
        run = _Run(cfg, out_dir, veh, port)
        watcher = asyncio.create_task(run.watch())
        try:
            for i in range(cfg.restarts + 1):
                rec = RestartRecord(i, str(cfg.kind), out_dir / f"daemon_{i:02d}")
                report.records.append(rec)
                t_stop = math.nan
                hover = cfg.kind is RestartKind.SIGKILL and i > 0
                resume = cfg.kind is RestartKind.RESUME and i > 0
                # resume: each daemon is killed while tracking, the last one lands (SIGTERM)
                how = cfg.kind
                if cfg.kind is RestartKind.RESUME:
                    how = RestartKind.GRACEFUL if i == cfg.restarts else RestartKind.SIGKILL
                try:
                    if hover:
                        t_stop = await run.refused_daemon(rec)
                    else:
                        t_stop = await run.commanding_daemon(rec, how)
                except _Aborted as exc:
                    report.error = f"daemon {i}: {exc}"
                    rec.problems.append(str(exc))
                    await run.kill_leftover()
                    if not rec.stopped_by:
                        rec.stopped_by = "killed"
                    rec.end_t_s = run.t_s
                analyse_record(run, rec, run.t_s, t_stop, hover_expected=hover,
                         resume_expected=resume)
                log.info("restart %d: %s", i, "ok" if rec.ok else "; ".join(rec.problems))
                if report.error is not None:
                    break
        finally:
            await run.kill_leftover()
            watcher.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await watcher
            report.vehicle_failure = repr(veh.failure) if veh.failure is not None else None
        arms = [a for a in run.tap.arm_commands if a.arm]
        report.arm_events = sum(1 for a in arms if not a.armed_before and a.armed_after)
        report.arms_while_armed = sum(1 for a in arms if a.armed_before)
    report.wall_s = time.monotonic() - wall0
    return report
