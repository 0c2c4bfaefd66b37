"""Signing end to end through the daemon and the simulator, and the arming confirmation.

Some vehicles are a ``SimVehicle`` the test runs itself, so to the daemon they are "not the
built-in simulator" (a real vehicle as far as it can tell); the others are the built-in simulator
``fly`` starts, signed with the daemon's key.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import os
import socket
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import pytest

from pmpc_offboard import cli as pmpc_cli
from pmpc_offboard.errors import ConfigError, LinkError
from pmpc_offboard.link.signing import (
    DROP_CHECKS,
    Check,
    SigningConfig,
    SigningState,
    frame_is_signed,
    signing_timestamp_now,
)
from pmpc_offboard.reliability.fuzz import FrameFuzzer
from pmpc_offboard.service.flight import Flight
from pmpc_offboard.service.flight_config import FlightConfig
from pmpc_offboard.service.runner import SimHooks, fly
from sim_bridge import cli as sim_cli
from sim_bridge.mavlink.vehicle import LinkConfig, SimVehicle, VehicleConfig

pytestmark = [pytest.mark.integration, pytest.mark.timeout(180)]

KEY = bytes(range(100, 132))


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _config(**over: Any) -> FlightConfig:
    base: dict[str, Any] = dict(trajectory="hover", trajectory_params={"pos_ned_m": (0, 0, -1.0)},
                                duration_s=2.0, scenario="nominal", track_start_s=None,
                                connect_timeout_s=5.0)
    base.update(over)
    return FlightConfig(**base)


@contextlib.asynccontextmanager
async def external_vehicle(port: int, signing: SigningConfig | None = None
                           ) -> AsyncIterator[tuple[SimVehicle, list[bool]]]:
    """A simulator sending to the daemon's udpin ``port``; yields it and its armed samples."""
    lc = LinkConfig(f"udpout://127.0.0.1:{port}", "offboard", "onboard", signing=signing)
    armed: list[bool] = []
    async with SimVehicle(VehicleConfig(links=(lc,), seed=5)) as veh:
        async def sample() -> None:
            while True:
                armed.append(bool(veh.simulation.autopilot.armed))
                await asyncio.sleep(0.02)

        task = asyncio.create_task(sample())
        try:
            yield veh, armed
        finally:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task


async def test_never_arms_a_non_simulator_without_the_confirmation_flag(tmp_path):
    port = _free_udp_port()
    async with external_vehicle(port) as (veh, armed):
        res = await fly(_config(), vehicle_uri=f"udpin://127.0.0.1:{port}", out_dir=tmp_path)
    # THEN the flight was refused before arming, with a reason naming the flag
    assert not res.ok
    assert "confirm" in res.reason.lower()
    assert armed and not any(armed)
    assert not any(cmd == 400 for cmd, _ in veh.stats.acks), veh.stats.acks  # no ARM sent


async def test_a_daemon_with_the_wrong_key_never_commands_the_vehicle(tmp_path):
    # GIVEN a vehicle signing with KEY and a daemon holding another key
    port = _free_udp_port()
    async with external_vehicle(port, SigningConfig(KEY)) as (veh, armed):
        # THEN the daemon drops every vehicle frame as forged and gives up: no vehicle found
        with pytest.raises(LinkError, match="bad_signature"):
            await fly(_config(confirm_real_vehicle=True),
                      vehicle_uri=f"udpin://127.0.0.1:{port}", out_dir=tmp_path,
                      signing=SigningConfig(bytes(32)))
    # AND the vehicle never received a command or a setpoint, and never armed
    assert not any(armed)
    assert veh.stats.rx["SET_ATTITUDE_TARGET"] == 0 and veh.stats.rx["COMMAND_LONG"] == 0


def _key_file(path: Path, mode: int = 0o600) -> Path:
    path.write_bytes(KEY)
    os.chmod(path, mode)
    return path


def _tlog_frames(data: bytes) -> list[bytes]:
    """Return the frames of a .tlog (8-byte big-endian µs stamp, then one MAVLink 2 frame)."""
    frames, i = [], 0
    while i < len(data):
        start = i + 8
        n = 10 + data[start + 1] + 2 + (13 if data[start + 2] & 1 else 0)
        frames.append(data[start:start + n])
        i = start + n
    return frames


def test_fly_with_a_signing_key_flies_the_builtin_simulator_signed_in_lockstep(tmp_path):
    # GIVEN only a 0600 key file: no --connect, so the built-in simulator is flown (lockstep)
    key = _key_file(tmp_path / "mavlink.key")
    out = tmp_path / "out"
    # WHEN the command line flies with it
    code = pmpc_cli.main(["fly", "--signing-key", str(key), "--out", str(out), "--trajectory",
                          "hover", "--duration", "2", "--scenario", "nominal", "--no-console"])
    # THEN the flight completed, and every frame the daemon accepted had verified
    assert code == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["outcome"] == "completed"
    assert summary["config"]["sim_time_mode"] == "lockstep"
    sig = summary["signing"]
    assert sig["policy"] == "strict" and sig["verified"] == summary["link"]["frames_in"] > 1000
    assert sig["drops"] == {str(c): 0 for c in DROP_CHECKS}
    assert not any(summary["link"]["drops"].get(str(c)) for c in DROP_CHECKS)
    # AND every frame on the wire, both ways, is signed and verifies with the key
    frames = _tlog_frames((out / "flight.tlog").read_bytes())
    assert len(frames) == summary["link"]["frames_in"] + summary["link"]["frames_out"]
    assert all(frame_is_signed(f) for f in frames)
    check = SigningState(SigningConfig(KEY), timestamp=0)
    assert {check.check(f) for f in frames} == {Check.SIGNED}
    assert KEY.hex() not in (out / "summary.json").read_text()


