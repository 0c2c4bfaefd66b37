"""SIGKILL of the daemon mid-flight (a separate process), then a restart.

The vehicle is a ``SimVehicle`` in this process; the daemon is ``python -m
pmpc_offboard.service --connect udpin://127.0.0.1:P --confirm-real-vehicle``. After the kill
the simulator's offboard-loss failsafe (COM_OBL_RC_ACT = 4: LAND) must land the vehicle, and
the flight log must be readable up to the kill. The daemon flies at 25 Hz: what is tested is
its process's life, and a 40 ms period leaves its steps room on a loaded machine.
"""

from __future__ import annotations

import asyncio
import csv
import json
import math
import os
import signal
import socket
import sys
from pathlib import Path

import pytest

from pmpc_offboard.service.recorder import COLUMNS
from sim_bridge.mavlink.vehicle import LinkConfig, SimVehicle, VehicleConfig
from tests.realtime import skip_if_overrun
from tests.waiting import sim_seconds, until

pytestmark = [pytest.mark.integration, pytest.mark.timeout(180)]


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


async def _start_daemon(port: int, out: Path) -> asyncio.subprocess.Process:
    return await asyncio.create_subprocess_exec(
        sys.executable, "-m", "pmpc_offboard.service", "--connect", f"udpin://127.0.0.1:{port}",
        "--confirm-real-vehicle", "--trajectory", "hover", "--duration", "60", "--rate", "25",
        "--scenario", "nominal", "--out", str(out), "-q",
        stdout=asyncio.subprocess.DEVNULL, stderr=asyncio.subprocess.PIPE)


async def _was_commanding(mode_at_kill: str, proc: asyncio.subprocess.Process) -> None:
    """Check that the killed daemon was flying the vehicle in OFFBOARD when it was killed.

    A daemon that had logged a control-loop overrun (no CPU for its control rate on a loaded
    machine) lands the vehicle, perhaps with the LAND still on its way at the kill: the run is
    inconclusive, a skip that says so.
    """
    assert proc.stderr is not None
    log = (await proc.stderr.read()).decode(errors="replace")
    skip_if_overrun(log)
    assert mode_at_kill == "OFFBOARD", (
        f"the daemon left OFFBOARD ({mode_at_kill}) before the kill:\n{log[-2000:]}")


def _read_rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    # a kill may cut the very last line short; every line before it is complete
    if (rows and any(v is None for v in rows[-1].values())) or (rows and None in rows[-1]):
        rows = rows[:-1]
    return rows


async def test_sigkill_mid_flight_lands_by_failsafe_and_logs_stay_readable(tmp_path):
    port = _free_udp_port()
    lc = LinkConfig(f"udpout://127.0.0.1:{port}", "offboard", "onboard")
    out = tmp_path / "flight"
    async with SimVehicle(VehicleConfig(links=(lc,), seed=9)) as veh:
        ap = veh.simulation.autopilot
        ap.set_param("COM_OBL_RC_ACT", 4)
        proc = await _start_daemon(port, out)
        try:
            # GIVEN the daemon flying the vehicle in OFFBOARD for 1.5 s
            await until(lambda: str(ap.mode) == "OFFBOARD", 90.0, "OFFBOARD")
            await sim_seconds(veh, 1.5)
            assert proc.returncode is None
            # WHEN it is killed with SIGKILL (no clean-up at all)
            mode_at_kill = str(ap.mode)
            os.kill(proc.pid, signal.SIGKILL)
            await asyncio.wait_for(proc.wait(), 10.0)
            await _was_commanding(mode_at_kill, proc)
        finally:
            if proc.returncode is None:
                proc.kill()
                await proc.wait()
        # THEN PX4's offboard-loss failsafe lands the vehicle and it disarms
        rx_at_kill = veh.stats.rx["SET_ATTITUDE_TARGET"]
        await until(lambda: ap.failsafe == "offboard_loss", 30.0,
                    lambda: f"the offboard-loss failsafe (mode {ap.mode}, t {ap.t_s:.2f} s, "
                            f"{veh.stats.rx['SET_ATTITUDE_TARGET'] - rx_at_kill} setpoints "
                            f"since the kill, failure {veh.failure!r})")
        assert str(ap.mode) in ("AUTO.LAND", "AUTO.LOITER")
        await until(lambda: not ap.armed and veh.simulation.on_ground, 90.0, "landed+disarmed")
    assert proc.returncode == -signal.SIGKILL
    # AND the flight log is readable up to the kill: header + complete rows of finite setpoints
    rows = _read_rows(out / "controller.csv")
    assert len(rows) > 50
    assert tuple(rows[0].keys()) == COLUMNS
    assert {"approach", "hold", "track"} & {r["phase"] for r in rows}  # commanding OFFBOARD
    for r in rows:
        if r["kind"] != "not_sent":  # a step that ended after the switch off sent nothing
            assert math.isfinite(float(r["u_sent_0"]))


async def test_daemon_restart_mid_flight_does_not_arm_twice(tmp_path):
    port = _free_udp_port()
    lc = LinkConfig(f"udpout://127.0.0.1:{port}", "offboard", "onboard")
    async with SimVehicle(VehicleConfig(links=(lc,), seed=10)) as veh:
        ap = veh.simulation.autopilot
        ap.set_param("COM_OBL_RC_ACT", 5)  # offboard loss -> hold (LOITER): stays in the air
        arms = {"n": 0, "prev": False}

        async def count_arms() -> None:
            while True:
                if ap.armed and not arms["prev"]:
                    arms["n"] += 1
                arms["prev"] = bool(ap.armed)
                await asyncio.sleep(0.02)

        counter = asyncio.create_task(count_arms())
        first = await _start_daemon(port, tmp_path / "first")
        try:
            await until(lambda: str(ap.mode) == "OFFBOARD", 90.0, "OFFBOARD")
            await sim_seconds(veh, 1.0)
            mode_at_kill = str(ap.mode)
            os.kill(first.pid, signal.SIGKILL)
            await first.wait()
            await _was_commanding(mode_at_kill, first)
            rx_at_kill = veh.stats.rx["SET_ATTITUDE_TARGET"]
            await until(lambda: ap.failsafe == "offboard_loss", 30.0,
                        lambda: f"the failsafe (mode {ap.mode}, t {ap.t_s:.2f} s, "
                                f"{veh.stats.rx['SET_ATTITUDE_TARGET'] - rx_at_kill} setpoints "
                                f"since the kill, failure {veh.failure!r})")
            assert ap.armed and veh.simulation.autopilot.in_air
            # WHEN a new daemon is started against the hovering vehicle
            second = await _start_daemon(port, tmp_path / "second")
            try:
                # it finds the vehicle armed and refuses it (no --resume-airborne)
                await asyncio.wait_for(second.wait(), 90.0)
            finally:
                if second.returncode is None:
                    second.kill()
                    await second.wait()
            await sim_seconds(veh, 0.5)  # anything it might have sent has arrived
        finally:
            counter.cancel()
            if first.returncode is None:
                first.kill()
                await first.wait()
    # THEN the second daemon refused the armed vehicle and ended with exit status 1
    assert second.returncode == 1
    summary = json.loads((tmp_path / "second" / "summary.json").read_text())
    assert summary["outcome"] == "aborted" and "already armed" in summary["reason"]
    assert summary["phases"][-1][1] == "aborted"
    # AND the vehicle was armed exactly once, and holds in the air where the failsafe left it
    assert arms["n"] == 1
    assert ap.armed and veh.simulation.autopilot.in_air and str(ap.mode) == "AUTO.LOITER"
