"""A checkpoint from `replay --mode fit` of our own flight warm-starts `fly`."""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest

from pmpc_offboard.replay.run import run_replay
from pmpc_offboard.service.flight_config import FlightConfig
from pmpc_offboard.service.runner import fly

pytestmark = pytest.mark.integration


def _cfg(**over) -> FlightConfig:
    # a hover at the take-off point with the 5 %-off nominal model, nothing changes in flight;
    # the exact state (no estimator noise): what is measured is the warm start, and with PX4-like
    # noise a model fitted on a 6 s hover does not pass the gate in hover (measured: the warm
    # flight kept the nominal model)
    base = dict(trajectory="hover", trajectory_params={"pos_ned_m": (0.0, 0.0, -1.0)},
                duration_s=6.0, scenario="nominal", seed=0, sim_time_mode="lockstep",
                sim_sensor_noise="off")
    base.update(over)
    return FlightConfig(**base)


def _early_rmse(path, t_max_s: float) -> float:
    """RMSE of the position error over the first ``t_max_s`` of tracking (controller.csv)."""
    err = []
    with path.open() as fh:
        for r in csv.DictReader(fh):
            t = float(r["t_traj_s"])
            if r["kind"] == "track" and math.isfinite(t) and t < t_max_s:
                p = np.array([float(r[k]) for k in ("x_n_m", "y_e_m", "z_d_m")])
                ref = np.array([float(r[k]) for k in ("ref_x_n_m", "ref_y_e_m", "ref_z_d_m")])
                err.append(float(np.linalg.norm(p - ref)))
    assert len(err) > 50
    return float(np.sqrt(np.mean(np.square(err))))


@pytest.mark.timeout(600)
async def test_checkpoint_from_a_replayed_flight_improves_the_first_seconds(tmp_path):
    # GIVEN a first (cold) flight, recorded, and a fit of its log
    cold = await fly(_cfg(), vehicle_uri=None, out_dir=tmp_path / "cold")
    assert cold.ok, cold.reason
    summary = run_replay(tmp_path / "cold", "fit", tmp_path / "fit")
    ckpt = tmp_path / "fit" / "model.npz"
    assert ckpt.is_file() and summary["segments"] >= 1
    # WHEN the same flight is flown again, warm-started from that checkpoint
    warm = await fly(_cfg(model_path=str(ckpt)), vehicle_uri=None, out_dir=tmp_path / "warm")
    assert warm.ok, warm.reason
    # THEN the first 2 s of tracking are better: the cold learner still flies the 5 %-off
    # nominal model there (its first fit needs 100 transitions), the warm one its fitted model
    c = _early_rmse(tmp_path / "cold" / "controller.csv", 2.0)
    w = _early_rmse(tmp_path / "warm" / "controller.csv", 2.0)
    print(f"first 2 s RMSE: cold {c:.4f} m, warm {w:.4f} m")
    # measured at seed 0 in three runs: warm / cold = 0.73, 0.79, 0.85 (the free-running
    # take-off before lockstep varies with the machine's load)
    assert w < c, (w, c)
    assert _learned_from_the_start(tmp_path / "warm" / "controller.csv")
    assert not _learned_from_the_start(tmp_path / "cold" / "controller.csv")


def _learned_from_the_start(path) -> bool:
    """Return True if the MPC planned with the learned model on its first tracking ticks."""
    with path.open() as fh:
        first = [r["model_source"] for r in csv.DictReader(fh) if r["kind"] == "track"][:10]
    return sum(src == "learned" for src in first) >= 8
