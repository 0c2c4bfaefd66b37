"""The simulator's signed links: verify first, drops by reason, peers, SETUP_SIGNING, the CLI."""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink

from pmpc_offboard.link.signing import (
    DROP_CHECKS,
    MAX_STREAMS,
    NEW_STREAM_WINDOW,
    SigningConfig,
    SigningMode,
    SigningState,
)
from sim_bridge import cli
from sim_bridge.mavlink.client import MavClient
from sim_bridge.mavlink.vehicle import LinkConfig, SimVehicle, VehicleConfig

pytestmark = [pytest.mark.integration, pytest.mark.timeout(60)]

KEY = bytes(range(32))
NEW = bytes(range(64, 96))
OTHER = bytes(range(1, 33))
MINUTE = 6_000_000
ACCEPTED = 0
#: the source address the tests' injected frames come from (never a socket: nothing is sent)
SENDER = ("127.0.0.1", 9)


async def _wait(cond: Callable[[], bool], timeout_s: float = 5.0) -> None:
    """Return once ``cond()`` holds (polled as the loop runs); TimeoutError after ``timeout_s``."""
    async with asyncio.timeout(timeout_s):
        while not cond():  # noqa: ASYNC110 - the condition is a counter of the vehicle
            await asyncio.sleep(0.005)


def packer(key: bytes | None, *, sysid: int = 255, compid: int = 190, link_id: int = 0,
           timestamp: int = 0) -> Any:
    """Return a pymavlink MAVLink that packs (and, with a key, signs) as one client stream."""
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    if key is not None:
        SigningState(SigningConfig(key, link_id=link_id), timestamp=timestamp).attach(mav)
    return mav


def pack(mav: Any, msg: Any) -> bytes:
    data = bytes(msg.pack(mav))
    mav.seq = (mav.seq + 1) % 256
    return data


def arm(mav: Any) -> bytes:
    return pack(mav, mavlink.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))


@contextlib.asynccontextmanager
async def udpin_vehicle(policy: SigningMode | SigningConfig | None = SigningMode.STRICT,
                        ) -> AsyncIterator[SimVehicle]:
    """A vehicle with one udpin link signed with KEY (``policy``), or unsigned (None)."""
    signing = policy if isinstance(policy, SigningConfig | None) else SigningConfig.for_mode(
        KEY, policy)
    link = LinkConfig("udpin://127.0.0.1:0", "offboard", "onboard", signing)
    async with SimVehicle(VehicleConfig(links=(link,), seed=1)) as vehicle:
        yield vehicle


def _clock(vehicle: SimVehicle) -> int:
    state = vehicle.link_signing(0)
    assert state is not None
    return state.timestamp


# ---------------------------------------------------------------- drop reasons


