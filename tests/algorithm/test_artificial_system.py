"""Artificial system (eq. 4–11, 18): learning, variants, Jacobians, convergence, bad input."""

from __future__ import annotations

import itertools
import logging
import math
from collections.abc import Callable
from dataclasses import replace

import numpy as np
import pytest

from pmpc_offboard.algorithm.artificial_system import ArtificialSystem
from pmpc_offboard.algorithm.experience_pool import ExperiencePool, PoolSnapshot
from pmpc_offboard.algorithm.layout import Interface
from pmpc_offboard.algorithm.learner_config import LearnerConfig
from pmpc_offboard.algorithm.learning_law import (
    learning_rate_bound,
    lyapunov_function,
    paper_update,
    sigmoid,
    sigmoid_feature_bound,
    stop_test_value,
)
from pmpc_offboard.algorithm.optional_torch import torch_available
from pmpc_offboard.errors import ConfigError, InputError, PmpcError

G = 9.81
DT = 0.02


def mlp_config(**fields: object) -> LearnerConfig:
    """Return an MLP learner's config; skips the test without torch (the [mlp] extra)."""
    pytest.importorskip("torch")
    return LearnerConfig(method="mlp_adam", **fields)  # type: ignore[arg-type]


# ------------------------------------------------------------------------------------------
# A known plant: vehicle + attitude loop (attitude interface), nonlinear, with drag. Pure numpy.
# ------------------------------------------------------------------------------------------


