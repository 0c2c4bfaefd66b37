"""Issue #7 item 6: signing end to end through the daemon, and the arming confirmation.

The vehicle is a ``SimVehicle`` the test runs itself, so to the daemon it is "not the built-in
simulator" (a real vehicle as far as it can tell).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import socket
from collections.abc import AsyncIterator
from typing import Any

import pytest

from pmpc_offboard.errors import LinkError
from pmpc_offboard.link.transport import SigningConfig
from pmpc_offboard.service.flight_config import FlightConfig
from pmpc_offboard.service.runner import fly
from sim_bridge.signing import SigningConfig as SimSigning
from sim_bridge.vehicle import LinkConfig, SimVehicle, VehicleConfig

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
async def external_vehicle(port: int, signing: SimSigning | None = None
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


async def test_signed_flight_end_to_end_with_the_key_from_a_0600_file(tmp_path, caplog):
    # GIVEN the key in a 0600 file and a strict signed vehicle link
    key_file = tmp_path / "mavlink.key"
    key_file.write_bytes(KEY)
    os.chmod(key_file, 0o600)
    signing = SigningConfig.from_file(key_file)
    port = _free_udp_port()
    with caplog.at_level(logging.DEBUG):
        async with external_vehicle(port, SimSigning(KEY)) as (veh, armed):
            res = await fly(_config(confirm_real_vehicle=True),
                            vehicle_uri=f"udpin://127.0.0.1:{port}", out_dir=tmp_path / "out",
                            signing=signing)
    # THEN the flight completed, armed once, and the vehicle dropped nothing as unsigned/forged
    assert res.ok, res.reason
    assert any(armed)
    assert veh.stats.drops["unsigned"] == 0 and veh.stats.drops["bad_signature"] == 0
    assert veh.stats.rx["SET_ATTITUDE_TARGET"] > 50
    # AND the key never appears in the logs or in the summary
    text = "\n".join(r.getMessage() for r in caplog.records)
    text += (tmp_path / "out" / "summary.json").read_text()
    for form in (KEY.hex(), KEY.hex().upper(), repr(KEY), str(list(KEY))):
        assert form not in text
    assert "hidden" in repr(signing) and KEY.hex() not in repr(signing)


async def test_a_daemon_with_the_wrong_key_never_commands_the_vehicle(tmp_path):
    # GIVEN a vehicle signing with KEY and a daemon holding another key
    port = _free_udp_port()
    async with external_vehicle(port, SimSigning(KEY)) as (veh, armed):
        # THEN the daemon drops every vehicle frame as forged and gives up: no vehicle found
        with pytest.raises(LinkError, match="bad_signature"):
            await fly(_config(confirm_real_vehicle=True),
                      vehicle_uri=f"udpin://127.0.0.1:{port}", out_dir=tmp_path,
                      signing=SigningConfig(bytes(32)))
    # AND the vehicle never received a command or a setpoint, and never armed
    assert not any(armed)
    assert veh.stats.rx["SET_ATTITUDE_TARGET"] == 0 and veh.stats.rx["COMMAND_LONG"] == 0


def test_key_file_readable_by_others_is_refused_and_env_key_works(tmp_path, monkeypatch):
    key_file = tmp_path / "k"
    key_file.write_bytes(KEY)
    os.chmod(key_file, 0o644)
    with pytest.raises(LinkError, match="chmod 600"):
        SigningConfig.from_file(key_file)
    monkeypatch.setenv("PMPC_MAVLINK_KEY", KEY.hex())
    cfg = SigningConfig.from_env()
    assert cfg.key == KEY and KEY.hex() not in repr(cfg)
