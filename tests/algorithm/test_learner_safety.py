"""Learner safety in the pure core: the pool's ground guard, the supervisor, the prior band."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from pmpc_offboard.algorithm.experience_pool import ExperiencePool
from pmpc_offboard.algorithm.gate import GateConfig, default_input_gain_bounds, input_gain_ratios
from pmpc_offboard.algorithm.layout import NX, Interface
from pmpc_offboard.algorithm.model_handover import ModelSource
from pmpc_offboard.algorithm.model_supervisor import ModelSupervisor, SupervisorConfig
from pmpc_offboard.algorithm.mpc_config import MPCConfig
from pmpc_offboard.algorithm.parallel_mpc import ParallelMPC
from pmpc_offboard.algorithm.pmpc_config import PMPCConfig
from pmpc_offboard.algorithm.prior_band import PriorBand, PriorBandConfig
from pmpc_offboard.algorithm.quadrotor import QuadrotorParams, nominal_model
from pmpc_offboard.algorithm.references import Helix, Hover
from pmpc_offboard.errors import ConfigError
from tests.algorithm.test_parallel_mpc import OracleLearner

FAST_MPC = MPCConfig(horizon=8)


def _sinking(k: int, z0: float = -1.0) -> np.ndarray:
    """A vehicle sinking at 5 cm/s from z0 (NED down) in ticks of 20 ms."""
    s = np.zeros(NX)
    s[2], s[5] = z0 + 1e-3 * k, 0.05
    return s


def test_the_pool_counts_and_drops_a_transition_marked_as_ground_contact() -> None:
    pool = ExperiencePool(4)
    assert pool.add(np.zeros(NX), np.zeros(4), np.ones(NX))
    assert not pool.add(np.zeros(NX), np.zeros(4), np.ones(NX), ground_contact=True)
    assert len(pool) == 1 and pool.accepted == 1
    assert pool.rejected["ground_contact"] == 1 and pool.rejected["non_finite"] == 0


def test_samples_flagged_on_the_ground_never_enter_the_pool() -> None:
    # GIVEN the nominal MPC stepping a sinking vehicle 1 m up; the caller flags ticks 3 and 4
    pmpc = ParallelMPC(PMPCConfig(mpc=FAST_MPC), nominal_model("attitude"), None, Hover())
    for k in range(8):
        pmpc.step(_sinking(k), 0.02 * k, ground_contact=k in (3, 4))
    # THEN the transitions 2->3, 3->4 and 4->5 are refused and counted, the others stored
    assert len(pmpc.pool) == 7 - 3
    assert pmpc.counters()["pool_rejected_ground_contact"] == 3


def test_states_below_the_guard_height_never_enter_the_pool_unless_the_guard_is_off() -> None:
    # GIVEN a vehicle sinking from 0.1035 m to 0.0965 m above the origin (guard height 0.1 m)
    def fly(cfg: PMPCConfig) -> ParallelMPC:
        pmpc = ParallelMPC(cfg, nominal_model("attitude"), None, Hover())
        for k in range(8):
            pmpc.step(_sinking(k, z0=-0.1035), 0.02 * k)
        return pmpc

    guarded = fly(PMPCConfig(mpc=FAST_MPC))
    # THEN the transitions into tick 4 and later (0.1005 m is above, 0.0995 m below) are refused
    assert len(guarded.pool) == 3
    assert guarded.counters()["pool_rejected_ground_contact"] == 4
    # AND without the guard (the paper's Alg. 3) every transition is stored
    paper = fly(PMPCConfig(mpc=FAST_MPC, pool_ground_guard=False))
    assert len(paper.pool) == 7 and paper.counters()["pool_rejected_ground_contact"] == 0
    # AND a caller's flag does nothing without the guard either
    off = ParallelMPC(PMPCConfig(mpc=FAST_MPC, pool_ground_guard=False),
                      nominal_model("attitude"), None, Hover())
    for k in range(4):
        off.step(_sinking(k), 0.02 * k, ground_contact=True)
    assert len(off.pool) == 3


def test_a_delayed_transition_is_refused_when_any_of_its_three_samples_touched() -> None:
    # GIVEN inputs acting 10 ms after each sample: each transition spans three samples
    pmpc = ParallelMPC(PMPCConfig(mpc=FAST_MPC), nominal_model("attitude"), None, Hover())
    for k in range(8):
        pmpc.step(_sinking(k), 0.02 * k, input_delay_s=0.01, ground_contact=k == 4)
    # THEN the transitions ending at samples 4, 5 and 6 (their spans contain sample 4) are
    # refused; the first stored one ends at sample 2 (the first delayed transition needs 3)
    assert pmpc.counters()["pool_rejected_ground_contact"] == 3
    assert len(pmpc.pool) == 6 - 3


@pytest.mark.parametrize(("kw", "match"), [
    ({"pool_ground_guard": 1}, "pool_ground_guard"),
    ({"pool_ground_height_m": -0.1}, "pool_ground_height_m"),
    ({"pool_ground_height_m": math.nan}, "pool_ground_height_m"),
    ({"supervisor": "on"}, "supervisor"),
])
def test_guard_config_is_validated(kw: dict, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        PMPCConfig(**kw)


# -- the closed-loop supervisor, alone --------------------------------------------------------

def _feed(sup: ModelSupervisor, t0: float, t1: float, learned: bool, err: float) -> list[float]:
    """Observe a constant error from t0 to t1 (20 ms ticks); return the revocation times."""
    out = []
    for k in range(round((t1 - t0) / 0.02)):
        t = t0 + 0.02 * k
        if sup.observe(t, learned and sup.allows_learned(t), err):
            out.append(t)
    return out


def test_a_learned_model_tracking_worse_than_the_nominal_is_revoked_after_its_trial() -> None:
    sup = ModelSupervisor(SupervisorConfig(window_s=0.5, trial_s=1.0, tolerance=0.25,
                                           abs_tolerance_m=0.02, hold_off_s=2.0))
    assert _feed(sup, 0.0, 3.0, learned=False, err=0.10) == []
    # WHEN the learned model flies with a 0.2 m error (limit 1.25 x 0.10 + 0.02 = 0.145 m)
    revoked = _feed(sup, 3.0, 5.0, learned=True, err=0.20)
    # THEN it is judged only after its 1 s trial, revoked once, and held off for 2 s
    assert len(revoked) == 1 and 4.0 <= revoked[0] < 4.1
    assert not sup.allows_learned(revoked[0] + 1.9) and sup.allows_learned(revoked[0] + 2.0)
    assert sup.revocations == 1 and sup.last_revocation is not None


def test_repeated_revocations_double_the_hold_off_up_to_its_limit() -> None:
    sup = ModelSupervisor(SupervisorConfig(trial_s=0.2, hold_off_s=1.0, max_hold_off_s=4.0))
    spans = []
    t = 0.0
    for _ in range(5):
        _feed(sup, t, t + 2.0, learned=False, err=0.05)
        t += 2.0
        (at,) = _feed(sup, t, t + 1.0, learned=True, err=0.5)
        end = at
        while not sup.allows_learned(end):
            end += 0.02
        spans.append(round(end - at, 1))
        t = end
    assert spans == [1.0, 2.0, 4.0, 4.0, 4.0]


def test_a_learned_model_tracking_as_well_or_better_keeps_flying() -> None:
    sup = ModelSupervisor()
    _feed(sup, 0.0, 3.0, learned=False, err=0.06)
    # within the tolerance (0.06 x 1.1 + 0.02 = 0.086 m), and better
    assert _feed(sup, 3.0, 8.0, learned=True, err=0.085) == []
    assert _feed(sup, 8.0, 20.0, learned=True, err=0.02) == []
    assert sup.revocations == 0 and sup.allows_learned(20.0)


def test_the_dwell_keeps_the_nominal_model_after_a_trust_region_exit() -> None:
    sup = ModelSupervisor(SupervisorConfig(domain_dwell_s=0.5))
    sup.dwell(1.0)
    assert not sup.allows_learned(1.49) and sup.allows_learned(1.5)
    assert sup.revocations == 0  # a dwell is not a revocation: it does not escalate
    off = ModelSupervisor(SupervisorConfig(enabled=False))
    off.dwell(1.0)
    off.hold(1.0, "test")
    assert off.allows_learned(1.0) and not off.observe(1.0, True, 10.0)


@pytest.mark.parametrize(("kw", "match"), [
    ({"window_s": 0.0}, "window_s"),
    ({"tolerance": -0.1}, "tolerance"),
    ({"hold_off_s": math.inf}, "hold_off_s"),
    ({"hold_off_s": 4.0, "max_hold_off_s": 2.0}, "max_hold_off_s"),
    ({"enabled": "yes"}, "enabled"),
])
def test_supervisor_config_is_validated(kw: dict, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        SupervisorConfig(**kw)


# -- the supervisor inside ParallelMPC --------------------------------------------------------

class WeakInputModel:
    """The true one-step model, but whose input Jacobian is ``factor`` x the true one.

    Its predictions are exact (the one-step gate and watchdog cannot fault it); only the
    gradients the MPC plans with are wrong: "locally accurate but wrong for planning".
    """

    def __init__(self, inner, factor: float) -> None:
        self._inner = inner
        self.interface = inner.interface
        self.dt_s = inner.dt_s
        self.factor = factor

    def predict(self, x, u):
        return self._inner.predict(x, u)

    def linearize(self, x, u):
        f, a, b = self._inner.linearize(x, u)
        return f, a, np.asarray(b) * self.factor

    def trim_input(self, x):
        return self._inner.trim_input(x)


OPEN_GAIN_TEST = GateConfig(input_gain_bounds=((0.0, math.inf),) * 4, passes_to_fly=1)
#: the prior band off: the layers below are tested on their own
NO_BAND = PriorBandConfig(enabled=False)


def _fly_helix(
    supervisor: SupervisorConfig, gate: GateConfig = OPEN_GAIN_TEST, factor: float = 0.3,
    steps: int = 400, band: PriorBandConfig = NO_BAND,
) -> tuple[ParallelMPC, list[float]]:
    truth = QuadrotorParams()
    plant = nominal_model("attitude", dataclasses.replace(truth, mass_kg=truth.mass_kg * 1.3))
    ref = Helix(center_ned_m=(0.0, 0.0, -1.0))
    cfg = PMPCConfig(mpc=FAST_MPC, pool_capacity=200, train_every_ticks=10,
                     min_train_samples=40, supervisor=supervisor, gate=gate, prior_band=band)
    pmpc = ParallelMPC(cfg, nominal_model("attitude"),
                       OracleLearner(WeakInputModel(plant, factor)), ref)
    x = np.zeros(NX)
    x[:3] = ref.target_states(np.array([0.0]))[0, :3]
    err = []
    for k in range(steps):
        t = 0.02 * k
        err.append(float(np.linalg.norm(x[:3] - ref.target_states(np.array([t]))[0, :3])))
        st = pmpc.step(x, t)
        x = plant.predict(x[None], st.u[None])[0]
    return pmpc, err


def test_the_supervisor_hands_back_a_model_that_predicts_well_but_tracks_worse() -> None:
    # GIVEN a learned model exact one step ahead but with 0.3 x the true input gains, on a
    # vehicle 30 % heavier than the nominal model, on the helix; the gate's gain test opened,
    # so that only the supervisor can catch it
    on, err_on = _fly_helix(SupervisorConfig(trial_s=0.4))
    off, err_off = _fly_helix(SupervisorConfig(enabled=False))
    # THEN without the supervisor it flies on and the tracking degrades (measured: 0.29 m in
    # the last second against 0.05 m); the supervisor revokes it and the error comes back down
    assert off.counters()["supervisor_revocations"] == 0
    assert on.counters()["supervisor_revocations"] >= 1
    assert on.counters()["supervisor_held_ticks"] > 0
    late_on, late_off = float(np.mean(err_on[-50:])), float(np.mean(err_off[-50:]))
    assert late_off > 0.2
    assert late_on < 0.5 * late_off


@pytest.mark.parametrize(("factor", "flies"), [(0.3, False), (0.6, False), (0.9, True)])
def test_the_gate_refuses_a_model_whose_input_gains_left_the_physics_prior(factor, flies):
    # GIVEN the same exact-but-weak learned model, gated with the default gain bounds
    # (attitude set-points 0.75-1.5, thrust 0.5-2; the heavier plant's true thrust gain is
    # 1/1.3 of the nominal's and the weak model scales it by the factor too)
    pmpc, _ = _fly_helix(SupervisorConfig(enabled=False), GateConfig(), factor, steps=120)
    report = pmpc.last_gate
    assert report is not None
    # THEN its one-step error passes, its gains are measured as what they are, and it flies
    # only when every gain lies within the bounds
    assert report.learned_error < 0.9 * report.nominal_error
    assert report.input_gains[1] == pytest.approx(factor, abs=0.02)
    assert report.use_learned is flies


def test_input_gain_ratios_of_the_nominal_model_are_one() -> None:
    model = nominal_model("attitude")
    s = np.zeros((3, NX))
    s[:, 2] = -1.0
    u = np.tile(model.trim_input(s[0]), (3, 1))
    np.testing.assert_allclose(input_gain_ratios(model, model, s, u), 1.0)
    bounds = default_input_gain_bounds(Interface.ATTITUDE)
    assert bounds[0] == (0.5, 2.0) and bounds[1] == (0.75, 1.5)
    assert default_input_gain_bounds(Interface.TORQUE) == ((0.5, 2.0),) * 4
    with pytest.raises(ConfigError, match="input_gain_bounds"):
        GateConfig(input_gain_bounds=((1.0, 0.5),) * 4)
    with pytest.raises(ConfigError, match="input_gain_bounds"):
        GateConfig(input_gain_bounds=((0.5, 2.0),) * 3)


class AlternatingLearner(OracleLearner):
    """Every other fit 'learns' the plant exactly, the others a model twice as heavy."""

    def __init__(self, good, bad) -> None:
        super().__init__(good)
        self._bad = bad

    def model(self):
        from tests.algorithm.test_parallel_mpc import VersionedModel

        return VersionedModel(self._learned if self.version % 2 else self._bad, self.version)


@pytest.mark.parametrize(("passes", "flies"), [(1, True), (2, False), (3, False)])
def test_the_gate_hands_over_only_after_consecutive_passing_fits(passes, flies) -> None:
    # GIVEN fits that pass and fail the gate alternately
    truth = QuadrotorParams()
    plant = nominal_model("attitude", dataclasses.replace(truth, mass_kg=truth.mass_kg * 1.3))
    bad = nominal_model("attitude", dataclasses.replace(truth, mass_kg=truth.mass_kg * 2.0))
    cfg = PMPCConfig(mpc=FAST_MPC, pool_capacity=200, train_every_ticks=10,
                     min_train_samples=40, gate=GateConfig(passes_to_fly=passes))
    pmpc = ParallelMPC(cfg, nominal_model("attitude"), AlternatingLearner(plant, bad),
                       Hover(pos_ned_m=(0.0, 0.0, -1.0)))
    x = np.zeros(NX)
    x[2] = -1.0
    used = False
    for k in range(160):
        st = pmpc.step(x, 0.02 * k)
        used = used or st.model_source is ModelSource.LEARNED
        x = plant.predict(x[None], st.u[None])[0]
    # THEN with a hysteresis of two or more the alternating learner never flies
    assert used is flies
    assert pmpc.last_gate is not None and pmpc.last_gate.consecutive_passes <= 1


# -- the prior band ---------------------------------------------------------------------------

def _band(**kw) -> PriorBand:
    return PriorBand(PriorBandConfig(**kw), (0.0, -1.0, -1.0, -1.0), (1.0, 1.0, 1.0, 1.0),
                     (0.5, 1.0, 1.0, 1.0))


def test_the_band_clips_each_input_to_its_half_width_about_the_nominal_input() -> None:
    # GIVEN a band of 10 % of each input's range (thrust 0..1: 0.1; the others -1..1: 0.2)
    band = _band(window_ticks=4)
    np.testing.assert_allclose(band.half_width, [0.1, 0.2, 0.2, 0.2])
    nominal = np.array([0.5, 0.0, 0.1, 0.0])
    # WHEN the learned input lies within the band THEN it is sent unchanged
    u, clipped = band.apply(np.array([0.58, -0.15, 0.25, 0.0]), nominal)
    np.testing.assert_allclose(u, [0.58, -0.15, 0.25, 0.0])
    assert not clipped
    # WHEN it lies beyond THEN only the inputs beyond are clipped, and within eq. 23's bounds
    u, clipped = band.apply(np.array([0.05, 0.9, 0.1, -0.5]), nominal)
    np.testing.assert_allclose(u, [0.4, 0.2, 0.1, -0.2])
    assert clipped and band.clipped_ticks == 1
    u, _ = band.apply(np.array([1.0, 0.0, 0.0, 0.0]), np.array([0.95, 0.0, 0.0, 0.0]))
    assert u[0] == 1.0


def test_a_model_clipped_on_most_ticks_of_a_full_window_is_revoked_once() -> None:
    band = _band(window_ticks=4, revoke_fraction=0.5)
    nominal = np.zeros(4)
    far, near = np.array([0.9, 0, 0, 0]), np.array([0.05, 0, 0, 0])
    band.apply(far, nominal)
    band.apply(far, nominal)
    band.apply(far, nominal)
    assert not band.should_revoke()  # the window is not full yet
    band.apply(near, nominal)
    assert band.should_revoke() and band.revocations == 1
    assert not band.should_revoke()  # the window restarted
    for u in (far, near, far, near):  # half the ticks: not more than half
        band.apply(u, nominal)
    assert not band.should_revoke()


@pytest.mark.parametrize(("kw", "match"), [
    ({"fraction": (0.1, 0.1, 0.1)}, "fraction"),
    ({"fraction": (0.0, 0.1, 0.1, 0.1)}, "fraction"),
    ({"window_ticks": 0}, "window_ticks"),
    ({"revoke_fraction": 1.5}, "revoke_fraction"),
    ({"enabled": 1}, "enabled"),
])
def test_band_config_is_validated(kw: dict, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        PriorBandConfig(**kw)


def test_the_band_keeps_a_model_wrong_for_planning_from_flying_worse_than_the_prior() -> None:
    # GIVEN the exact-but-weak learned model (0.3 x the input gains) on the heavier vehicle,
    # with the gate's gain test open and the supervisor off: only the band can catch it
    off, err_off = _fly_helix(SupervisorConfig(enabled=False))
    on, err_on = _fly_helix(SupervisorConfig(enabled=False), band=PriorBandConfig())
    # THEN without the band its plans' inputs fly and the tracking degrades; with the band
    # they are clipped about the nominal MPC's, the model is handed back for it, and the
    # tracking stays at the nominal MPC's level
    assert off.counters()["band_clipped_ticks"] == 0
    assert on.counters()["band_clipped_ticks"] > 0
    assert on.counters()["band_revocations"] >= 1
    late_on, late_off = float(np.mean(err_on[-50:])), float(np.mean(err_off[-50:]))
    assert late_off > 0.2
    assert late_on < 0.5 * late_off
