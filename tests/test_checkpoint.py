"""Every flight leaves ``DIR/model.ckpt``: its live pool in the ``replay --mode fit`` format."""

from __future__ import annotations

import json
import logging
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from pmpc_offboard.algorithm.parallel_mpc import ParallelMPC, nominal_parallel_mpc
from pmpc_offboard.algorithm.references import reference_from_name
from pmpc_offboard.checkpoint import (
    CHECKPOINT_FORMAT,
    FLIGHT_CHECKPOINT,
    load_checkpoint,
    save_flight_checkpoint,
)
from pmpc_offboard.service.controller_setup import build_controller, build_reference
from pmpc_offboard.service.flight_config import FlightConfig


@pytest.fixture
def pmpc() -> Iterator[ParallelMPC]:
    cfg = FlightConfig(trajectory="hover", trajectory_params={"pos_ned_m": (0.0, 0.0, -1.0)})
    pm, _ = build_controller(cfg, build_reference(cfg))
    yield pm
    pm.close()


def _fill(pm: ParallelMPC, n: int, seed: int = 0) -> None:
    rng = np.random.default_rng(seed)
    x = rng.normal(0.0, 0.2, (n + 1, 12))
    u = np.column_stack([0.33 + rng.normal(0, 0.02, n), rng.normal(0, 0.05, (n, 3))])
    for k in range(n):
        pm.pool.add(x[k], u[k], x[k + 1])


def test_checkpoint_holds_the_live_pool_and_loads(pmpc: ParallelMPC, tmp_path: Path) -> None:
    # GIVEN a flight's controller whose pool has wrapped (more transitions than 𝒩)
    _fill(pmpc, pmpc.pool.capacity + 37)
    live = pmpc.pool.snapshot()
    # WHEN the teardown writes the checkpoint
    name = save_flight_checkpoint(tmp_path / FLIGHT_CHECKPOINT, pmpc, source="flight-dir")
    # THEN it is the pool, oldest first, in the fit checkpoint format, and a learner refits on it
    assert name == FLIGHT_CHECKPOINT
    assert not list(tmp_path.glob("*.tmp"))
    learner, snap = load_checkpoint(tmp_path / name)
    assert learner.fitted
    assert snap.first_seq == live.first_seq == 37
    for a in ("s", "u", "s_next"):
        assert np.array_equal(getattr(snap, a), getattr(live, a))
    with np.load(tmp_path / name) as z:
        meta = json.loads(str(z["meta"]))
    assert meta["format"] == CHECKPOINT_FORMAT and meta["interface"] == "attitude"
    assert meta["dt_s"] == pytest.approx(0.02) and meta["source"] == "flight-dir"
    # the nominal a residual learner corrects is the flight's (5 %-off on the simulator)
    assert meta["nominal_params"]["mass_kg"] == pytest.approx(pmpc.nominal.params.mass_kg)  # type: ignore[attr-defined]


def test_no_checkpoint_with_too_few_transitions(pmpc: ParallelMPC, tmp_path: Path) -> None:
    _fill(pmpc, pmpc.learner.config.min_samples - 1)  # type: ignore[union-attr]
    assert save_flight_checkpoint(tmp_path / FLIGHT_CHECKPOINT, pmpc) is None
    assert not (tmp_path / FLIGHT_CHECKPOINT).exists()


def test_no_checkpoint_without_a_learner(tmp_path: Path) -> None:
    pm = nominal_parallel_mpc("attitude", reference_from_name("hover"))
    _fill(pm, 50)
    assert save_flight_checkpoint(tmp_path / FLIGHT_CHECKPOINT, pm) is None


def test_a_failed_write_is_a_warning_not_an_exception(
    pmpc: ParallelMPC, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    # GIVEN a directory that cannot be written into (here: it does not exist)
    _fill(pmpc, 100)
    with caplog.at_level(logging.WARNING):
        name = save_flight_checkpoint(tmp_path / "gone" / FLIGHT_CHECKPOINT, pmpc)
    # THEN the flight's exit is not broken: None, and one warning naming the file
    assert name is None
    assert any("checkpoint" in r.message and r.levelno == logging.WARNING for r in caplog.records)
