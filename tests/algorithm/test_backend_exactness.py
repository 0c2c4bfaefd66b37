"""The fast QP backend flies the same MPC: its inputs equal the exact Clarabel solution's."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest

from pmpc_offboard.algorithm.layout import Interface
from pmpc_offboard.algorithm.ltv_mpc import LinearTimeVaryingMPC
from pmpc_offboard.algorithm.mpc_config import MPCConfig
from pmpc_offboard.algorithm.mpc_result import MPCStatus
from pmpc_offboard.algorithm.qp_backends.clarabel import ClarabelBackend, clarabel_settings
from pmpc_offboard.algorithm.quadrotor import nominal_model
from pmpc_offboard.algorithm.references import reference_from_name
from pmpc_offboard.experiment.closed_loop import Command, run_closed_loop, start_in_offboard
from pmpc_offboard.sim_airframe import nominal_params_of
from sim_bridge.core.scenario import named_scenario
from sim_bridge.core.simulation import Simulation

pytestmark = pytest.mark.skipif(
    importlib.util.find_spec("piqp") is None or importlib.util.find_spec("daqp") is None,
    reason="piqp/daqp not installed")
N = 20
DT = 0.02


class _Recorder:
    """Flies the product MPC and records what each tick's MPC was given."""

    name = "recorder"

    def __init__(self, mpc: LinearTimeVaryingMPC, model, reference) -> None:
        self.mpc, self.model, self.ref = mpc, model, reference
        self.ticks: list[tuple[np.ndarray, np.ndarray, np.ndarray | None]] = []
        self._u_prev: np.ndarray | None = None

    def step(self, t_s: float, state: np.ndarray, sim: Simulation) -> Command:
        targets = np.asarray(self.ref.target_states(t_s + DT * np.arange(1, N + 1)))
        self.ticks.append((state.copy(), targets, self._u_prev))
        res = self.mpc.solve(state, targets, self.model, self._u_prev)
        self._u_prev = res.u0.copy()
        return Command(u=res.u0)


@pytest.fixture(scope="module", params=[Interface.ATTITUDE, Interface.TORQUE],
                ids=["attitude", "torque"])
def flight(request):
    """The states, targets and previous inputs of a closed-loop flight of the product MPC on
    the simulator (paper scenario, helix from 2 m off: limits active, then tracking)."""
    interface = request.param
    sim = Simulation(scenario=named_scenario("paper", seed=0), seed=0)
    center = (0.0, 0.0, -1.0)
    start_in_offboard(sim, (2.0, 0.0, -1.0))
    reference = reference_from_name("helix", center_ned_m=center)
    model = nominal_model(interface, nominal_params_of(sim), DT)
    rec = _Recorder(LinearTimeVaryingMPC(MPCConfig(interface=interface)), model, reference)
    run_closed_loop(sim, rec, reference, interface, 2.0)
    return interface, model, rec.ticks


@pytest.mark.parametrize("solver", ["condensed_daqp", "piqp"])
def test_inputs_equal_exact_clarabel_on_a_recorded_flight(flight, solver):
    # GIVEN a recorded closed-loop flight of the product MPC
    interface, model, ticks = flight
    # WHEN the MPC with the backend and the MPC with Clarabel solved to 1e-12 with iterative
    # refinement (the reference) replay the flight, each linearising about its own previous plan
    settings = clarabel_settings(MPCConfig(solver_tol=1e-12, solver_max_iter=300))
    settings["iterative_refinement_enable"] = True
    exact = LinearTimeVaryingMPC(MPCConfig(interface=interface),
                                 backend=ClarabelBackend(settings))
    fast = LinearTimeVaryingMPC(MPCConfig(interface=interface, solver=solver))
    diffs = []
    for x, targets, u_prev in ticks:
        want = exact.solve(x, targets, model, u_prev)
        got = fast.solve(x, targets, model, u_prev)
        assert want.status is MPCStatus.SOLVED and got.status is MPCStatus.SOLVED
        diffs.append(float(np.max(np.abs(got.u0 - want.u0))))
    # THEN the applied input agrees to 1e-6 on every tick
    assert len(diffs) == 100
    assert max(diffs) <= 1e-6
