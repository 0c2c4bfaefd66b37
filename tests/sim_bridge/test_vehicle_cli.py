"""``sim-bridge run``: argument handling, configuration building, a short real run."""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest

from pmpc_offboard.link.signing import SigningMode
from sim_bridge.cli import build_config, build_parser, build_scenario, main
from sim_bridge.mavlink.client import MavClient
from sim_bridge.mavlink.vehicle import LinkConfig, SimVehicle, VehicleConfig


def test_default_links_are_px4_sitl_ports() -> None:
    cfg = build_config(build_parser().parse_args(["run"]))
    assert [lc.uri for lc in cfg.links] == [
        "udpout://127.0.0.1:14540?bind=14580",
        "udpout://127.0.0.1:14550?bind=18570",
    ]
    assert [lc.profile for lc in cfg.links] == ["onboard", "normal"]
    assert cfg.speed == 1.0 and not cfg.lockstep


def test_flags_build_signing_impairments_lockstep_and_scenario(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setenv("SIMKEY", "a passphrase")
    args = build_parser().parse_args([
        "run", "--gcs-uri", "none", "--link", "tcpin://127.0.0.1:0,minimal",
        "--signing-key-env", "SIMKEY", "--signing", "strict", "--signing-links", "offboard",
        "--loss", "0.1", "--latency", "0.02", "--outage", "3:4", "--lockstep", "--speed", "4",
        "--scenario", "paper", "--wind", "1,2,0", "--seed", "3", "--home", "10,20,30",
    ])
    cfg = build_config(args)
    assert len(cfg.links) == 2
    off, extra = cfg.links
    assert off.signing is not None and off.signing.mode is SigningMode.STRICT
    assert extra.signing is None and extra.profile == "minimal"
    assert off.rx_impairment.loss == 0.1 and off.tx_impairment.outages_s == ((3.0, 4.0),)
    assert cfg.lockstep and cfg.speed == 4.0 and cfg.home.alt_m == 30.0
    sc = build_scenario(args)
    assert sc.name == "paper" and sc.wind is not None and sc.seed == 3
    assert "a passphrase" not in repr(cfg)


def test_bad_arguments_exit_with_status_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["run", "--speed", "0"]) == 2
    assert main(["run", "--offboard-uri", "serial:///dev/x"]) == 2
    assert main(["run", "--scenario", "nope"]) == 2
    err = capsys.readouterr().err
    assert "vehicle.speed" in err and "link URI" in err and "nope" in err


@pytest.mark.integration
def test_run_for_a_moment_and_exit_cleanly() -> None:
    argv = ["run", "--offboard-uri", "udpin://127.0.0.1:0", "--gcs-uri", "none",
            "--duration", "0.5", "--no-status", "--speed", "2"]
    assert main(argv) == 0


@pytest.mark.integration
@pytest.mark.timeout(30)
async def test_tcpin_link_serves_mavlink_over_tcp() -> None:
    link = LinkConfig("tcpin://127.0.0.1:0", "tcp", "minimal")
    async with SimVehicle(VehicleConfig(links=(link,))) as vehicle:
        reader, writer = await asyncio.open_connection(*vehicle.addresses[0])
        client = MavClient()  # used only as a codec here
        writer.write(client.pack(client.mav.command_long_encode(1, 1, 400, 0, 1, *[0.0] * 6)))
        await writer.drain()
        got: list[str] = []
        while "COMMAND_ACK" not in got:
            data = await asyncio.wait_for(reader.read(4096), 5.0)
            got += [m.get_type() for m in client.mav.parse_buffer(data) or []]
        assert vehicle.simulation.autopilot.armed
        assert "HEARTBEAT" in got  # the arming heartbeat, sent at once
        writer.close()
        await writer.wait_closed()


def test_scenario_from_a_toml_file(tmp_path: Path) -> None:
    f = tmp_path / "s.toml"
    f.write_text(
        '[scenario]\nname = "heavy"\nbase = "nominal"\n'
        '[[scenario.events]]\ntype = "mass"\nt_s = 5.0\nfactor = 1.2\n'
    )
    sc = build_scenario(build_parser().parse_args(["run", "--scenario", str(f), "--seed", "4"]))
    assert sc.name == "heavy" and sc.seed == 4 and len(sc.events) == 1
    f.write_text('[scenario]\nevents = [{type = "warp"}]\n')
    assert main(["run", "--scenario", str(f)]) == 2


def test_sensor_noise_flags_build_the_simulations_estimator() -> None:
    from sim_bridge.cli import build_simulation
    from sim_bridge.core.simulation import SensorNoise

    sim = build_simulation(build_parser().parse_args(["run"]))
    assert sim.sensor_noise == SensorNoise() and not sim.sensor_noise.enabled
    args = build_parser().parse_args(["run", "--sensor-noise", "px4", "--estimator-delay", "0.01",
                                      "--seed", "2"])
    sim = build_simulation(args)
    assert sim.sensor_noise == SensorNoise.px4(delay_s=0.01) and sim.seed == 2
    assert main(["run", "--estimator-delay", "-1"]) == 2


def test_telemetry_reports_the_noisy_estimate_not_the_true_state() -> None:
    import numpy as np

    from pmpc_offboard.frames import euler_from_quat
    from sim_bridge.core.simulation import SensorNoise, Simulation

    sim = Simulation(sensor_noise=SensorNoise.px4(), seed=1)
    sim.reset(in_air=True)
    sim.advance(0.1)
    vehicle = SimVehicle(VehicleConfig(links=(LinkConfig("udpin://127.0.0.1:0", "offboard",
                                                         "onboard"),)), simulation=sim)
    snap = vehicle.snapshot()
    est = sim.estimate
    assert np.array_equal(snap.pos_ned_m, est[:3]) and np.array_equal(snap.vel_ned_m_s, est[3:6])
    np.testing.assert_allclose(euler_from_quat(snap.q_wxyz), est[6:9], atol=1e-12)
    assert not np.array_equal(snap.pos_ned_m, sim.state[:3])


def test_plant_flag_builds_the_papers_eq1_plant() -> None:
    from sim_bridge.cli import build_simulation
    from sim_bridge.core.airframe import Effects

    assert build_simulation(build_parser().parse_args(["run"])).effects == Effects.all()
    sim = build_simulation(build_parser().parse_args(["run", "--plant", "paper"]))
    assert sim.effects == Effects.paper() and sim.plant.effects == Effects.paper()


@pytest.mark.integration
def test_no_subcommand_runs_the_vehicle_like_run() -> None:
    import subprocess
    import sys

    # as a user types it: `python -m sim_bridge` with only run's options (and none at all:
    # parse only, the default links would need the PX4 SITL ports)
    assert build_parser().parse_args([]).command is None
    out = subprocess.run(
        [sys.executable, "-m", "sim_bridge", "--offboard-uri", "udpin://127.0.0.1:0",
         "--gcs-uri", "none", "--duration", "0.3", "--no-status"],
        capture_output=True, text=True, timeout=60, check=False)
    assert out.returncode == 0, out.stderr
    assert "bound to 127.0.0.1" in out.stderr
    assert main(["--speed", "0"]) == 2  # run's options without `run` are run's