class ToyAttitudePlant:
    """u = [thrust_norm, roll_sp, pitch_sp, yaw_sp]; thrust T = u0·t_max along −body z; linear drag;
    each Euler angle follows its set-point as a 2nd-order loop. RK4, 4 substeps per 20 ms."""

    interface = Interface.ATTITUDE
    dt_s = DT

    def __init__(self, t_max: float = 20.0, drag: float = 0.3, wn: float = 8.0) -> None:
        self.t_max, self.drag, self.wn, self.zeta = t_max, drag, wn, 0.8

    def _deriv(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        cf, sf = np.cos(x[:, 6]), np.sin(x[:, 6])
        ct, st = np.cos(x[:, 7]), np.sin(x[:, 7])
        cp, sp = np.cos(x[:, 8]), np.sin(x[:, 8])
        b3 = np.stack([cf * st * cp + sf * sp, cf * st * sp - sf * cp, cf * ct], 1)
        acc = -(u[:, 0] * self.t_max)[:, None] * b3 - self.drag * x[:, 3:6]
        acc[:, 2] += G
        err = u[:, 1:4] - x[:, 6:9]
        err[:, 2] = (err[:, 2] + math.pi) % (2 * math.pi) - math.pi
        ang_acc = self.wn**2 * err - 2 * self.zeta * self.wn * x[:, 9:12]
        return np.concatenate([x[:, 3:6], acc, x[:, 9:12], ang_acc], 1)

    def predict(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        x = np.atleast_2d(np.asarray(x, float)).copy()
        u = np.atleast_2d(np.asarray(u, float))
        h = DT / 4
        for _ in range(4):
            k1 = self._deriv(x, u)
            k2 = self._deriv(x + 0.5 * h * k1, u)
            k3 = self._deriv(x + 0.5 * h * k2, u)
            k4 = self._deriv(x + h * k3, u)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return x

    def linearize(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, ...]:
        return (self.predict(x, u), *_fd_jacobians(self.predict, x, u))

    def trim_input(self, x: np.ndarray) -> np.ndarray:
        return np.array([G / self.t_max, 0.0, 0.0, float(np.asarray(x)[8])])


def _fd_jacobians(f, x: np.ndarray, u: np.ndarray, eps: float = 1e-6) -> tuple[np.ndarray, ...]:
    x = np.atleast_2d(x)
    u = np.atleast_2d(u)
    nx, nu = x.shape[1], u.shape[1]
    a = np.stack(
        [
            (f(x + eps * np.eye(nx)[j], u) - f(x - eps * np.eye(nx)[j], u)) / (2 * eps)
            for j in range(nx)
        ],
        axis=2,
    )
    b = np.stack(
        [
            (f(x, u + eps * np.eye(nu)[j]) - f(x, u - eps * np.eye(nu)[j])) / (2 * eps)
            for j in range(nu)
        ],
        axis=2,
    )
    return a, b


def _random_states(n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    x = np.zeros((n, 12))
    x[:, 0:3] = rng.uniform(-5, 5, (n, 3))
    x[:, 3:6] = rng.normal(0, 1, (n, 3))
    x[:, 6:8] = rng.normal(0, 0.2, (n, 2))
    x[:, 8] = rng.uniform(-math.pi, math.pi, n)
    x[:, 9:12] = rng.normal(0, 0.5, (n, 3))
    u = np.stack(
        [
            rng.uniform(0.3, 0.7, n),
            rng.normal(0, 0.2, n),
            rng.normal(0, 0.2, n),
            x[:, 8] + rng.normal(0, 0.3, n),
        ],
        1,
    )
    return x, u


def _plant_data(n: int, seed: int, plant: ToyAttitudePlant | None = None) -> PoolSnapshot:
    plant = plant or ToyAttitudePlant()
    x, u = _random_states(n, np.random.default_rng(seed))
    return PoolSnapshot(x, u, plant.predict(x, u))


@pytest.fixture(scope="module")
def train() -> PoolSnapshot:
    return _plant_data(1500, seed=1)


@pytest.fixture(scope="module")
def test_set() -> PoolSnapshot:
    return _plant_data(500, seed=2)


# ------------------------------------------------------------------------------------------
# Configuration and API input
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("learning_rate", 0.0),
        ("learning_rate", -0.01),
        ("learning_rate", math.nan),
        ("hidden_units", 0),
        ("max_iterations", -1),
        ("zeta", 0.0),
        ("method", "sgd"),
        ("target", "acceleration"),
        ("features", "pixels"),
        ("forgetting_factor", 0.0),
        ("forgetting_factor", 1.5),
        ("gamma_m", 1.0),
        ("ridge", -1e-3),
        ("min_samples", 0),
        ("seed", -1),
        ("mlp_hidden", ()),
        ("batch_size", 0),
    ],
)
def test_config_out_of_range_is_rejected_naming_the_field(field: str, value: object) -> None:
    with pytest.raises(ConfigError, match=field):
        LearnerConfig(**{field: value})  # type: ignore[arg-type]


def test_paper_config_is_the_paper_form() -> None:
    cfg = LearnerConfig.paper()
    assert (cfg.method, cfg.target, cfg.linear_skip, cfg.learning_rate) == (
        "paper_gd",
        "state",
        False,
        0.01,
    )
    assert (cfg.features, cfg.phi) == ("raw", "sigmoid")  # T_k = [S, U]; Φ and Ψ sigmoid


def test_sigmoid_phi_is_a_sigmoid_of_the_random_layer_under_the_sigmoid_psi(
    train: PoolSnapshot,
) -> None:
    # GIVEN the paper's network fitted on flight data
    sys_ = ArtificialSystem(LearnerConfig.paper(max_iterations=5))
    sys_.fit(train)
    net = sys_.model()._net
    zn = np.random.default_rng(3).normal(0.0, 1.0, (7, net.w_in.shape[1]))
    # THEN Ψ(Φ(z)) = σ(σ(W z + b)): every feature in (σ(0), σ(1)) = (0.5, 0.731)
    psi = net.psi(zn)
    np.testing.assert_allclose(psi, sigmoid(sigmoid(zn @ net.w_in.T + net.b_in)), rtol=1e-15)
    assert psi.shape == (7, 64) and np.all((psi > 0.5) & (psi < 0.7311))


def test_residual_target_needs_a_nominal_model() -> None:
    with pytest.raises(ConfigError, match="nominal"):
        ArtificialSystem(LearnerConfig(target="residual"))


def test_learner_rejects_bad_dt_and_dimensions() -> None:
    with pytest.raises(ConfigError, match="dt_s"):
        ArtificialSystem(dt_s=0.0)
    with pytest.raises(ConfigError, match="features='quadrotor'"):
        ArtificialSystem(nx=5, nu=2)


def test_model_before_any_fit_raises() -> None:
    with pytest.raises(PmpcError, match="fit"):
        ArtificialSystem().model()


def test_fit_with_too_few_samples_is_skipped(train: PoolSnapshot) -> None:
    sys_ = ArtificialSystem(LearnerConfig(min_samples=50))
    small = PoolSnapshot(train.s[:10], train.u[:10], train.s_next[:10])
    report = sys_.fit(small)
    assert report.skipped is not None and "min_samples" in report.skipped
    assert report.version == 0 and not sys_.fitted


def test_non_finite_or_misshaped_input_raises_at_the_api(train: PoolSnapshot) -> None:
    sys_ = ArtificialSystem()
    sys_.fit(train)
    m = sys_.model()
    x, u = train.s[:3].copy(), train.u[:3].copy()
    x[1, 4] = np.nan
    with pytest.raises(InputError, match="x contains non-finite"):
        m.predict(x, u)
    u[0, 0] = np.inf
    with pytest.raises(InputError, match="u contains non-finite"):
        m.linearize(train.s[:3], u)
    with pytest.raises(InputError, match=r"u must have shape"):
        m.predict(train.s[:3], train.u[:3, :3])
    with pytest.raises(InputError, match="batch sizes"):
        m.predict(train.s[:3], train.u[:2])
    bad = PoolSnapshot(train.s[:20].copy(), train.u[:20], train.s_next[:20])
    bad.s[3, 3] = np.nan
    with pytest.raises(InputError, match=r"snapshot\.s "):
        sys_.fit(bad)
    with pytest.raises(InputError, match="budget"):
        sys_.fit(train, budget=0)


# ------------------------------------------------------------------------------------------
# Known linear system: recovered exactly
# ------------------------------------------------------------------------------------------


def _linear_system(seed: int = 3) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    nx, nu = 5, 2
    a = np.eye(nx) + 0.05 * rng.standard_normal((nx, nx))
    b = 0.1 * rng.standard_normal((nx, nu))
    c = 0.01 * rng.standard_normal(nx)
    return a, b, c


def _linear_data(n: int, seed: int) -> PoolSnapshot:
    a, b, c = _linear_system()
    rng = np.random.default_rng(seed)
    x = rng.normal(0, 1, (n, 5))
    u = rng.normal(0, 1, (n, 2))
    return PoolSnapshot(x, u, x @ a.T + u @ b.T + c)


@pytest.mark.parametrize(
    "cfg",
    [
        LearnerConfig(features="raw", method="lstsq", target="state", ridge=0.0),
        LearnerConfig(features="raw", method="lstsq", target="delta", ridge=0.0),
        LearnerConfig(
            features="raw",
            method="rls",
            target="delta",
            forgetting_factor=1.0,
            rls_initial_variance=1e8,
        ),
    ],
    ids=["lstsq-state", "lstsq-delta", "rls-delta"],
)
def test_known_linear_system_is_recovered_exactly(cfg: LearnerConfig) -> None:
    # GIVEN transitions of x+ = A x + B u + c and the raw feature map [S, U] with the linear skip
    a, b, _ = _linear_system()
    sys_ = ArtificialSystem(cfg, interface=Interface.TORQUE, nx=5, nu=2)
    sys_.fit(_linear_data(400, seed=4))
    m = sys_.model()
    # WHEN it predicts fresh data and is linearised anywhere
    fresh = _linear_data(100, seed=5)
    f, a_hat, b_hat = m.linearize(fresh.s, fresh.u)
    # THEN predictions and Jacobians are those of the true system
    tol = 1e-9 if cfg.method == "lstsq" else 1e-5
    np.testing.assert_allclose(m.predict(fresh.s, fresh.u), fresh.s_next, atol=tol)
    np.testing.assert_allclose(f, fresh.s_next, atol=tol)
    np.testing.assert_allclose(a_hat, np.broadcast_to(a, a_hat.shape), atol=tol * 10)
    np.testing.assert_allclose(b_hat, np.broadcast_to(b, b_hat.shape), atol=tol * 10)
    err = m.prediction_error(fresh)
    assert err.n == 100 and err.horizon == 1 and float(err.rms.max()) < tol


def test_rollout_error_of_an_exact_model_is_zero_and_validated() -> None:
    a, b, c = _linear_system()
    sys_ = ArtificialSystem(
        LearnerConfig(features="raw", ridge=0.0), interface=Interface.TORQUE, nx=5, nu=2
    )
    sys_.fit(_linear_data(300, seed=6))
    rng = np.random.default_rng(7)
    u = rng.normal(0, 1, (40, 2))
    x = np.zeros((41, 5))
    for k in range(40):
        x[k + 1] = a @ x[k] + b @ u[k] + c
    r = sys_.model().rollout_error(x, u, horizon=10)
    assert r.n == 31 and r.horizon == 10 and float(r.rms.max()) < 1e-8
    with pytest.raises(InputError, match="horizon"):
        sys_.model().rollout_error(x, u, horizon=41)


# ------------------------------------------------------------------------------------------
# Learning the nonlinear plant
# ------------------------------------------------------------------------------------------


def test_default_learner_learns_the_plant_to_the_stated_one_step_error(
    train: PoolSnapshot, test_set: PoolSnapshot
) -> None:
    # GIVEN 1500 random transitions of the attitude-loop plant (30 s at 50 Hz)
    sys_ = ArtificialSystem()  # lstsq, delta target, translation-invariant features
    report = sys_.fit(train)
    assert report.converged and report.version == 1 and report.iterations == 1
    err = sys_.model().prediction_error(test_set)
    # THEN on held-out data the one-step error is small (measured: 0.4 mm, 1 mm/s, 2e-5 rad,
    # 1e-2 rad/s): stated bounds below
    assert float(err.rms[0:3].max()) < 1e-4  # m
    assert float(err.rms[3:6].max()) < 3e-3  # m/s
    assert float(err.rms[6:9].max()) < 1e-3  # rad
    assert float(err.rms[9:12].max()) < 3e-2  # rad/s


def test_translation_invariance_generalises_to_unseen_positions(train: PoolSnapshot) -> None:
    # GIVEN a model trained with positions in ±5 m, WHEN asked 100 m away THEN equally good
    sys_ = ArtificialSystem()
    sys_.fit(train)
    far = _plant_data(300, seed=9)
    shifted = PoolSnapshot(
        far.s + np.r_[100.0, -80.0, -30.0, np.zeros(9)],
        far.u,
        far.s_next + np.r_[100.0, -80.0, -30.0, np.zeros(9)],
    )
    e_near = sys_.model().prediction_error(far).rms
    e_far = sys_.model().prediction_error(shifted).rms
    np.testing.assert_allclose(e_far, e_near, rtol=1e-6, atol=1e-9)


def test_delta_target_beats_the_papers_state_target(
    train: PoolSnapshot, test_set: PoolSnapshot
) -> None:
    # Same paper rule (eq. 10) and budget: predicting the change learns far faster (the state
    # target must first re-learn S_{k+1} ≈ S_k: docs/design.md, "The paper's method")
    budget = 300
    paper = ArtificialSystem(LearnerConfig.paper(max_iterations=budget))
    delta = ArtificialSystem(LearnerConfig.paper(max_iterations=budget, target="delta"))
    paper.fit(train)
    delta.fit(train)
    e_paper = paper.model().prediction_error(test_set).rms
    e_delta = delta.model().prediction_error(test_set).rms
    assert float(e_delta[3:6].max()) < 0.2 * float(e_paper[3:6].max())


def test_closed_form_solve_beats_gradient_descent(
    train: PoolSnapshot, test_set: PoolSnapshot
) -> None:
    gd = ArtificialSystem(LearnerConfig(method="paper_gd", learning_rate=0.002, max_iterations=300))
    ls = ArtificialSystem(LearnerConfig(method="lstsq"))
    r_gd, r_ls = gd.fit(train), ls.fit(train)
    assert r_ls.train_error < r_gd.train_error
    assert float(ls.model().prediction_error(test_set).rms[3:6].max()) < float(
        gd.model().prediction_error(test_set).rms[3:6].max()
    )


def test_mlp_adam_learns_the_plant(train: PoolSnapshot, test_set: PoolSnapshot) -> None:
    sys_ = ArtificialSystem(mlp_config(max_iterations=300))
    r = sys_.fit(train)
    assert r.iterations == 300 and math.isfinite(r.train_error)
    err = sys_.model().prediction_error(test_set)
    assert float(err.rms[3:6].max()) < 1.2e-2  # m/s (measured 6e-3 after 300 steps)


class _WrongNominal:
    """The plant's structure with 10 % less thrust gain, no drag and a slower loop."""

    interface = Interface.ATTITUDE
    dt_s = DT

    def __init__(self) -> None:
        self._p = ToyAttitudePlant(t_max=18.0, drag=0.0, wn=7.0)

    def predict(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        return self._p.predict(x, u)

    def linearize(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, ...]:
        return self._p.linearize(x, u)

    def trim_input(self, x: np.ndarray) -> np.ndarray:
        return self._p.trim_input(x)


def test_residual_on_a_wrong_nominal_beats_the_nominal(
    train: PoolSnapshot, test_set: PoolSnapshot
) -> None:
    nominal = _WrongNominal()
    sys_ = ArtificialSystem(LearnerConfig(target="residual"), nominal=nominal)
    sys_.fit(train)
    e_nom = np.sqrt(np.mean((nominal.predict(test_set.s, test_set.u) - test_set.s_next) ** 2, 0))
    e_res = sys_.model().prediction_error(test_set).rms
    assert float(e_res[3:6].max()) < 0.1 * float(e_nom[3:6].max())
    np.testing.assert_allclose(
        sys_.model().trim_input(test_set.s[0]), nominal.trim_input(test_set.s[0])
    )


def test_trim_input_of_a_learned_model_is_the_hover_input(train: PoolSnapshot) -> None:
    sys_ = ArtificialSystem()
    sys_.fit(train)
    x = np.zeros(12)
    x[2], x[8] = -3.0, 0.7
    u = sys_.model().trim_input(x)
    assert u[0] == pytest.approx(G / 20.0, rel=0.02)
    assert abs(u[1]) < 0.01 and abs(u[2]) < 0.01
    assert u[3] == pytest.approx(0.7, abs=0.02)


# ------------------------------------------------------------------------------------------
# Jacobians vs finite differences
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("make_cfg", "interface"),
    [
        (lambda: LearnerConfig(), Interface.ATTITUDE),
        (lambda: LearnerConfig(method="rls"), Interface.ATTITUDE),
        (lambda: LearnerConfig.paper(max_iterations=20), Interface.ATTITUDE),
        (lambda: mlp_config(max_iterations=30), Interface.ATTITUDE),
        (lambda: LearnerConfig(target="residual"), Interface.ATTITUDE),
        (lambda: LearnerConfig(thrust_features=False), Interface.RATES),
        (lambda: LearnerConfig(features="raw", target="state"), Interface.TORQUE),
        (lambda: LearnerConfig(features="raw", target="state", phi="sigmoid", linear_skip=False),
         Interface.TORQUE),
    ],
    ids=["lstsq", "rls", "paper", "mlp", "residual", "rates-no-thrust-feat", "raw-state",
         "sigmoid-phi"],
)
def test_batched_jacobians_match_finite_differences(
    make_cfg: Callable[[], LearnerConfig], interface: Interface, train: PoolSnapshot
) -> None:
    cfg = make_cfg()
    nominal = _WrongNominal() if cfg.target == "residual" else None
    sys_ = ArtificialSystem(cfg, interface=interface, nominal=nominal)
    sys_.fit(PoolSnapshot(train.s[:400], train.u[:400], train.s_next[:400]))
    m = sys_.model()
    x, u = _random_states(20, np.random.default_rng(11))  # a horizon of B = 20
    f, a, b = m.linearize(x, u)
    assert f.shape == (20, 12) and a.shape == (20, 12, 12) and b.shape == (20, 12, 4)
    np.testing.assert_allclose(f, m.predict(x, u), atol=1e-12)
    a_fd, b_fd = _fd_jacobians(m.predict, x, u)
    np.testing.assert_allclose(a, a_fd, atol=2e-6, rtol=1e-5)
    np.testing.assert_allclose(b, b_fd, atol=2e-6, rtol=1e-5)


def test_single_vectors_are_accepted(train: PoolSnapshot) -> None:
    sys_ = ArtificialSystem()
    sys_.fit(train)
    m = sys_.model()
    one = m.predict(train.s[0], train.u[0])
    assert one.shape == (12,)
    np.testing.assert_array_equal(one, m.predict(train.s[:1], train.u[:1])[0])


# ------------------------------------------------------------------------------------------
# The paper's rule: bound (18), Lyapunov function (13), stop test (11)
# ------------------------------------------------------------------------------------------


def test_learning_rate_bound_formula() -> None:
    # eq. (18): min{1/(2α²), (1−γ)/(2γα²)}
    assert learning_rate_bound(2.0, 0.1) == pytest.approx(1 / 8)
    assert learning_rate_bound(2.0, 0.9) == pytest.approx(0.1 / (2 * 0.9 * 4))
    assert sigmoid_feature_bound(64) == pytest.approx(math.sqrt(65))
    with pytest.raises(InputError, match="gamma_m"):
        learning_rate_bound(1.0, 1.0)
    with pytest.raises(InputError, match="alpha_m"):
        learning_rate_bound(0.0, 0.5)


def _realisable_problem(seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Targets y = W*ᵀ Ψ(Φ(T)): ε = 0 meets Assumptions 1–2 for every γ_m."""
    rng = np.random.default_rng(seed)
    z = rng.normal(0, 1, (300, 6))
    psi = sigmoid(z @ rng.normal(0, 1 / math.sqrt(6), (6, 25)) + rng.normal(0, 1, 25))
    w_star = rng.normal(0, 1, (25, 3))
    return psi, w_star, psi @ w_star


def test_paper_update_decreases_the_lyapunov_function_within_the_bound() -> None:
    psi, w_star, y = _realisable_problem()
    alpha_m = float(np.max(np.linalg.norm(psi, axis=1)))
    assert alpha_m <= sigmoid_feature_bound(25)  # Assumption 2 with the analytic bound
    lr = 0.9 * learning_rate_bound(alpha_m, gamma_m=0.1)
    w = np.zeros_like(w_star)
    values = []
    for _ in range(200):
        w, err = paper_update(w, psi, y, lr)
        values.append(lyapunov_function(err, w - w_star, lr))
    # THEN ΔL_m < 0 at every step (Theorem 1)
    assert np.all(np.diff(values) < 0)


def test_learning_rate_far_above_the_bound_diverges() -> None:
    psi, w_star, y = _realisable_problem()
    lam_max = float(np.linalg.eigvalsh(psi.T @ psi / psi.shape[0]).max())
    lr = 2.5 / lam_max  # beyond the 2/λ_max stability limit of batch gradient descent
    w = np.zeros_like(w_star)
    for _ in range(50):
        w, err = paper_update(w, psi, y, lr)
    assert lyapunov_function(err, w - w_star, lr) > 1e3


def test_stop_test_value_is_weight_change_plus_mean_error() -> None:
    w0, w1 = np.zeros((2, 2)), np.array([[1.0, 0.0], [0.0, 2.0]])
    err = np.array([[1.0, 1.0], [3.0, 1.0]])
    assert stop_test_value(w0, w1, err) == pytest.approx(5.0 + 6.0)


def test_paper_gd_warns_when_the_rate_breaks_the_bound(
    train: PoolSnapshot, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.WARNING, logger="pmpc_offboard.algorithm.artificial_system")
    sys_ = ArtificialSystem(LearnerConfig.paper(max_iterations=5, learning_rate=0.5))
    report = sys_.fit(train)
    assert report.learning_rate_bound is not None and report.learning_rate_bound < 0.5
    assert any("bound (18)" in rec.getMessage() for rec in caplog.records)
    caplog.clear()
    ok = ArtificialSystem(LearnerConfig.paper(max_iterations=5, learning_rate=1e-4))
    ok.fit(train)
    assert not any("bound (18)" in rec.getMessage() for rec in caplog.records)


def test_paper_gd_stops_when_the_stop_test_holds() -> None:
    # GIVEN a linear system (realisable with the skip), the paper's lr 0.01 (within the bound
    # (18) here) and a tolerance ζ = 1e-3 (measured: the test holds after ~11 650 steps)
    cfg = LearnerConfig(
        features="raw", method="paper_gd", target="delta", zeta=1e-3, max_iterations=20000
    )
    sys_ = ArtificialSystem(cfg, interface=Interface.TORQUE, nx=5, nu=2)
    report = sys_.fit(_linear_data(300, seed=4))
    assert report.learning_rate_bound is not None and report.learning_rate_bound > 0.01
    assert report.converged and report.iterations < 20000
    assert report.stop_test_value <= 1e-3


def test_paper_gd_error_decreases_over_successive_fits(train: PoolSnapshot) -> None:
    sys_ = ArtificialSystem(LearnerConfig.paper(max_iterations=50, learning_rate=1e-3))
    errors = [sys_.fit(train).train_error for _ in range(4)]
    assert all(b < a for a, b in itertools.pairwise(errors))


# ------------------------------------------------------------------------------------------
# Online behaviour: versions, immutability, determinism, tracking a change (RLS vs lstsq)
# ------------------------------------------------------------------------------------------


def test_versions_increase_and_published_models_are_immutable(train: PoolSnapshot) -> None:
    sys_ = ArtificialSystem()
    sys_.fit(PoolSnapshot(train.s[:200], train.u[:200], train.s_next[:200]))
    m1 = sys_.model()
    before = m1.predict(train.s[:5], train.u[:5])
    sys_.fit(train)
    m2 = sys_.model()
    assert (m1.version, m2.version, sys_.version) == (1, 2, 2)
    np.testing.assert_array_equal(m1.predict(train.s[:5], train.u[:5]), before)
    assert not np.array_equal(m2.predict(train.s[:5], train.u[:5]), before)


@pytest.mark.parametrize(
    "make_cfg",
    [
        lambda: LearnerConfig(),
        lambda: LearnerConfig(method="rls"),
        lambda: mlp_config(max_iterations=20),
        lambda: LearnerConfig.paper(max_iterations=20),
    ],
    ids=["lstsq", "rls", "mlp", "paper"],
)
def test_same_data_and_seed_give_the_same_weights_bit_for_bit(
    make_cfg: Callable[[], LearnerConfig], train: PoolSnapshot
) -> None:
    cfg = make_cfg()
    snap = PoolSnapshot(train.s[:300], train.u[:300], train.s_next[:300])
    preds = []
    for _ in range(2):
        sys_ = ArtificialSystem(cfg)
        sys_.fit(snap)
        preds.append(sys_.model().predict(train.s[-50:], train.u[-50:]))
    np.testing.assert_array_equal(preds[0], preds[1])
    other = ArtificialSystem(replace(cfg, seed=cfg.seed + 1))
    other.fit(snap)
    assert not np.array_equal(other.model().predict(train.s[-50:], train.u[-50:]), preds[0])


def test_rls_absorbs_only_new_rows(train: PoolSnapshot) -> None:
    pool = ExperiencePool(500)
    sys_ = ArtificialSystem(LearnerConfig(method="rls"))
    for i in range(300):
        pool.add(train.s[i], train.u[i], train.s_next[i])
    assert sys_.fit(pool.snapshot()).iterations == 300
    assert sys_.fit(pool.snapshot()).iterations == 0
    for i in range(300, 340):
        pool.add(train.s[i], train.u[i], train.s_next[i])
    r = sys_.fit(pool.snapshot(), budget=25)
    assert r.iterations == 25 and not r.converged
    r = sys_.fit(pool.snapshot())
    assert r.iterations == 15 and r.converged


@pytest.mark.parametrize("method", ["rls", "lstsq"])
def test_learner_tracks_a_dynamics_change_through_the_pool(method: str) -> None:
    # GIVEN a pool of 𝒩 = 400 learnt on the nominal plant, THEN the plant loses 25 % thrust
    # (payload / rotor loss): after 𝒩 new transitions the learner models the new plant
    before, after = ToyAttitudePlant(), ToyAttitudePlant(t_max=15.0)
    pool = ExperiencePool(400)
    sys_ = ArtificialSystem(LearnerConfig(method=method, forgetting_factor=0.99))
    old, new = _plant_data(400, 20, before), _plant_data(400, 21, after)
    for i in range(400):
        pool.add(old.s[i], old.u[i], old.s_next[i])
    sys_.fit(pool.snapshot())
    check = _plant_data(300, 22, after)
    stale = float(sys_.model().prediction_error(check).rms[3:6].max())
    for i in range(400):
        pool.add(new.s[i], new.u[i], new.s_next[i])
        if i % 50 == 49:
            sys_.fit(pool.snapshot())
    fresh = float(sys_.model().prediction_error(check).rms[3:6].max())
    assert stale > 0.02  # the change is visible: > 2 cm/s one-step velocity error
    assert fresh < 0.1 * stale


def test_rls_absorbing_in_chunks_equals_absorbing_at_once(train: PoolSnapshot) -> None:
    # GIVEN the same snapshot (so the same normalisation), absorbed at once or in 3 chunks
    cfg = LearnerConfig(method="rls", forgetting_factor=0.995)
    snap = PoolSnapshot(train.s[:600], train.u[:600], train.s_next[:600])
    once, chunked = ArtificialSystem(cfg), ArtificialSystem(cfg)
    assert once.fit(snap).iterations == 600
    assert [chunked.fit(snap, budget=b).iterations for b in (200, 250, 1000)] == [200, 250, 150]
    # THEN the discounted information, hence the model, is the same
    x, u = train.s[-20:], train.u[-20:]
    np.testing.assert_allclose(chunked.model().predict(x, u), once.model().predict(x, u), atol=1e-9)


def test_rls_forgetting_discounts_old_rows() -> None:
    # GIVEN data of y = +1·x then y = −1·x: with strong forgetting the estimate follows the
    # latest data, without forgetting it averages
    rng = np.random.default_rng(0)
    x = rng.normal(0, 1, (400, 1))
    s_next = np.where(np.arange(400)[:, None] < 200, x, -x)
    snap = PoolSnapshot(x, np.zeros((400, 1)), s_next)
    probe = np.array([[1.0]]), np.zeros((1, 1))
    pred = {}
    for lam in (1.0, 0.95):
        cfg = LearnerConfig(
            features="raw", target="state", method="rls", forgetting_factor=lam, hidden_units=2
        )
        sys_ = ArtificialSystem(cfg, interface=Interface.TORQUE, nx=1, nu=1)
        sys_.fit(snap)
        pred[lam] = float(sys_.model().predict(*probe)[0, 0])
    assert abs(pred[1.0]) < 0.3  # the average of +1 and −1
    assert pred[0.95] == pytest.approx(-1.0, abs=1e-2)


# ------------------------------------------------------------------------------------------
# Measured comparison of the variants on a flight (slow: run with -m slow, log shows the table)
# ------------------------------------------------------------------------------------------


def excitation_flight(
    duration_s: float, seed: int, plant: ToyAttitudePlant
) -> tuple[np.ndarray, np.ndarray]:
    """States (T+1, 12) and inputs (T, 4) of a flight between random targets (a PD law plus
    coloured noise on the commanded acceleration), 50 Hz."""
    rng = np.random.default_rng(seed)
    n = round(duration_s / DT)
    x = np.zeros((n + 1, 12))
    x[0, 2] = -1.0
    u = np.zeros((n, 4))
    target, yaw_sp, noise = np.array([0.0, 0.0, -1.0]), 0.0, np.zeros(3)
    for k in range(n):
        if k % 100 == 0:
            target = np.array([rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(-3, -1)])
        noise += -0.1 * noise + 0.3 * rng.standard_normal(3)
        yaw_sp += 0.01 * rng.standard_normal()
        acc = np.clip(-2.0 * (x[k, 0:3] - target) - 2.0 * x[k, 3:6] + noise, -4, 4)
        c, s = math.cos(x[k, 8]), math.sin(x[k, 8])
        a_fwd, a_right = c * acc[0] + s * acc[1], -s * acc[0] + c * acc[1]
        u[k] = [
            np.clip((G - acc[2]) / plant.t_max, 0, 1),
            np.clip(a_right / G, -0.5, 0.5),
            np.clip(-a_fwd / G, -0.5, 0.5),
            yaw_sp,
        ]
        x[k + 1] = plant.predict(x[k], u[k])[0]
    return x, u


@pytest.mark.slow
def test_variant_comparison_on_a_flight(caplog: pytest.LogCaptureFixture) -> None:
    # GIVEN 40 s of flight for training and the next 20 s for testing
    caplog.set_level(logging.INFO)
    log = logging.getLogger("variant-comparison")
    x, u = excitation_flight(60.0, 1, ToyAttitudePlant())
    n_train = 2000
    train = PoolSnapshot.from_sequence(x[: n_train + 1], u[:n_train])
    xs, us = x[n_train:], u[n_train:]
    test = PoolSnapshot.from_sequence(xs, us)
    variants = {
        "paper (gd, state, pure sigmoid)": LearnerConfig.paper(max_iterations=500),
        "paper_gd delta": LearnerConfig(method="paper_gd", learning_rate=0.002, max_iterations=500),
        "lstsq state": LearnerConfig(target="state"),
        "lstsq delta, no thrust features": LearnerConfig(thrust_features=False),
        "lstsq delta": LearnerConfig(),
        "rls delta": LearnerConfig(method="rls"),
        "lstsq residual": LearnerConfig(target="residual"),
    }
    if torch_available():  # the MLP is the optional [mlp] extra; the checks below do not need it
        variants["mlp_adam delta (1000 steps)"] = mlp_config(max_iterations=1000)
    pos20: dict[str, float] = {}
    for name, cfg in variants.items():
        sys_ = ArtificialSystem(cfg, nominal=_WrongNominal() if cfg.target == "residual" else None)
        sys_.fit(train)
        m = sys_.model()
        e1, e20 = m.prediction_error(test), m.rollout_error(xs, us, 20)
        pos20[name] = float(e20.rms[0:3].max())
        log.info(
            "%-34s 1-step vel %.1e m/s, rate %.1e rad/s | 20-step pos %.1e m, vel %.1e m/s",
            name,
            e1.rms[3:6].max(),
            e1.rms[9:12].max(),
            pos20[name],
            e20.rms[3:6].max(),
        )
    # THEN (measured ordering, with margins)
    assert pos20["lstsq residual"] < pos20["lstsq delta"] < pos20["lstsq state"]
    assert pos20["lstsq delta"] < 0.1 * pos20["lstsq delta, no thrust features"]
    assert pos20["lstsq delta"] < 0.01 * pos20["paper (gd, state, pure sigmoid)"]
    assert pos20["lstsq delta"] < 5e-3  # m after 0.4 s open loop


@pytest.mark.slow
def test_tracking_a_dynamics_change_windowed_lstsq_vs_rls(caplog: pytest.LogCaptureFixture) -> None:
    # GIVEN 40 s of flight, then the plant loses 25 % thrust (t_max 20 -> 15 N) and flies 30 s
    # more; pool 𝒩 = 1000 (20 s), a fit every 25 transitions (0.5 s)
    caplog.set_level(logging.INFO)
    log = logging.getLogger("tracking-comparison")
    x1, u1 = excitation_flight(40.0, 3, ToyAttitudePlant())
    x2, u2 = excitation_flight(30.0, 4, ToyAttitudePlant(t_max=15.0))
    xc, uc = excitation_flight(20.0, 5, ToyAttitudePlant(t_max=15.0))
    check = PoolSnapshot.from_sequence(xc, uc)
    marks = (250, 500, 1000, 1500)  # transitions after the change: 5, 10, 20, 30 s
    after: dict[str, list[float]] = {}
    for name, cfg in {
        "lstsq window": LearnerConfig(),
        "rls 0.999": LearnerConfig(method="rls", forgetting_factor=0.999),
        "rls 0.99": LearnerConfig(method="rls", forgetting_factor=0.99),
    }.items():
        pool, sys_ = ExperiencePool(1000), ArtificialSystem(cfg)
        errors = []
        for xs, us, record in ((x1, u1, False), (x2, u2, True)):
            for k in range(us.shape[0]):
                pool.add(xs[k], us[k], xs[k + 1])
                if k % 25 == 24:
                    sys_.fit(pool.snapshot())
                    if record and k + 1 in marks:
                        errors.append(float(sys_.model().prediction_error(check).rms[3:6].max()))
        after[name] = errors
        log.info(
            "%-13s 1-step vel error 5/10/20/30 s after: %s m/s",
            name,
            " ".join(f"{e:.1e}" for e in errors),
        )
    # THEN the window has adapted once it holds only new data (20 s); RLS 0.999 not yet
    assert after["lstsq window"][2] < 2e-3
    assert after["lstsq window"][2] < after["rls 0.999"][2]
    assert after["rls 0.999"][3] < 2e-3
