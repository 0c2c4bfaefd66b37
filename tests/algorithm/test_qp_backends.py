"""QP backends against the Clarabel reference: random feasible QPs, infeasible ones, injection."""

from __future__ import annotations

import importlib.util
import math

import numpy as np
import pytest

from pmpc_offboard.algorithm.layout import NU, NX
from pmpc_offboard.algorithm.ltv_mpc import LinearTimeVaryingMPC
from pmpc_offboard.algorithm.mpc_config import MPCConfig
from pmpc_offboard.algorithm.mpc_result import MPCStatus
from pmpc_offboard.algorithm.qp_backends import QPBackend, QPProblem, QPSolution, make_backend
from pmpc_offboard.algorithm.qp_backends.clarabel import ClarabelBackend, clarabel_settings
from pmpc_offboard.algorithm.qp_layout import QPLayout
from pmpc_offboard.algorithm.quadrotor import nominal_model
from pmpc_offboard.algorithm.references import Helix
from pmpc_offboard.errors import ConfigError

N = 8
NEEDS = {"condensed_daqp": "daqp", "piqp": "piqp", "osqp": "osqp", "proxqp": "proxsuite",
         "highs": "highspy", "daqp": "daqp"}
CANDIDATES = [s for s, mod in NEEDS.items() if importlib.util.find_spec(mod) is not None]


def _reference() -> ClarabelBackend:
    """Clarabel solved far below the MPC's tolerance: the QP's solution to ~1e-9."""
    settings = clarabel_settings(MPCConfig(horizon=N, solver_tol=1e-10, solver_max_iter=200))
    settings["iterative_refinement_enable"] = True
    return ClarabelBackend(settings)


def _random_problem(layout: QPLayout, rng: np.random.Generator) -> QPProblem:
    """A QP of the MPC's layout with random stable dynamics, targets and terminal weight."""
    a = np.eye(NX) + 0.05 * rng.standard_normal((N, NX, NX))
    b = 0.1 * rng.standard_normal((N, NX, NU))
    m_data = layout.constraint_data(a, b)
    l_mat = rng.standard_normal((NX, NX))
    p_terminal = l_mat @ l_mat.T + np.eye(NX)
    q = np.zeros(layout.nz)
    q[: layout.is_] = rng.standard_normal(layout.is_)
    q[layout.is_ :] = layout.q_slack
    beq = 0.3 * rng.standard_normal(layout.n_eq)
    rhs = np.concatenate([beq, layout.h])
    return QPProblem(layout, layout.hessian_data(p_terminal), q, m_data, rhs, a, b, p_terminal)


def _backend(name: str) -> QPBackend:
    return make_backend(MPCConfig(horizon=N, solver=name, solver_tol=1e-9))


@pytest.fixture(scope="module")
def layout() -> QPLayout:
    return QPLayout(MPCConfig(horizon=N))


@pytest.mark.parametrize("name", CANDIDATES)
def test_backend_solves_random_feasible_qps_like_clarabel(layout, name):
    # GIVEN random feasible QPs of the MPC's layout and the Clarabel reference
    rng = np.random.default_rng(3)
    ref = _reference()
    backend = _backend(name)
    for _ in range(5):
        problem = _random_problem(layout, rng)
        want = ref.solve(problem)
        assert want.solved
        # WHEN the backend solves the same QP
        got = backend.solve(problem)
        # THEN it reports solved and its inputs and objective match the reference
        assert got.solved, got.status
        assert got.z is not None
        np.testing.assert_allclose(got.z[: layout.is_], want.z[: layout.is_], atol=1e-5)
        assert math.isclose(got.objective, want.objective, rel_tol=1e-6, abs_tol=1e-6)


