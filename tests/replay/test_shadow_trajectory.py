"""``replay LOG --mode shadow --trajectory NAME`` on a real PX4 log."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from pmpc_offboard import cli
from pmpc_offboard.algorithm.layout import POS
from pmpc_offboard.algorithm.references import reference_from_name
from pmpc_offboard.errors import ConfigError, InputError
from pmpc_offboard.replay import FlightSeries, read_log
from pmpc_offboard.replay.fit import FitConfig
from pmpc_offboard.replay.run import run_replay, trajectory_spec
from pmpc_offboard.replay.shadow import (
    ShadowConfig,
    TrajectorySpec,
    align_trajectory,
    replay_shadow,
)
from tests.replay.conftest import SAMPLE_ULG

FAST_FIT = FitConfig(fit_every=25, eval_every=4)
FAST_SHADOW = ShadowConfig(stride=10)


@pytest.fixture(scope="module")
def series() -> FlightSeries:
    return read_log(SAMPLE_ULG)


def test_trajectory_is_aligned_to_the_first_airborne_segment(
    series: FlightSeries, tmp_path: Path
) -> None:
    # GIVEN a PX4 SITL log that never was in OFFBOARD
    assert series.offboard is not None and not series.offboard.any()
    # WHEN shadow mode runs against the circle `fly --trajectory circle` would fly
    s = run_replay(SAMPLE_ULG, "shadow", tmp_path, trajectory="circle", fit_cfg=FAST_FIT,
                   shadow_cfg=FAST_SHADOW)  # fmt: skip
    # THEN the summary names the reference and its alignment: trajectory time 0 at the start
    # of the first airborne segment, the trajectory's start on the logged position there
    assert s["reference"] == "trajectory:circle"
    assert json.loads((tmp_path / "summary.json").read_text())["reference"] == s["reference"]
    al = s["alignment"]
    seg0 = series.segment_list[0]
    assert al["t0_s"] == seg0.t_start_s and al["t0_rule"] == "start of the first airborne segment"
    ref, _ = align_trajectory(series, trajectory_spec("circle"))
    assert np.allclose(ref.target_states([al["t0_s"]])[0, POS], series.state[seg0.start, POS])
    rows = np.genfromtxt(tmp_path / "shadow_commands.csv", delimiter=",", names=True)
    assert rows["t_s"].min() >= al["t0_s"] and rows.shape[0] == s["shadow"]["solves"] > 20
    assert s["shadow"]["mpc_status"].get("solved", 0) >= 0.9 * s["shadow"]["solves"]


@pytest.mark.parametrize(("offset_ned_m", "axis", "sign"), [
    ((4.0, 0.0, 0.0), 2, -1.0),  # 4 m north: pitch nose down (negative, FRD)
    ((0.0, 4.0, 0.0), 1, +1.0),  # 4 m east: roll right (positive)
])  # fmt: skip
def test_mpc_heads_for_a_trajectory_placed_beside_the_vehicle(
    series: FlightSeries, offset_ned_m: tuple[float, float, float], axis: int, sign: float
) -> None:
    # GIVEN a hover point 4 m beside where the vehicle was, from 5 s into the first segment
    seg0 = series.segment_list[0]
    k0 = seg0.start + 250
    p = series.state[k0, POS] + np.asarray(offset_ned_m)
    spec = TrajectorySpec("hover", reference_from_name("hover", pos_ned_m=tuple(p)),
                          t0_s=float(series.t_s[k0]), anchor="origin")  # fmt: skip
    ref, info = align_trajectory(series, spec)
    assert info["t0_rule"] == "given" and info["offset_ned_m"] == [0.0, 0.0, 0.0]
    # WHEN the MPC (nominal model) is solved on the logged state there
    sh = replay_shadow(series, FAST_SHADOW, reference=ref, reference_name=info["reference"],
                       t_start_s=ref.t0_s)  # fmt: skip
    # THEN its first command tilts towards the point (NED/FRD signs), the other axis barely
    assert sh.t_s[0] >= ref.t0_s and sh.summary["reference"] == "trajectory:hover"
    u0 = sh.u_mpc[0]
    assert sign * u0[axis] > 0.05, u0
    assert abs(u0[3 - axis]) < 0.5 * abs(u0[axis]), u0


def test_trajectory_options_are_validated(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="shadow"):
        run_replay(SAMPLE_ULG, "fit", tmp_path, trajectory="helix")
    with pytest.raises(ConfigError, match="unknown name"):
        trajectory_spec("spiral-of-doom")
    with pytest.raises(ConfigError, match="anchor"):
        TrajectorySpec("hover", reference_from_name("hover"), anchor="nowhere")


def test_cli_shadow_with_a_trajectory(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "o"
    code = cli.main(["replay", str(SAMPLE_ULG), "--mode", "shadow", "--trajectory", "hover",
                     "--anchor", "origin", "--trajectory-t0", "1710773370.0",
                     "--out", str(out)])  # fmt: skip
    assert code == cli.EXIT_OK, capsys.readouterr().err
    s = json.loads((out / "summary.json").read_text())
    assert s["reference"] == "trajectory:hover"
    assert s["alignment"]["t0_s"] == 1710773370.0 and s["alignment"]["anchor"] == "origin"
    assert '"reference": "trajectory:hover"' in capsys.readouterr().out
    # --trajectory-t0 without --trajectory is a usage error, not a traceback
    code = cli.main(["replay", str(SAMPLE_ULG), "--mode", "shadow", "--trajectory-t0", "1",
                     "--out", str(out)])  # fmt: skip
    assert code == cli.EXIT_USAGE
