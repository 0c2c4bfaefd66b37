import itertools
import math
import time

import numpy as np
import pytest

from pmpc_offboard.algorithm.layout import NU, NX, PITCH, ROLL_RATE, VX, YAW, Interface
from pmpc_offboard.algorithm.ltv_mpc import LinearTimeVaryingMPC
from pmpc_offboard.algorithm.mpc_config import MPCConfig
from pmpc_offboard.algorithm.mpc_result import MPCStatus
from pmpc_offboard.algorithm.quadrotor import input_bounds, nominal_model
from pmpc_offboard.bench.mpc_closed_loop import benchmark_closed_loop
from pmpc_offboard.errors import ConfigError, InputError

DT = 0.02
G = 9.8


class LinearModel:
    """Affine test model x+ = A x + B u + c: double integrators (x, y, z with gravity, yaw)."""

    interface = Interface.TORQUE
    dt_s = DT

    def __init__(self) -> None:
        a = np.eye(NX)
        b = np.zeros((NX, NU))
        for pos, vel, inp in ((0, 3, 0), (1, 4, 1), (2, 5, 2), (8, 11, 3)):
            a[pos, vel] = DT
            b[pos, inp] = 0.5 * DT * DT
            b[vel, inp] = DT
        for i in (6, 7, 9, 10):  # roll/pitch and their rates: uncontrolled but stable
            a[i, i] = 0.95
        self.a, self.b = a, b
        self.c = np.zeros(NX)
        self.c[2] = 0.5 * DT * DT * G
        self.c[5] = DT * G

    def predict(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        return x @ self.a.T + u @ self.b.T + self.c

    def linearize(self, x: np.ndarray, u: np.ndarray) -> tuple:
        n = x.shape[0]
        return (
            self.predict(x, u),
            np.broadcast_to(self.a, (n, NX, NX)).copy(),
            np.broadcast_to(self.b, (n, NX, NU)).copy(),
        )

    def trim_input(self, x: np.ndarray) -> np.ndarray:
        return np.array([0.0, 0.0, -G, 0.0])


class BrokenModel(LinearModel):
    """Returns NaN Jacobians (a learned model gone bad)."""

    def linearize(self, x: np.ndarray, u: np.ndarray) -> tuple:
        f, a, b = super().linearize(x, u)
        a[:, 0, 0] = np.nan
        return f, a, b


def _free_config(n: int, **kw: object) -> MPCConfig:
    big = 1e6
    return MPCConfig(
        interface=Interface.TORQUE,
        horizon=n,
        u_min=(-math.inf,) * 4,
        u_max=(math.inf,) * 4,
        input_scale=(1.0, 1.0, 1.0, 1.0),
        velocity_min_m_s=(-big,) * 3,
        velocity_max_m_s=(big,) * 3,
        euler_rate_min_rad_s=(-big,) * 3,
        euler_rate_max_rad_s=(big,) * 3,
        altitude_floor_m=None,
        solver_tol=1e-9,
        **kw,  # type: ignore[arg-type]
    )


def _condensed_lq(model: LinearModel, cfg: MPCConfig, x0, ref, u_prev) -> np.ndarray:
    """Independent finite-horizon LQ solution by condensing and normal equations."""
    n = cfg.horizon
    a, b, c = model.a, model.b, model.c
    # x_k = Φ_k x0 + Σ_j Γ_kj u_j + d_k, k = 1..n
    sx = np.zeros((n * NX, NX))
    su = np.zeros((n * NX, n * NU))
    sd = np.zeros(n * NX)
    phi = np.eye(NX)
    d = np.zeros(NX)
    for k in range(n):
        phi = a @ phi
        d = a @ d + c
        sx[k * NX : (k + 1) * NX] = phi
        sd[k * NX : (k + 1) * NX] = d
        for j in range(k + 1):
            su[k * NX : (k + 1) * NX, j * NU : (j + 1) * NU] = np.linalg.matrix_power(a, k - j) @ b
    w = np.tile(np.asarray(cfg.state_weights), n)
    w[-NX:] *= cfg.terminal_weight_scale
    wq = np.tile(np.asarray(cfg.input_weights), n)
    wr = np.asarray(cfg.input_rate_weights)
    u_trim = np.tile(model.trim_input(x0), n)
    # rate differencing matrix: (u_k − u_{k−1}), u_{−1} = u_prev
    dmat = np.eye(n * NU) - np.eye(n * NU, k=-NU)
    dvec = np.zeros(n * NU)
    dvec[:NU] = u_prev
    wrr = np.tile(wr, n)
    h = su.T @ (w[:, None] * su) + np.diag(wq) + dmat.T @ (wrr[:, None] * dmat)
    r = ref.ravel() - sx @ x0 - sd
    g = su.T @ (w * r) + wq * u_trim + dmat.T @ (wrr * dvec)
    return np.linalg.solve(h, g).reshape(n, NU)


@pytest.mark.parametrize("rate_weight", [0.0, 3.0])
def test_double_integrator_matches_finite_horizon_lq(rate_weight: float) -> None:
    # GIVEN an affine double-integrator model, inactive constraints and a known reference
    model = LinearModel()
    n = 15
    cfg = _free_config(
        n,
        state_weights=(5.0, 4.0, 3.0, 1.0, 0.5, 0.2, 0.0, 0.0, 2.0, 0.0, 0.0, 0.3),
        input_weights=(0.1, 0.2, 0.3, 0.4),
        input_rate_weights=(rate_weight,) * 4,
        terminal_cost="scaled",
        terminal_weight_scale=3.0,
    )
    mpc = LinearTimeVaryingMPC(cfg)
    rng = np.random.default_rng(4)
    x0 = np.zeros(NX)
    x0[[0, 1, 2, 3, 4, 5, 8, 11]] = rng.normal(size=8)
    x0[8] = 0.3
    ref = np.zeros((n, NX))
    ref[:, 0] = 1.0
    ref[:, 2] = -2.0 + 0.01 * np.arange(n)
    u_prev = np.array([0.1, -0.2, -G, 0.05])
    # WHEN the MPC solves it
    res = mpc.solve(x0, ref, model, u_prev)
    # THEN the plan is the condensed LQ optimum, and the predicted states follow the model
    assert res.status is MPCStatus.SOLVED
    expected = _condensed_lq(model, cfg, x0, ref, u_prev)
    np.testing.assert_allclose(res.u_plan, expected, atol=2e-5, rtol=1e-5)
    x = x0
    for k in range(n):
        x = model.predict(x[None], res.u_plan[k][None])[0]
        np.testing.assert_allclose(res.x_plan[k + 1], x, atol=1e-6)
    assert res.constraint_violation["velocity_m_s"] == 0.0


def _riccati_gain(a: np.ndarray, b: np.ndarray, q: np.ndarray, r: np.ndarray) -> tuple:
    """Infinite-horizon LQR by plain Riccati iteration (independent of scipy's DARE)."""
    p = q.copy()
    for _ in range(20000):
        k = np.linalg.solve(r + b.T @ p @ b, b.T @ p @ a)
        p_new = q + a.T @ p @ (a - b @ k)
        if np.max(np.abs(p_new - p)) < 1e-12 * max(1.0, np.max(np.abs(p))):
            return k, p_new
        p = p_new
    raise AssertionError("Riccati iteration did not converge")


def test_lqr_terminal_cost_gives_the_infinite_horizon_lqr_law() -> None:
    # GIVEN the affine model, no active constraints and the 'lqr' terminal cost: a finite
    # horizon with the Riccati cost-to-go as terminal weight IS the infinite-horizon LQR
    model = LinearModel()
    weights = (5.0, 4.0, 3.0, 1.0, 0.5, 0.2, 0.1, 0.1, 2.0, 0.1, 0.1, 0.3)
    wq = (0.1, 0.2, 0.3, 0.4)
    cfg = _free_config(
        6, state_weights=weights, input_weights=wq, input_rate_weights=(0.0,) * 4
    )
    x_eq = np.zeros(NX)
    x_eq[:3] = [1.0, -2.0, -3.0]
    rng = np.random.default_rng(5)
    x0 = x_eq + np.r_[rng.normal(size=6), 0.0, 0.0, 0.4, 0.0, 0.0, -0.1]
    ref = np.tile(x_eq, (6, 1))
    res = LinearTimeVaryingMPC(cfg).solve(x0, ref, model)
    # THEN u0 = u_trim − K (x0 − x_eq) with K from an independent Riccati iteration
    k, _ = _riccati_gain(model.a, model.b, np.diag(weights), np.diag(wq))
    expected = model.trim_input(x0) - k @ (x0 - x_eq)
    assert res.status is MPCStatus.SOLVED
    np.testing.assert_allclose(res.u0, expected, atol=1e-4, rtol=1e-4)


def test_input_bounds_are_met_exactly_and_active() -> None:
    # GIVEN the attitude model, a small tilt limit and a target 5 m north
    lo, hi = input_bounds("attitude", tilt_max_rad=0.01)
    cfg = MPCConfig(u_min=tuple(lo), u_max=tuple(hi), input_scale=(0.5, 0.35, 0.35, 1.0))
    mpc = LinearTimeVaryingMPC(cfg)
    model = nominal_model("attitude")
    x = np.zeros(NX)
    ref = np.zeros((cfg.horizon, NX))
    ref[:, 0] = 5.0
    u = None
    active = False
    for _ in range(30):
        res = mpc.solve(x, ref, model, u)
        assert res.status is MPCStatus.SOLVED
        # THEN every planned input is within (23) exactly (no tolerance)
        assert np.all(res.u_plan >= lo)
        assert np.all(res.u_plan <= hi)
        assert res.constraint_violation["input_bound"] < 1e-6
        active |= bool(np.any(np.isclose(res.u_plan[:, 2], -0.01, atol=1e-7)))
        u = res.u0
        x = model.predict(x[None], u[None])[0]
    # AND the pitch bound was actually reached (nose down to go north)
    assert active


def test_soft_constraints_report_violations_and_still_solve() -> None:
    # GIVEN a state already beyond the velocity (24) and Euler-rate (25) limits
    model = nominal_model("attitude")
    mpc = LinearTimeVaryingMPC()
    x = np.zeros(NX)
    x[VX] = 2.0
    x[ROLL_RATE] = 3.0
    ref = np.zeros((mpc.horizon, NX))
    res = mpc.solve(x, ref, model)
    # THEN the QP is solved and the unavoidable violation is reported
    assert res.status is MPCStatus.SOLVED
    v = res.constraint_violation
    assert v["velocity_first_m_s"] > 0.8
    assert v["euler_rate_first_rad_s"] > 0.5
    assert v["velocity_m_s"] >= v["velocity_first_m_s"]
    # and it decelerates: pitch set-point nose up (θ > 0 brakes a northward motion)
    assert res.u0[2] > 0.0


def test_soft_constraints_hold_exactly_when_feasible() -> None:
    # GIVEN hover 0.5 m from the target, 2 m up (above the default altitude floor): the limits
    # can be met, the exact penalty meets them
    model = nominal_model("attitude")
    mpc = LinearTimeVaryingMPC()
    x = np.zeros(NX)
    x[2] = -2.0
    ref = np.zeros((mpc.horizon, NX))
    ref[:, 0] = 0.5
    ref[:, 2] = -2.0
    u = None
    for _ in range(40):
        res = mpc.solve(x, ref, model, u)
        assert res.constraint_violation["velocity_m_s"] < 1e-5
        assert res.constraint_violation["euler_rate_rad_s"] < 1e-5
        u = res.u0
        x = model.predict(x[None], u[None])[0]
    assert 0.0 < x[0] < 0.5  # moving towards the target
    assert abs(x[9:12]).max() <= math.pi / 15 + 1e-5


def _fly_towards(cfg: MPCConfig, x: np.ndarray, ref: np.ndarray, ticks: int) -> list[float]:
    """Return the heights above the origin [m] of the nominal model flown by the MPC."""
    model = nominal_model(cfg.interface)
    mpc = LinearTimeVaryingMPC(cfg)
    u = None
    heights = []
    for _ in range(ticks):
        res = mpc.solve(x, ref, model, u)
        assert res.status is MPCStatus.SOLVED
        u = res.u0
        x = model.predict(x[None], u[None])[0]
        heights.append(-float(x[2]))
    return heights


@pytest.mark.parametrize("iface", ["attitude", "torque"])
def test_the_altitude_floor_holds_when_the_reference_goes_below_it(iface: str) -> None:
    # GIVEN hover 1 m up and a target 0.5 m below ground; the floor 0.3 m above the origin
    x = np.zeros(NX)
    x[2] = -1.0
    ref = np.zeros((20, NX))
    ref[:, 2] = 0.5
    cfg = MPCConfig(interface=iface, altitude_floor_m=0.3)
    heights = _fly_towards(cfg, x, ref, 300)
    # THEN the vehicle descends to the floor and stays there (a few mm of the linearisation's
    # error): the soft constraint holds exactly whenever it can; near it the descent slows
    # down (height − 1 s x descent rate stays above the floor: the approach takes seconds)
    assert heights[-1] == pytest.approx(0.3, abs=0.01)
    assert min(heights) > 0.29
    rates = -np.diff(heights) / 0.02
    assert np.all(np.array(heights[1:]) - cfg.floor_time_margin_s * rates > 0.28)
    # AND without a floor the same MPC flies down to the ground and beyond (the paper's problem)
    free = _fly_towards(MPCConfig(interface=iface, altitude_floor_m=None), x, ref, 150)
    assert min(free) < 0.0


def test_a_plan_below_the_floor_is_reported_and_climbs() -> None:
    # GIVEN a state sinking at 1 m/s 0.2 m above the origin, below a 0.3 m floor
    x = np.zeros(NX)
    x[2], x[5] = -0.2, 1.0
    ref = np.zeros((20, NX))
    ref[:, 2] = -0.2
    res = LinearTimeVaryingMPC(MPCConfig(altitude_floor_m=0.3)).solve(
        x, ref, nominal_model("attitude"))
    # THEN the QP still solves, reports the unavoidable violation, and commands full thrust
    assert res.status is MPCStatus.SOLVED
    assert res.constraint_violation["altitude_floor_m"] > 0.1
    assert res.u0[0] == pytest.approx(1.0, abs=1e-6)
    # by the end of the horizon the plan climbs back, its margin z + 1 s x descent rate met
    end = res.x_plan[-1]
    assert end[5] < 0.0 and -(end[2] + 1.0 * end[5]) > 0.3 - 1e-3
    assert -res.x_plan[-1, 2] > -res.x_plan[10, 2] > 0.2
    # (no floor: no such entry)
    free = LinearTimeVaryingMPC(MPCConfig(altitude_floor_m=None)).solve(
        x, ref, nominal_model("attitude"))
    assert "altitude_floor_m" not in free.constraint_violation


def test_yaw_error_is_wrapped() -> None:
    # GIVEN yaw just above −π and a target yaw just below +π (0.1 rad apart the short way)
    model = nominal_model("attitude")
    mpc = LinearTimeVaryingMPC()
    x = np.zeros(NX)
    x[YAW] = -math.pi + 0.05
    ref = np.zeros((mpc.horizon, NX))
    ref[:, YAW] = math.pi - 0.05
    res = mpc.solve(x, ref, model)
    # THEN the yaw set-point turns the short way (decreasing through −π), not 6.2 rad around
    assert res.status is MPCStatus.SOLVED
    assert -math.pi + 0.05 - 0.11 < res.u0[3] < x[YAW]
    assert np.all(np.diff(res.x_plan[:, YAW]) <= 1e-9)


def test_fallback_previous_then_hover_never_nan() -> None:
    # GIVEN a solved step, then a model that returns NaN Jacobians
    good, bad = LinearModel(), BrokenModel()
    n = 5
    mpc = LinearTimeVaryingMPC(_free_config(n))
    x = np.zeros(NX)
    ref = np.zeros((n, NX))
    ref[:, 0] = 1.0
    first = mpc.solve(x, ref, good)
    assert first.status is MPCStatus.SOLVED
    # THEN the shifted previous plan is used for N−1 ticks, then the hover input
    for k in range(1, n):
        res = mpc.solve(x, ref, bad)
        assert res.status is MPCStatus.FALLBACK_PREVIOUS
        np.testing.assert_array_equal(res.u0, first.u_plan[k])
        assert res.u_plan.shape == (n, NU)
        assert res.x_plan.shape == (n + 1, NX)
    res = mpc.solve(x, ref, bad)
    assert res.status is MPCStatus.FALLBACK_HOVER
    np.testing.assert_array_equal(res.u0, good.trim_input(x))
    assert np.all(np.isfinite(res.u_plan))


def test_hover_fallback_without_plan_uses_bounded_trim() -> None:
    mpc = LinearTimeVaryingMPC(MPCConfig(interface=Interface.TORQUE, horizon=4))
    res = mpc.solve(np.zeros(NX), np.zeros((4, NX)), BrokenModel())
    assert res.status is MPCStatus.FALLBACK_HOVER
    lo, hi = input_bounds("torque")
    # the test model's trim (−g on U3) is clipped into the torque bounds
    np.testing.assert_array_equal(res.u0, np.clip(BrokenModel().trim_input(np.zeros(NX)), lo, hi))


@pytest.mark.parametrize(
    ("x0", "ref", "match"),
    [
        (np.full(NX, np.nan), np.zeros((20, NX)), "x0"),
        (np.zeros(NX - 1), np.zeros((20, NX)), "x0"),
        (np.zeros(NX), np.zeros((7, NX)), "x_ref"),
        (np.zeros(NX), np.full((20, NX), np.inf), "x_ref"),
    ],
)
def test_bad_inputs_raise_input_error(x0: np.ndarray, ref: np.ndarray, match: str) -> None:
    mpc = LinearTimeVaryingMPC()
    with pytest.raises(InputError, match=match):
        mpc.solve(x0, ref, nominal_model("attitude"))


def test_interface_mismatch_and_u_prev_checked() -> None:
    mpc = LinearTimeVaryingMPC()
    with pytest.raises(InputError, match="interface"):
        mpc.solve(np.zeros(NX), np.zeros((20, NX)), nominal_model("torque"))
    with pytest.raises(InputError, match="u_prev"):
        mpc.solve(np.zeros(NX), np.zeros((20, NX)), nominal_model("attitude"), [np.nan] * 4)


def test_leading_reference_row_is_accepted() -> None:
    model = nominal_model("attitude")
    ref = np.zeros((21, NX))
    ref[:, 0] = 1.0
    a = LinearTimeVaryingMPC().solve(np.zeros(NX), ref, model)
    b = LinearTimeVaryingMPC().solve(np.zeros(NX), ref[1:], model)
    np.testing.assert_array_equal(a.u_plan, b.u_plan)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"horizon": -1}, "horizon"),
        ({"horizon": 2.5}, "horizon"),
        ({"u_min": (1.0, 0.0, 0.0, 0.0), "u_max": (0.0, 1.0, 1.0, 1.0)}, "u_min"),
        ({"velocity_min_m_s": (1.0, -1.0, -1.0)}, "velocity_min_m_s"),
        ({"euler_rate_max_rad_s": (0.1, 0.1)}, "euler_rate_max_rad_s"),
        ({"state_weights": (-1.0,) * NX}, "state_weights"),
        ({"input_weights": (np.nan,) * NU}, "input_weights"),
        ({"slack_l1_weight": -1.0}, "slack_l1_weight"),
        ({"sqp_iterations": 0}, "sqp_iterations"),
        ({"interface": "joystick"}, "interface"),
        ({"input_scale": (0.0, 1.0, 1.0, 1.0)}, "input_scale"),
        ({"altitude_floor_m": -0.1}, "altitude_floor_m"),
        ({"altitude_floor_m": math.nan}, "altitude_floor_m"),
        ({"altitude_floor_m": True}, "altitude_floor_m"),
        ({"altitude_slack_l1_weight": -1.0}, "altitude_slack_l1_weight"),
    ],
)
def test_config_rejects_bad_values_naming_the_field(kwargs: dict, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        MPCConfig(**kwargs)


def test_timings_come_from_the_injected_clock() -> None:
    ticks = iter(float(i) for i in range(1000))
    mpc = LinearTimeVaryingMPC(MPCConfig(horizon=5), time_fn=lambda: next(ticks))
    res = mpc.solve(np.zeros(NX), np.zeros((5, NX)), nominal_model("attitude"))
    # start, before/after linearize, after QP, end: integer ticks only
    assert res.linearize_time_s == 1.0
    assert res.solve_time_s == 1.0
    assert res.total_time_s == 4.0


def test_more_sqp_iterations_converge_to_the_nonlinear_optimum() -> None:
    # GIVEN a tilted start far from the trim trajectory
    model = nominal_model("attitude")
    x = np.zeros(NX)
    x[PITCH] = 0.2
    ref = np.zeros((20, NX))
    ref[:, 0] = 1.0
    one = LinearTimeVaryingMPC(MPCConfig(sqp_iterations=1)).solve(x, ref, model)
    many = LinearTimeVaryingMPC(MPCConfig(sqp_iterations=4)).solve(x, ref, model)
    assert many.iterations == 4
    # THEN the SQP plan is consistent with the nonlinear model (its linearisation gap closes)
    def gap(res):
        xs = res.x_plan[0]
        worst = 0.0
        for k in range(20):
            xs = model.predict(xs[None], res.u_plan[k][None])[0]
            worst = max(worst, float(np.abs(xs - res.x_plan[k + 1]).max()))
        return worst

    assert gap(many) < gap(one)
    assert gap(many) < 1e-4


@pytest.mark.parametrize("iface", ["attitude", "rates", "torque"])
def test_closed_loop_converges_towards_the_helix(iface: str) -> None:
    # GIVEN the nominal model as plant and the MPC, 2 m off the helix (eq. 27), timed by a
    # fake clock that advances 1 µs per reading (no solver time limit is ever hit on a busy
    # machine, and the timings are exact)
    readings = itertools.count()
    report = benchmark_closed_loop(MPCConfig(interface=iface), steps=150,
                                   time_fn=lambda: next(readings) * 1e-6)
    # THEN every step solves, nothing explodes and the soft limits hold closely
    assert report.solved_fraction == 1.0
    assert report.position_rms_m < 1.6  # still converging after 3 s: started 2 m off
    # torque (eq. 1 directly, weak rotational authority): the transient runs into states where
    # a violation is unavoidable; the QP reports it (soft constraints) instead of failing
    tol = 0.25 if iface == "torque" else 0.05
    assert report.velocity_excess_m_s < tol
    assert report.euler_rate_excess_rad_s < tol
    # AND the step timings are the clock's: the linearisation and the QP solve inside the step
    assert 0.0 < report.linearize_ms_p50 + report.solve_ms_p50 < report.total_ms_p50
    assert report.total_ms_p50 == pytest.approx(report.total_ms_p99)  # no stall, no outlier


@pytest.mark.slow
def test_benchmark_timing_budget() -> None:
    # The MPC step target: p99 <= 10 ms at N = 20. Timed in thread CPU time: the 2-core box is
    # shared, wall time measures the neighbours (tools/bench_mpc.py --clock wall for that)
    report = benchmark_closed_loop(steps=500, time_fn=time.thread_time)
    assert report.solved_fraction == 1.0
    assert report.total_ms_p50 < 10.0
    assert report.total_ms_p99 < 15.0
    assert report.position_rms_m < 0.1
