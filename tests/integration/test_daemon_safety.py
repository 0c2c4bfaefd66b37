"""PX4 safety behaviour of the daemon against the built-in simulator over loopback UDP.

- a second client (pymavlink GCS) switches the vehicle out of OFFBOARD: the daemon stops sending
  setpoints within one period and never re-enters;
- telemetry cut 0.5 s: hold, then resume tracking; cut 3 s: the simulator's PX4-like failsafe
  acts, the daemon reports it and does not fight it;
- SIGINT mid-flight: lands, disarms and exits 0 with a complete log.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pmpc_offboard.service.flight import Flight
from pmpc_offboard.service.flight_outcome import Outcome, Phase
from pmpc_offboard.service.runner import SimHooks, fly
from tests.integration.test_daemon_flight import hover_config, track_errors_m
from tests.service.loopback import CutRelay, GroundStation
from tests.waiting import sim_seconds, until

pytestmark = pytest.mark.integration


@pytest.mark.timeout(120)
async def test_gcs_mode_switch_stops_setpoints_and_daemon_never_reenters(tmp_path):
    gcs = GroundStation()
    port = await gcs.start()
    sim_box: dict = {}
    seen: dict = {}

    async def operator(flight: Flight) -> None:
        await until(lambda: flight.supervisor.phase is Phase.TRACK, 60.0, "the track")
        vehicle = sim_box["v"]
        await sim_seconds(vehicle, 1.0)
        gcs.heartbeat()
        gcs.set_mode_hold()  # WHEN the ground station takes the vehicle to Hold
        await until(lambda: gcs.mode not in ("OFFBOARD", "UNKNOWN"), what="Hold", poll_s=0.001)
        seen["rx_at_switch"] = vehicle.stats.rx["SET_ATTITUDE_TARGET"]
        seen["sent_at_switch"] = flight.vehicle.setpoints_sent
        # the daemon saw it and stopped; 1 s of vehicle time later nothing more has come
        await until(lambda: flight.loop.off_reason is not None, what="the daemon to stop")
        await sim_seconds(vehicle, 1.0)
        seen["rx_later"] = vehicle.stats.rx["SET_ATTITUDE_TARGET"]
        seen["mode_later"] = gcs.mode
        gcs.land()  # the operator lands; the daemon only watches

    hooks = SimHooks(gcs_port=port, on_start=lambda v: sim_box.setdefault("v", v),
                     tasks=[operator])
    try:
        res = await fly(hover_config(duration_s=30.0, phase_timeout_s=10.0), vehicle_uri=None,
                        out_dir=tmp_path, sim_hooks=hooks)
    finally:
        gcs.close()
    # THEN at most the setpoint already in flight arrives after the switch, none later
    assert res.outcome is Outcome.TAKEN_OVER, res.reason
    assert seen["rx_later"] - seen["rx_at_switch"] <= 1, seen
    assert seen["mode_later"] != "OFFBOARD"  # the daemon did not switch back
    modes = [m for _, m in res.summary["mode_changes"]]
    assert modes.count("OFFBOARD") == 1
    assert "AUTO_LAND" in modes


@pytest.mark.timeout(120)
async def test_half_second_telemetry_cut_holds_then_resumes_tracking(tmp_path):
    relay = CutRelay()
    state: dict = {}

    async def cutter(flight: Flight) -> None:
        await until(lambda: flight.supervisor.phase is Phase.TRACK, 60.0, "the track")
        await sim_seconds(state["vehicle"], 0.5)
        state["ticks_before"] = flight.loop.stats.track_ticks
        relay.cut(0.5)  # WHEN telemetry is lost for 0.5 s
        await until(lambda: not relay.cutting, what="the end of the cut")
        state["ticks_after_cut"] = flight.loop.stats.track_ticks

    hooks = SimHooks(relay=relay.start, on_start=lambda v: state.setdefault("vehicle", v),
                     tasks=[cutter])
    try:
        res = await fly(hover_config(duration_s=4.0), vehicle_uri=None, out_dir=tmp_path,
                        sim_hooks=hooks)
    finally:
        relay.close()
    s = res.summary
    # THEN the daemon held (PX4 stayed in OFFBOARD: no failsafe) and then tracked to the end
    assert res.outcome is Outcome.COMPLETED, res.reason
    assert relay.dropped > 0
    assert s["stale_events"] >= 1 and s["stale_hold_ticks"] >= 3
    assert not s["stale_limit_hit"]
    modes = [m for _, m in s["mode_changes"]]
    assert modes.count("OFFBOARD") == 1
    assert modes[modes.index("OFFBOARD") + 1] == "AUTO_LAND"  # left OFFBOARD only to land
    assert s["track_ticks"] > state["ticks_after_cut"] + 20
    with (tmp_path / "controller.csv").open() as fh:
        err = track_errors_m(list(csv.DictReader(fh)))
    assert err.size > 100 and float(np.sqrt(np.mean(err**2))) < 0.5


@pytest.mark.timeout(180)
async def test_three_second_cut_lets_the_px4_failsafe_act_and_is_reported(tmp_path):
    relay = CutRelay()
    gcs = GroundStation()
    port = await gcs.start()
    state: dict = {}

    async def cutter(flight: Flight) -> None:
        await until(lambda: flight.supervisor.phase is Phase.TRACK, 60.0, "the track")
        await sim_seconds(state["vehicle"], 0.5)
        relay.cut(3.0)  # WHEN telemetry is lost for 3 s
        await until(lambda: not relay.cutting, what="the end of the cut")
        await until(lambda: gcs.mode not in ("OFFBOARD", "UNKNOWN"), what="the failsafe mode")
        state["failsafe_mode"] = gcs.mode
        state["sent_after_cut"] = flight.vehicle.setpoints_sent
        await sim_seconds(state["vehicle"], 1.0)
        state["sent_later"] = flight.vehicle.setpoints_sent
        gcs.heartbeat()
        gcs.land()  # the operator lands after the failsafe

    hooks = SimHooks(relay=relay.start, gcs_port=port,
                     on_start=lambda v: state.setdefault("vehicle", v), tasks=[cutter])
    try:
        res = await fly(hover_config(duration_s=30.0, phase_timeout_s=10.0), vehicle_uri=None,
                        out_dir=tmp_path, sim_hooks=hooks)
    finally:
        relay.close()
        gcs.close()
    s = res.summary
    # THEN the vehicle's own failsafe took over; the daemon reported it and stayed silent
    assert res.outcome is Outcome.FAILSAFE, res.reason
    assert s["stale_limit_hit"]
    # COM_OBL_RC_ACT 0 (PX4 default): Position mode; others: hold, land, RTL
    assert state["failsafe_mode"] in ("POSCTL", "AUTO_LOITER", "AUTO_LAND", "AUTO_RTL")
    assert state["sent_later"] == state["sent_after_cut"]
    modes = [m for _, m in s["mode_changes"]]
    assert modes.count("OFFBOARD") == 1


@pytest.mark.timeout(180)
def test_sigint_mid_flight_lands_and_exits_zero_with_a_complete_log(tmp_path):
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "pmpc_offboard.service", "--out", str(out),
           "--trajectory", "hover", "--duration", "60", "--scenario", "nominal"]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env=env, cwd=Path(__file__).resolve().parents[2])
    lines: list[str] = []
    try:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.append(line)
            if "phase track" in line:
                break
        # WHEN Ctrl-C arrives while tracking
        proc.send_signal(signal.SIGINT)
        rest, _ = proc.communicate(timeout=120)
        lines.append(rest)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    text = "".join(lines)
    # THEN it landed, disarmed, flushed the logs and exited 0
    assert proc.returncode == 0, text[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["outcome"] == "interrupted"
    phases = [p for _, p in summary["phases"]]
    assert "track" in phases and phases[-3:] == ["land", "disarm", "done"]
    with (out / "controller.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == (summary["ticks"] + summary["stale_hold_ticks"]
                         + summary["not_sent_ticks"])
    # (SIGINT may land between the switch to track and its first logged tick)
    assert rows[-1]["phase"] in ("hold", "track", "land")
