"""Runner wiring without a vehicle: CLI/TOML config, the controller build, console rows, plan."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pmpc_offboard.algorithm.layout import Interface
from pmpc_offboard.algorithm.pmpc_config import TrainingMode
from pmpc_offboard.commands.fly import build_service_parser as build_arg_parser
from pmpc_offboard.commands.fly import config_from_args
from pmpc_offboard.errors import ConfigError
from pmpc_offboard.service.controller_setup import (
    build_controller,
    build_pmpc_config,
    build_reference,
)
from pmpc_offboard.service.flight_config import FlightConfig
from pmpc_offboard.service.plan import FlightPlan
from pmpc_offboard.service.safety import SafetyLimits


def test_cli_flags_override_the_toml_table(tmp_path):
    toml = tmp_path / "f.toml"
    toml.write_text('[fly]\nrate_hz = 100\nduration_s = 12.0\ntrajectory = "circle"\n')
    args = build_arg_parser().parse_args(
        ["--config", str(toml), "--duration", "7", "--interface", "rates"]
    )
    cfg = config_from_args(args)
    assert cfg.rate_hz == 100.0 and cfg.duration_s == 7.0 and cfg.trajectory == "circle"
    assert cfg.interface is Interface.RATES and not cfg.confirm_real_vehicle
    bad = tmp_path / "bad.toml"
    bad.write_text("[fly]\nrate_hz = 0\n")
    with pytest.raises(ConfigError, match="rate_hz"):
        config_from_args(build_arg_parser().parse_args(["--config", str(bad)]))


def test_controller_is_built_in_worker_mode_on_the_flight_plan():
    cfg = FlightConfig(pmpc={"pool_capacity": 300, "mpc": {"horizon": 8}})
    pc = build_pmpc_config(cfg)
    assert pc.mode is TrainingMode.WORKER and pc.pool_capacity == 300 and pc.mpc.horizon == 8
    plan = FlightPlan(build_reference(cfg), cfg.safety)
    plan.hold([0.0, 0.0, -1.0], 0.0)
    pm, nominal = build_controller(cfg, plan)
    try:
        x = np.zeros(12)
        x[2] = -1.0
        cs = pm.step(x, 0.0)
        assert np.all(np.isfinite(cs.u)) and cs.u.shape == (4,)
        hover = float(nominal.trim_input(x)[0])
        assert 0.1 < hover < 0.9
    finally:
        pm.close()
    with pytest.raises(ConfigError, match="pmpc"):
        build_pmpc_config(FlightConfig(pmpc={"no_such_key": 1}))


def test_fits_are_adopted_on_fixed_ticks_only_in_the_simulators_lockstep():
    lock = FlightConfig(sim_time_mode="lockstep")
    assert build_pmpc_config(lock).adopt_after_ticks == 2
    assert build_pmpc_config(FlightConfig(sim_time_mode="realtime")).adopt_after_ticks == 0
    assert build_pmpc_config(lock, is_simulator=False).adopt_after_ticks == 0
    # set by the user: kept in lockstep, refused where a tick would wait for the learner
    assert build_pmpc_config(FlightConfig(pmpc={"adopt_after_ticks": 5})).adopt_after_ticks == 5
    with pytest.raises(ConfigError, match="adopt_after_ticks = 3: only for the built-in"):
        build_pmpc_config(FlightConfig(sim_time_mode="realtime", pmpc={"adopt_after_ticks": 3}))


def test_helix_reference_starts_two_metres_north_of_the_take_off_point():
    # eq. (27) in NED, centred above the take-off point at the take-off altitude
    ref = build_reference(FlightConfig(takeoff_alt_m=1.0))
    s0 = ref.sample(0.0)
    np.testing.assert_allclose(s0.pos_ned_m, [2.0, 0.0, -1.0], atol=1e-12)
    s10 = ref.sample(10.0)
    assert s10.pos_ned_m[2] == pytest.approx(-1.0 - 0.2 * 10.0)  # climbs 0.2 m/s (up = -z)


def test_plan_segments_and_geofence_clamp():
    cfg = FlightConfig(safety=SafetyLimits(geofence_min_ned_m=(-1.0, -1.0, -3.0),
                                           geofence_max_ned_m=(1.5, 1.0, 0.5)))
    plan = FlightPlan(build_reference(FlightConfig()), cfg.safety, margin_m=0.2)
    dur = plan.approach(10.0, [0.0, 0.0, -1.0], 0.0, 0.5)
    # the helix start (2, 0, -1) lies outside this fence: the approach ends at the fence margin
    assert dur == pytest.approx(1.3 / 0.5)
    xs = plan.target_states([10.0, 10.0 + dur / 2, 10.0 + 2 * dur])
    np.testing.assert_allclose(xs[:, 0], [0.0, 0.65, 1.3])
    assert xs[1, 3] == pytest.approx(0.5) and xs[2, 3] == 0.0
    assert plan.trajectory_time_s(11.0) is None
    plan.track(20.0)
    assert plan.trajectory_time_s(25.0) == 5.0
    far = plan.target_states(np.linspace(20.0, 60.0, 50))
    assert np.all(far[:, 0] <= 1.3 + 1e-12) and np.all(far[:, 2] >= -2.8 - 1e-12)
    s = plan.sample(30.0)
    assert s.pos_ned_m[2] >= -2.8 - 1e-12 and math.isfinite(s.yaw_rad)


def test_console_rows_and_progress_from_flight_objects():
    from types import SimpleNamespace

    from pmpc_offboard.service.console import status_rows, track_progress
    from pmpc_offboard.service.flight_outcome import Phase
    from pmpc_offboard.service.loop_types import LoopStats
    from pmpc_offboard.service.state_assembly import StateAssembler
    from pmpc_offboard.service.vehicle_status import VehicleStatus

    plan = FlightPlan(build_reference(FlightConfig()), FlightConfig().safety)
    plan.track(8.0)
    assembler = StateAssembler()
    from pmpc_offboard.service.state_assembly import PositionSample

    assembler.on_position(PositionSample(18.0, np.zeros(3), np.zeros(3), 0.0))
    step = SimpleNamespace(onestep_pred_error_m=0.002, model_source="learned", model_version=7)
    stats = LoopStats(ticks=10, step_s=[0.004])
    flight = SimpleNamespace(
        loop=SimpleNamespace(last_step=step, stats=stats, last_error_m=0.05),
        supervisor=SimpleNamespace(phase=Phase.TRACK),
        status=VehicleStatus(mode="OFFBOARD", armed=True),
        assembler=assembler,
        plan=plan,
        cfg=FlightConfig(duration_s=40.0),
    )
    rows = dict(status_rows(flight))
    assert rows["phase"] == "track" and rows["mode"].startswith("OFFBOARD")
    assert "learned v7" in rows["model"] and "4.00 ms" in rows["solve time"]
    assert track_progress(flight) == pytest.approx(10.0 / 40.0)


def test_the_console_knows_no_flight_class_and_the_runner_no_arguments():
    # the console reads a FlightView protocol; the runner neither parses nor draws
    import ast
    from pathlib import Path

    import pmpc_offboard.service as service

    def imports(name: str) -> set[str]:
        tree = ast.parse((Path(service.__file__).parent / name).read_text())
        return {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module} | {
            a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}

    assert not {"pmpc_offboard.service.runner", "pmpc_offboard.service.flight"} & imports(
        "console.py")
    assert not {"argparse", "matplotlib"} & imports("runner.py")
    assert "argparse" not in imports("flight.py") | imports("flight_summary.py")
