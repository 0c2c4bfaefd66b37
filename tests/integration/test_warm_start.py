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

#: t_s, x_n_m, y_e_m, z_d_m, yaw_rad: a gentle excitation about the take-off point, rest to rest
#: in 1 s steps (peak tilt ~7°), every input moved on its own: north (pitch), east with a yaw
#: turn, north back with a climb (roll, thrust), the rest back; the last 2 s repeat the first
#: 2 s, so the newest transitions the gate holds out are of a kind the fit has seen. A plain
#: hover leaves the attitude and yaw set-points unexcited: their learned gains are unidentified
#: and land on either side of the gate's 0.75 bound from one flight to the next
_EXCITATION = ((0, 0.0, 0.0, -1.0, 0.0), (1, 0.2, 0.0, -1.0, 0.0), (2, 0.2, 0.2, -1.0, 0.3),
               (3, 0.0, 0.2, -1.15, 0.3), (4, 0.0, 0.0, -1.0, 0.0), (5, 0.2, 0.0, -1.0, 0.0),
               (6, 0.2, 0.2, -1.0, 0.3))
#: [s] the window after the controller takes over (OFFBOARD) in which the flights are compared
_FIRST_S = 2.0


def _cfg(**over) -> FlightConfig:
    # the 5 %-off nominal model, nothing changes in flight; the exact state (no estimator
    # noise): what is measured is the warm start
    base = dict(trajectory="waypoints",
                trajectory_params={"csv_text": "\n".join(",".join(map(str, row))
                                                         for row in _EXCITATION)},
                duration_s=6.0, scenario="nominal", seed=0, sim_time_mode="lockstep",
                sim_sensor_noise="off")
    base.update(over)
    return FlightConfig(**base)


def _controlled(path) -> list[dict[str, str]]:
    """Return the controller.csv rows of the MPC's ticks (OFFBOARD hold onwards), in order."""
    with path.open() as fh:
        return [r for r in csv.DictReader(fh) if r["kind"] == "track"]


def _first_seconds(path, t_max_s: float = _FIRST_S) -> tuple[float, float]:
    """Return (position RMSE m, fraction of ticks on the learned model) over the first
    ``t_max_s`` of vehicle time after the MPC took over."""
    rows = _controlled(path)
    t0 = float(rows[0]["t_vehicle_s"])
    first = [r for r in rows if float(r["t_vehicle_s"]) - t0 < t_max_s]
    assert len(first) > 50
    err = [np.linalg.norm([float(r[k]) - float(r[f"ref_{k}"]) for k in ("x_n_m", "y_e_m",
                                                                          "z_d_m")])
           for r in first]
    assert all(math.isfinite(e) for e in err)
    learned = sum(r["model_source"] == "learned" for r in first) / len(first)
    return float(np.sqrt(np.mean(np.square(err)))), learned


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
    # THEN the first 2 s after the MPC takes over are better: the cold learner flies the
    # 5 %-off nominal model all through them (its first fit needs 100 transitions, then
    # passes_to_fly fits), the warm one starts on its fitted model
    c, c_learned = _first_seconds(tmp_path / "cold" / "controller.csv")
    w, w_learned = _first_seconds(tmp_path / "warm" / "controller.csv")
    print(f"first {_FIRST_S:g} s RMSE: cold {c:.4f} m, warm {w:.4f} m (ratio {w / c:.2f}; "
          f"learned on {w_learned:.0%} of the warm ticks)")
    assert c_learned == 0.0
    assert _learned_from_the_start(tmp_path / "warm" / "controller.csv")
    assert not _learned_from_the_start(tmp_path / "cold" / "controller.csv")
    # measured at seed 0 on a busy machine: warm / cold = 0.13-0.61, the warm flight on its
    # learned model on 60-100 % of these ticks (an online fit judged on the newest samples may
    # still hand back for a fit period)
    assert w < 0.85 * c, (w, c)


def _learned_from_the_start(path) -> bool:
    """Return True if the MPC planned with the learned model on its first tracking ticks."""
    first = [r["model_source"] for r in _controlled(path)][:10]
    return sum(src == "learned" for src in first) >= 8