async def test_10000_forged_frames_leave_a_signed_flight_unaffected(tmp_path, caplog):
    # GIVEN a signed lockstep flight of the built-in simulator, and for each end 10,000 correctly
    # framed frames signed without the key (seeded): the vehicle's ids towards the daemon, the
    # daemon's ids towards the vehicle, timestamps up to 10 min ahead, half of them harmful
    # (forced disarm, full thrust, a pilot "taking over", positions 30 m off)
    n_each = 10_000
    now = signing_timestamp_now()
    to_daemon = [FrameFuzzer(11, src_system=1, src_component=1, target_system=1)
                 .forged_signature(telemetry=True, now=now) for _ in range(n_each)]
    fz = FrameFuzzer(12, src_system=1, src_component=191, target_system=1)
    to_vehicle = [fz.forged_signature(now=now) for _ in range(n_each)]
    vehicles: list[SimVehicle] = []
    injected = {"daemon": 0, "vehicle": 0}

    async def attack(flight: Flight) -> None:
        # WHEN they arrive during the tracking phase, in bursts, through the same receive paths
        # as datagrams (the vehicle sees them from the daemon's own address)
        while str(flight.supervisor.phase) != "track":  # noqa: ASYNC110 - no event to wait on
            await asyncio.sleep(0.01)
        veh = vehicles[0]
        daemon_addr = next(iter(veh.peer_rates_hz(0)))
        for i in range(0, n_each, 100):
            for d, v in zip(to_daemon[i:i + 100], to_vehicle[i:i + 100], strict=True):
                flight.client.link.feed(d, datagram=True)
                veh.inject(0, daemon_addr, v)
            injected["daemon"] += 100
            injected["vehicle"] += 100
            await asyncio.sleep(0)

    caplog.set_level(logging.DEBUG)
    res = await fly(_config(duration_s=3.0, sim_time_mode="lockstep"), vehicle_uri=None,
                    out_dir=tmp_path, signing=SigningConfig.from_file(_key_file(tmp_path / "k")),
                    sim_hooks=SimHooks(on_start=vehicles.append, tasks=[attack]))
    # THEN the flight completed as a signed flight does, tracking as well as without an attack
    assert res.ok and res.outcome == "completed", res.reason
    assert injected == {"daemon": n_each, "vehicle": n_each}
    s = res.summary
    assert s["rmse_m"]["full"] is None or s["rmse_m"]["full"] < 0.3
    assert s["max_err_m"] is None or s["max_err_m"] < 0.5
    # AND every forged frame was dropped as bad_signature, nothing else: no genuine frame lost
    assert s["signing"]["drops"] == {**{str(c): 0 for c in DROP_CHECKS}, "bad_signature": n_each}
    assert s["signing"]["verified"] == s["link"]["frames_in"]
    veh = vehicles[0]
    assert {k: veh.stats.drops[k] for k in map(str, DROP_CHECKS)} == {
        **{str(c): 0 for c in DROP_CHECKS}, "bad_signature": n_each}
    assert veh.stats.rx["SET_ATTITUDE_TARGET"] > 100
    # AND the key never appears in the logs or in the summary
    text = "\n".join(r.getMessage() for r in caplog.records)
    text += (tmp_path / "summary.json").read_text()
    for form in (KEY.hex(), KEY.hex().upper(), repr(KEY), str(list(KEY))):
        assert form not in text


def test_a_key_file_others_may_read_is_refused_on_both_ends_with_one_message(tmp_path, capsys):
    key = _key_file(tmp_path / "k", 0o644)
    with pytest.raises(ConfigError) as exc:
        SigningConfig.from_file(key)
    message = str(exc.value)
    assert "chmod 600" in message and "0644" in message
    # the daemon: exit 2 (bad configuration) before anything flies
    assert pmpc_cli.main(["fly", "--signing-key", str(key), "--out", str(tmp_path / "o")]) == 2
    assert message in capsys.readouterr().err
    # the simulator: the same check, the same message, exit 2
    assert sim_cli.main(["run", "--signing-key-file", str(key), "--duration", "0.1"]) == 2
    err = capsys.readouterr().err
    assert message in err and KEY.hex() not in err


def test_the_environment_key_works_and_is_never_shown(monkeypatch):
    monkeypatch.setenv("PMPC_MAVLINK_KEY", KEY.hex())
    cfg = SigningConfig.from_env()
    assert cfg.key == KEY and KEY.hex() not in repr(cfg)
    monkeypatch.setenv("PMPC_MAVLINK_KEY", " ")
    with pytest.raises(ConfigError, match="empty"):
        SigningConfig.from_env()