def _frame_dropped_for(reason: str, vehicle: SimVehicle, genuine: Any) -> bytes:
    """Return an ARM command the vehicle must drop for ``reason`` (preparation is injected)."""
    clock = _clock(vehicle)
    if reason == "unsigned":
        return arm(packer(None))
    if reason == "bad_signature":  # the genuine stream's ids, 60 s ahead, the wrong key
        return arm(packer(OTHER, timestamp=genuine.signing.timestamp + MINUTE))
    if reason == "replay":
        frame = pack(genuine, mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
        vehicle.inject(0, SENDER, frame)
        return frame
    if reason == "old_timestamp":
        return arm(packer(KEY, compid=55, timestamp=clock - NEW_STREAM_WINDOW - 1))
    assert reason == "too_many_streams"
    comp = 100
    state = vehicle.link_signing(0)
    assert state is not None
    while len(state.streams) < MAX_STREAMS:
        hb = pack(packer(KEY, compid=comp, timestamp=clock),
                  mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
        vehicle.inject(0, SENDER, hb)
        comp += 1
    return arm(packer(KEY, compid=comp, timestamp=clock))


@pytest.mark.parametrize("reason", [str(c) for c in DROP_CHECKS])
async def test_every_signing_drop_changes_nothing_and_is_counted_under_its_own_reason(
    reason: str,
) -> None:
    async with udpin_vehicle() as vehicle:
        # GIVEN a genuine client stream the vehicle has seen (a harmless request)
        genuine = packer(KEY, timestamp=_clock(vehicle))
        vehicle.inject(0, SENDER, pack(genuine, mavlink.MAVLink_param_request_read_message(
            1, 1, b"MPC_XY_VEL_MAX", -1)))
        frame = _frame_dropped_for(reason, vehicle, genuine)
        state = vehicle.link_signing(0)
        assert state is not None
        before = (state.streams, state.timestamp, dict(vehicle.stats.drops),
                  dict(vehicle.stats.rx), dict(vehicle.stats.acks))
        # WHEN an ARM command (or a replayed frame) arrives that fails signing
        vehicle.inject(0, SENDER, frame)
        # THEN the vehicle did not arm, answered nothing, recorded nothing, counted one drop
        assert not vehicle.simulation.autopilot.armed
        assert (state.streams, state.timestamp) == before[:2]
        assert dict(vehicle.stats.drops) == {**before[2], reason: 1}
        assert (dict(vehicle.stats.rx), dict(vehicle.stats.acks)) == before[3:]
        assert vehicle.signing_drops() == ((reason, 1),)
        assert f"sig-drops[{reason}:1]" in vehicle.status().line()
        # AND the genuine stream is obeyed as before
        vehicle.inject(0, SENDER, arm(genuine))
        assert vehicle.simulation.autopilot.armed


async def test_a_forged_future_frame_does_not_lock_out_the_signed_client() -> None:
    async with udpin_vehicle() as vehicle:
        addr = vehicle.addresses[0]
        async with MavClient(remote=addr, key=KEY, signing_timestamp=_clock(vehicle)) as client, \
                MavClient(remote=addr) as attacker:
            # GIVEN a signed client the vehicle answers
            assert await client.command(511, 32, 20_000) == ACCEPTED
            # WHEN an attacker sends one HEARTBEAT with the client's link id, sysid, compid (in
            # clear on the wire), a timestamp 60 s ahead of the client's and the wrong key
            assert client.signing is not None
            forged = packer(OTHER, sysid=255, compid=190, link_id=0,
                            timestamp=client.signing.timestamp + MINUTE)
            attacker.send_bytes(pack(forged, mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)))
            await _wait(lambda: vehicle.stats.drops["bad_signature"] == 1)
            # THEN every command of the genuine client after it is still answered
            for _ in range(20):
                assert await client.command(511, 32, 20_000) == ACCEPTED
            assert vehicle.signing_drops() == (("bad_signature", 1),)
            assert attacker.rx_datagrams == 0  # and the attacker got nothing back
            # AND what the vehicle sends is signed with the key
            assert client.checks["signed"] > 0 and client.checks["bad_signature"] == 0


# ---------------------------------------------------------------- peers


@pytest.mark.parametrize("unsigned_ids", [frozenset(), frozenset({0})],
                         ids=["strict", "strict-heartbeat-unsigned"])
async def test_an_unsigned_sender_never_becomes_a_peer_of_a_strict_link(
    unsigned_ids: frozenset[int],
) -> None:
    # a strict link may still let HEARTBEAT through unsigned (PX4 does): that admits nobody
    async with udpin_vehicle(SigningConfig(KEY, allow_unsigned=unsigned_ids)) as vehicle:
        addr = vehicle.addresses[0]
        async with MavClient(remote=addr, key=KEY, signing_timestamp=_clock(vehicle)) as owner, \
                MavClient(remote=addr) as intruder:
            # GIVEN an unsigned sender that keeps talking (heartbeats, a stream request, ARM)
            for _ in range(20):
                intruder.send(intruder.mav.heartbeat_encode(6, 8, 0, 0, 0))
            intruder.send(intruder.mav.command_long_encode(1, 1, 511, 0, 32, 20_000, 0, 0, 0, 0,
                                                           0))
            intruder.send(intruder.mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
            if unsigned_ids:
                await _wait(lambda: vehicle.stats.drops["unsigned"] == 2
                            and vehicle.stats.drops["not_a_peer"] == 20)
            else:
                await _wait(lambda: vehicle.stats.drops["unsigned"] == 22)
            # WHEN the signed owner is admitted and streams for a while
            assert await owner.command(511, 32, 10_000) == ACCEPTED
            owner.drain()
            n0 = owner.counts["LOCAL_POSITION_NED"]
            await _wait(lambda: owner.counts["LOCAL_POSITION_NED"] >= n0 + 50)
            # THEN the unsigned sender got nothing at all, and is no peer
            assert intruder.rx_datagrams == 0
            me = ("127.0.0.1", intruder.port)
            assert me in vehicle.candidates(0) and me not in vehicle.peer_rates_hz(0)
            assert ("127.0.0.1", owner.port) in vehicle.peer_rates_hz(0)
            assert not vehicle.simulation.autopilot.armed


async def test_allow_unsigned_links_still_take_unsigned_peers() -> None:
    async with udpin_vehicle(SigningMode.ALLOW_UNSIGNED) as vehicle, \
            MavClient(remote=vehicle.addresses[0]) as plain:
        # MAVSDK cannot sign: on an allow_unsigned link it is a peer and reads signed telemetry
        assert await plain.command(511, 32, 20_000) == ACCEPTED
        hb = await plain.recv("HEARTBEAT", 3.0)
        assert hb.get_msgbuf()[2] & mavlink.MAVLINK_IFLAG_SIGNED


# ---------------------------------------------------------------- SETUP_SIGNING


def _setup(mav: Any, key: bytes, timestamp: int) -> bytes:
    return pack(mav, mavlink.MAVLink_setup_signing_message(1, 1, list(key), timestamp))


@pytest.mark.parametrize(("policy", "reason"), [
    (SigningMode.STRICT, "unsigned"),
    (SigningMode.ALLOW_UNSIGNED, "untrusted_setup_signing"),
    (None, "untrusted_setup_signing"),
], ids=["strict", "allow_unsigned", "unsigned-link"])
async def test_setup_signing_from_an_unsigned_stream_is_ignored(
    policy: SigningMode | None, reason: str,
) -> None:
    async with udpin_vehicle(policy) as vehicle:
        # WHEN an unsigned stream sends a new key
        vehicle.inject(0, SENDER, _setup(packer(None), NEW, 0))
        # THEN it is dropped, counted, and the link keeps its key (or stays unsigned)
        assert vehicle.stats.drops[reason] == 1
        state = vehicle.link_signing(0)
        if state is None:
            return
        vehicle.inject(0, SENDER, arm(packer(NEW, timestamp=state.timestamp)))
        assert vehicle.stats.drops["bad_signature"] == 1 and not vehicle.simulation.autopilot.armed
        vehicle.inject(0, SENDER, arm(packer(KEY, compid=191, timestamp=state.timestamp)))
        assert vehicle.simulation.autopilot.armed


async def test_signed_setup_signing_installs_the_key_from_the_next_frame(
    caplog: pytest.LogCaptureFixture,
) -> None:
    caplog.set_level(logging.DEBUG)
    async with udpin_vehicle() as vehicle:
        addr = vehicle.addresses[0]
        async with MavClient(remote=addr, key=KEY, signing_timestamp=_clock(vehicle)) as client:
            assert await client.command(511, 32, 20_000) == ACCEPTED
            assert client.signing is not None
            # WHEN the signed client sends SETUP_SIGNING(NEW), then at once, in the same datagram,
            # a command signed with NEW
            setup = client.pack(mavlink.MAVLink_setup_signing_message(
                1, 1, list(NEW), client.signing.timestamp + 1000))
            client.signing.install_key(NEW, 0)
            ask = client.pack(client.mav.command_long_encode(1, 1, 511, 0, 31, 20_000, 0, 0, 0,
                                                             0, 0))
            client.send_bytes(setup + ask)
            # THEN the command was accepted (the new key applied from the very next frame)...
            ack = await client.recv("COMMAND_ACK", 3.0, command=511)
            assert ack.result == ACCEPTED
            # ...and the vehicle now signs with NEW (the client checks with NEW only)
            client.drain()
            hb = await client.recv("HEARTBEAT", 3.0)
            assert hb._signed
            # AND a frame signed with the old key is now refused
            state = vehicle.link_signing(0)
            assert state is not None
            vehicle.inject(0, SENDER, arm(packer(KEY, compid=191, timestamp=state.timestamp)))
            assert vehicle.stats.drops["bad_signature"] == 1
            assert not vehicle.simulation.autopilot.armed
        # AND the key never appears in the logs
        text = "\n".join(r.getMessage() for r in caplog.records)
        assert "SETUP_SIGNING" in text
        for form in (NEW.hex(), repr(NEW), str(list(NEW))):
            assert form not in text


async def test_a_signed_blank_key_does_not_switch_a_strict_link_off() -> None:
    async with udpin_vehicle() as vehicle:
        genuine = packer(KEY, timestamp=_clock(vehicle))
        vehicle.inject(0, SENDER, _setup(genuine, bytes(32), 0))
        assert vehicle.stats.drops["setup_signing_refused"] == 1
        vehicle.inject(0, SENDER, arm(packer(None)))
        assert vehicle.stats.drops["unsigned"] == 1 and not vehicle.simulation.autopilot.armed


# ---------------------------------------------------------------- sim-bridge run fails closed


def _run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    code = cli.main(["run", "--duration", "0.1", "--no-status", "--offboard-uri",
                     "udpin://127.0.0.1:0", "--gcs-uri", "udpin://127.0.0.1:0", *argv])
    return code, capsys.readouterr().err


def test_strict_without_a_key_refuses_to_start(capsys: pytest.CaptureFixture[str]) -> None:
    code, err = _run(["--signing", "strict"], capsys)
    assert code == 2
    assert "--signing strict needs a signing key" in err
    assert "--signing-key-file" in err and "--signing-key-env" in err


def test_an_unknown_link_name_is_refused_naming_the_valid_ones(
    tmp_path: Path, capsys: pytest.CaptureFixture[str],
) -> None:
    key = tmp_path / "k"
    key.write_bytes(KEY)
    key.chmod(0o600)
    code, err = _run(["--signing-key-file", str(key), "--signing", "strict",
                      "--signing-links", "offbaord"], capsys)
    assert code == 2
    assert "'offbaord'" in err and "offboard, gcs" in err
    code, err = _run(["--signing-links", "offboard"], capsys)  # names but no key: signs nothing
    assert code == 2 and "--signing-links needs a signing key" in err


def test_strict_links_sign_and_unchosen_links_do_not(tmp_path: Path) -> None:
    key = tmp_path / "k"
    key.write_bytes(KEY)
    key.chmod(0o600)
    args = cli.build_parser().parse_args(["run", "--signing-key-file", str(key), "--signing",
                                          "strict", "--signing-links", "gcs"])
    off, gcs = cli.build_config(args).links
    assert off.signing is None
    assert gcs.signing is not None and gcs.signing.mode is SigningMode.STRICT
    assert gcs.signing.key == KEY and gcs.signing.link_id == 1
    assert KEY.hex() not in repr(gcs)


def test_the_loopback_client_checks_signatures_with_an_injected_clock() -> None:
    # the test client's clock is injectable, so timestamps in these tests never race the wall
    client = MavClient(key=KEY, signing_timestamp=123_456)
    assert client.signing is not None and client.signing.timestamp == 123_456
    data = client.pack(client.mav.heartbeat_encode(6, 8, 0, 0, 0))
    assert int.from_bytes(data[-12:-6], "little") == 123_456
