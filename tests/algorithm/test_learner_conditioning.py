"""The conditioning of the gradient rule (10): what it measures and that the learner reports it."""

import numpy as np
import pytest

from pmpc_offboard.algorithm.artificial_system import ArtificialSystem
from pmpc_offboard.algorithm.experience_pool import PoolSnapshot
from pmpc_offboard.algorithm.learner_conditioning import conditioning
from pmpc_offboard.algorithm.learner_config import LearnerConfig


def test_condition_number_optimum_and_hold_on_known_features():
    # GIVEN orthogonal features with ΨᵀΨ/N = diag(4, 0.01, 0) and a target they represent
    n = 400
    t = np.arange(n)
    a = np.where(t % 2 == 0, 2.0, -2.0)  # mean square 4
    b = np.where((t // 2) % 2 == 0, 0.1, -0.1)  # mean square 0.01, orthogonal to a
    psi = np.stack([a, b, np.zeros(n)], axis=1)
    y = psi @ np.array([[1.0], [3.0], [0.0]])
    c = conditioning(psi, y, np.zeros_like(y))
    # THEN the unexcited direction is left out and the condition number is 4 / 0.01
    assert c.excited_directions == 2
    assert c.gram_condition == pytest.approx(400.0)
    assert c.gram_eigen_max == pytest.approx(4.0)
    assert c.optimal_train_error == pytest.approx(0.0, abs=1e-20)
    assert c.hold_train_error == pytest.approx(0.5 * np.mean(y[:, 0] ** 2))


def test_the_paper_learner_reports_its_conditioning_and_the_product_does_not():
    rng = np.random.default_rng(0)
    s = rng.normal(0.0, 1.0, (300, 12))
    u = rng.normal(0.0, 1.0, (300, 4))
    snap = PoolSnapshot(s, u, s + 0.01 * rng.normal(0.0, 1.0, (300, 12)))
    paper = ArtificialSystem(LearnerConfig.paper()).fit(snap, 50)
    assert paper.conditioning is not None
    assert paper.conditioning.excited_directions == 64
    # with a state target the no-change prediction is nearly exact here (S' = S + 1 % noise):
    # eq. (10) from zero weights is far from it after 50 steps
    assert paper.conditioning.hold_train_error < 0.01 * paper.train_error
    assert paper.conditioning.optimal_train_error < paper.train_error
    product = ArtificialSystem(LearnerConfig(target="delta")).fit(snap)
    assert product.conditioning is None