def test_condensed_backend_gives_slacks_where_the_limits_cannot_hold(layout):
    # GIVEN a QP whose targets lie far beyond the velocity limits from a state that violates
    # them (the soft rows cannot all hold: some slacks are positive at the optimum)
    problem = _random_problem(layout, np.random.default_rng(11))
    q = problem.q.copy()
    q[layout.ix : layout.is_] *= 200.0
    rhs = problem.rhs.copy()
    rhs[: layout.n_eq] *= 20.0
    hard = QPProblem(layout, problem.p_data, q, problem.m_data, rhs, problem.a, problem.b,
                     problem.p_terminal)
    want = _reference().solve(hard)
    assert want.solved and want.z is not None and want.z[layout.is_ :].max() > 1e-3
    # WHEN the condensed backend solves it
    backend = _backend("condensed_daqp")
    got = backend.solve(hard)
    # THEN it matches the reference, slacks included, on its own path (not the fallback's)
    assert got.solved and got.z is not None
    np.testing.assert_allclose(got.z, want.z, atol=1e-5)
    assert backend.fast_solves == 1 and backend.fallback_solves == 0


@pytest.mark.parametrize("name", ["clarabel", *CANDIDATES])
def test_backend_reports_an_infeasible_qp_as_a_status(layout, name):
    # GIVEN a QP whose first input must be both <= -1 and >= 1 (its bound rows contradicted)
    problem = _random_problem(layout, np.random.default_rng(5))
    rhs = problem.rhs.copy()
    rhs[layout.n_eq] = -1.0  # u_0[0] <= -1
    rhs[layout.n_eq + 4] = -1.0  # -u_0[0] <= -1
    bad = QPProblem(layout, problem.p_data, problem.q, problem.m_data, rhs, problem.a,
                    problem.b, problem.p_terminal)
    # WHEN the backend solves it THEN it says so in its status, without raising
    sol = _backend(name).solve(bad)
    assert not sol.solved, sol.status


class _Scripted:
    """A backend whose answers a test dictates (the seam the fault injector uses)."""

    name = "scripted"

    def __init__(self, inner, fail: str) -> None:
        self.inner, self.fail = inner, fail
        self.resets = 0
        self.solves = 0

    def reset(self) -> None:
        self.resets += 1
        self.inner.reset()

    def load_constraints(self, layout, m_data) -> None:
        self.inner.load_constraints(layout, m_data)

    def solve(self, problem):
        self.solves += 1
        if self.solves == 1:
            return self.inner.solve(problem)
        if self.fail == "raise":
            raise RuntimeError("backend down")
        return QPSolution(None, "PrimalInfeasible", False)


@pytest.mark.parametrize("fail", ["infeasible", "raise"])
def test_injected_backend_failure_falls_back_without_patching(fail):
    # GIVEN an MPC handed a backend that solves once, then fails
    cfg = MPCConfig()
    backend = _Scripted(make_backend(cfg), fail)
    mpc = LinearTimeVaryingMPC(cfg, backend=backend)
    model = nominal_model(cfg.interface)
    ref = Helix()
    x = np.zeros(NX)
    x[:3] = ref.target_states([0.0])[0, :3]
    first = mpc.solve(x, ref.target_states(0.02 * np.arange(1, 21)), model)
    assert first.status is MPCStatus.SOLVED and mpc.backend is backend
    # WHEN the next QP fails THEN the step falls back on the previous plan, a status
    res = mpc.solve(x, ref.target_states(0.02 + 0.02 * np.arange(1, 21)), model, first.u0)
    assert res.status is MPCStatus.FALLBACK_PREVIOUS
    np.testing.assert_array_equal(res.u0, first.u_plan[1])
    # AND a raising backend was reset (its state dropped), an infeasible one was not
    assert backend.resets == (1 if fail == "raise" else 0)


def test_unknown_solver_and_unenforceable_budget_are_config_errors():
    with pytest.raises(ConfigError, match="solver must be one of"):
        MPCConfig(solver="cplex")
    for name in ("piqp", "condensed_daqp", "daqp"):
        if name in CANDIDATES:
            with pytest.raises(ConfigError, match="no time limit"):
                make_backend(MPCConfig(solver=name, solver_time_limit_s=0.01))
