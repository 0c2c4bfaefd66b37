"""CasADi NMPC: the symbolic model is the nominal model; the NMPC solves the LTV-MPC's problem."""

from __future__ import annotations

import numpy as np
import pytest

from pmpc_offboard.algorithm.layout import Interface
from pmpc_offboard.algorithm.ltv_mpc import LinearTimeVaryingMPC
from pmpc_offboard.algorithm.mpc_config import MPCConfig
from pmpc_offboard.algorithm.mpc_result import MPCStatus
from pmpc_offboard.algorithm.quadrotor import nominal_model
from pmpc_offboard.algorithm.references import Helix, Hover
from pmpc_offboard.errors import ConfigError, InputError

pytest.importorskip("casadi")

from pmpc_offboard.bench.nmpc_casadi import CasadiNMPC, casadi_step


@pytest.mark.parametrize("iface", list(Interface))
@pytest.mark.parametrize("substeps", [1, 2])
def test_symbolic_step_equals_numeric_model(iface: Interface, substeps: int) -> None:
    # GIVEN the nominal model of an interface and random states/inputs around hover
    model = nominal_model(iface, substeps=substeps)
    step = casadi_step(model)
    rng = np.random.default_rng(3)
    for _ in range(5):
        x = rng.normal(scale=0.3, size=12)
        x[8] = rng.uniform(-3.0, 3.0)
        u = model.trim_input(x) + rng.normal(scale=0.02, size=4) * np.array([1, 1, 1, 1e-2])
        if iface is Interface.ATTITUDE:
            u[3] = x[8] + 3.5  # yaw error beyond π exercises the wrap
        # WHEN both predict one period ahead THEN they agree to rounding
        got = np.asarray(step(x, u), dtype=float).ravel()
        np.testing.assert_allclose(got, model.predict(x, u), rtol=1e-10, atol=1e-12)


def test_nmpc_matches_ltv_mpc_near_the_linearisation() -> None:
    # GIVEN the same config, model and problem for the LTV-MPC and the NMPC
    cfg = MPCConfig(horizon=10)
    model = nominal_model("attitude")
    nmpc = CasadiNMPC(cfg, model)
    ltv = LinearTimeVaryingMPC(cfg)
    ref = Hover((0.0, 0.0, -1.0))
    x = np.zeros(12)
    x[:3] = (0.3, -0.2, -0.9)
    u_prev = None
    for k in range(15):
        targets = ref.target_states(0.02 * (k + np.arange(1, 11)))
        r_n = nmpc.solve(x, targets, u_prev)
        r_l = ltv.solve(x, targets, model, u_prev)
        assert r_n.status is MPCStatus.SOLVED
        u_prev = r_l.u0
        x = model.predict(x, r_l.u0)
    # THEN after warm-up (the LTV's linearisation converged along the flight) the first inputs
    # agree closely: the NMPC solves the nonlinear version of the same problem
    np.testing.assert_allclose(r_n.u0, r_l.u0, atol=2e-3)
    assert r_n.x_plan.shape == (11, 12)
    assert r_n.u_plan.shape == (10, 4)


def test_nmpc_keeps_hard_input_bounds_and_reports_soft_violation() -> None:
    # GIVEN a target 5 m away: the velocity limit (24) must bind, inputs (23) must hold
    cfg = MPCConfig(horizon=10)
    nmpc = CasadiNMPC(cfg)
    x = np.zeros(12)
    targets = np.zeros((10, 12))
    targets[:, 0] = 5.0
    res = nmpc.solve(x, targets)
    assert res.status is MPCStatus.SOLVED
    lo, hi = np.asarray(cfg.u_min), np.asarray(cfg.u_max)
    assert np.all(res.u_plan >= lo - 1e-9) and np.all(res.u_plan <= hi + 1e-9)
    assert np.max(np.abs(res.x_plan[1:, 3:6])) <= 1.0 + 1e-3 + res.constraint_violation[
        "velocity_m_s"]
    assert np.all(np.isfinite(res.u0))


def test_nmpc_tracks_the_helix_on_its_own_model() -> None:
    # GIVEN the NMPC flying the helix (eq. 27) on its own model for 3 s from 0.3 m off
    model = nominal_model("attitude")
    nmpc = CasadiNMPC(MPCConfig(horizon=10), model)
    ref = Helix()
    x = np.zeros(12)
    x[:3] = ref.target_states([0.0])[0, :3] + (0.3, 0.0, 0.0)
    u_prev = None
    for k in range(150):
        targets = ref.target_states(0.02 * (k + np.arange(1, 11)))
        res = nmpc.solve(x, targets, u_prev)
        u_prev = res.u0
        x = model.predict(x, res.u0)
    # THEN the position error has shrunk well below the initial offset
    err = np.linalg.norm(x[:3] - ref.target_states([0.02 * 150])[0, :3])
    assert err < 0.15


def test_bad_input_and_config_raise() -> None:
    nmpc = CasadiNMPC(MPCConfig(horizon=5))
    with pytest.raises(InputError, match="x0"):
        nmpc.solve(np.full(12, np.nan), np.zeros((5, 12)))
    with pytest.raises(InputError, match="x_ref"):
        nmpc.solve(np.zeros(12), np.zeros((4, 12)))
    with pytest.raises(InputError, match="u_prev"):
        nmpc.solve(np.zeros(12), np.zeros((5, 12)), np.zeros(3))
    with pytest.raises(ConfigError, match="interface"):
        CasadiNMPC(MPCConfig(horizon=5), nominal_model("rates"))
    with pytest.raises(ConfigError, match="max_iter"):
        CasadiNMPC(MPCConfig(horizon=5), max_iter=0)


def test_ipopt_failure_falls_back_to_previous_plan() -> None:
    # GIVEN a solved NMPC, then an iteration limit too small to converge from a far target
    nmpc = CasadiNMPC(MPCConfig(horizon=5), max_iter=1)
    x = np.zeros(12)
    targets = np.zeros((5, 12))
    targets[:, 0] = 3.0
    first = nmpc.solve(x, targets)
    # THEN every outcome is a finite input with a status value, never an exception
    assert first.status in set(MPCStatus)
    second = nmpc.solve(x, targets)
    assert np.all(np.isfinite(second.u0))
    if first.status is MPCStatus.SOLVED and second.status is not MPCStatus.SOLVED:
        assert second.status is MPCStatus.FALLBACK_PREVIOUS
