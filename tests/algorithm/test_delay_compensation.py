"""Input delay (``ParallelMPC.step(input_delay_s=...)``): what the pool stores, how the MPC plans.

In real time a setpoint acts some ms after the telemetry sample it answers. The pool must then
hold the transitions between the states at the instants the inputs took effect, or the learner
fits biased input gains (measured below: it lost the helix after a hover).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from pmpc_offboard.algorithm.gate import GateConfig
from pmpc_offboard.algorithm.layout import NX, Interface
from pmpc_offboard.algorithm.model_supervisor import SupervisorConfig
from pmpc_offboard.algorithm.mpc_config import MPCConfig
from pmpc_offboard.algorithm.parallel_mpc import ParallelMPC
from pmpc_offboard.algorithm.pmpc_config import PMPCConfig
from pmpc_offboard.algorithm.prior_band import PriorBandConfig
from pmpc_offboard.algorithm.quadrotor import nominal_model
from pmpc_offboard.algorithm.references import Hover
from pmpc_offboard.errors import InputError

DT = 0.02


def _pmpc(**cfg) -> ParallelMPC:
    config = PMPCConfig(mpc=MPCConfig(horizon=8), train_every_ticks=0, **cfg)
    return ParallelMPC(config, nominal_model("attitude"), None, Hover((0.0, 0.0, -1.0)))


def _states(n: int) -> list[np.ndarray]:
    rng = np.random.default_rng(3)
    out = []
    for k in range(n):
        x = np.zeros(NX)
        x[:3] = [0.01 * k, -0.02 * k, -1.0 + 0.005 * k]
        x[3:6] = rng.normal(0.0, 0.1, 3)
        x[8] = math.pi - 0.01 + 0.004 * k  # yaw crosses ±π
        x[8] = (x[8] + math.pi) % (2 * math.pi) - math.pi
        out.append(x)
    return out


def _lerp(a: np.ndarray, b: np.ndarray, alpha: float) -> np.ndarray:
    d = b - a
    d[6:9] = (d[6:9] + math.pi) % (2 * math.pi) - math.pi
    out = a + alpha * d
    out[6:9] = (out[6:9] + math.pi) % (2 * math.pi) - math.pi
    return out


def test_without_delay_the_pool_stores_the_sampled_transitions():
    pm = _pmpc()
    xs = _states(4)
    us = []
    for k, x in enumerate(xs):
        us.append(pm.step(x, k * DT).u)
    snap = pm.pool.snapshot()
    assert len(snap) == 3
    np.testing.assert_array_equal(snap.s[0], xs[0])
    np.testing.assert_array_equal(snap.u[0], us[0])
    np.testing.assert_array_equal(snap.s_next[0], xs[1])


def test_with_delay_the_pool_stores_transitions_between_the_instants_inputs_took_effect():
    # GIVEN each input acting alpha_k of a period after its sample (applied delays told later)
    pm = _pmpc()
    xs = _states(5)
    delays = [0.004, 0.010, 0.016, 0.008, 0.012]
    sent = []
    for k, x in enumerate(xs):
        applied = None if k == 0 else sent[-1]
        st = pm.step(x, k * DT, applied, input_delay_s=0.009,
                     applied_delay_s=None if k == 0 else delays[k - 1])
        sent.append(st.u + 0.01)  # what was "flown" differs from what was returned
    # THEN the pool holds (S(t_k + d_k), U_k, S(t_k+1 + d_k+1)), states interpolated, one tick late
    snap = pm.pool.snapshot()
    assert len(snap) == 3
    for i in range(3):
        a = _lerp(xs[i], xs[i + 1], delays[i] / DT)
        b = _lerp(xs[i + 1], xs[i + 2], delays[i + 1] / DT)
        np.testing.assert_allclose(snap.s[i], a, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(snap.u[i], sent[i])
        np.testing.assert_allclose(snap.s_next[i], b, rtol=0, atol=1e-12)
    # AND the interpolated yaw stays wrapped (the short arc across ±π)
    assert np.all(np.abs(snap.s[:, 8]) <= math.pi) and np.all(np.abs(snap.s_next[:, 8]) <= math.pi)


def test_a_gap_breaks_the_delayed_chain_too():
    pm = _pmpc()
    xs = _states(6)
    for k, x in enumerate(xs):
        t = k * DT + (0.1 if k >= 3 else 0.0)  # a 100 ms gap before tick 3
        pm.step(x, t, input_delay_s=0.01, applied_delay_s=0.01)
    # transitions only inside the regular runs: ticks 0-2 give one, ticks 3-5 give one
    assert len(pm.pool) == 2
    assert pm.counters()["skipped_transitions"] == 1


def test_delay_compensation_plans_from_the_state_the_input_will_act_on():
    # GIVEN a vehicle climbing at 1 m/s and a 10 ms delay
    x = np.zeros(NX)
    x[2], x[5] = -1.0, -1.0
    pm_now, pm_late = _pmpc(), _pmpc()
    for pm, d in ((pm_now, 0.0), (pm_late, 0.010)):
        pm.step(x, 0.0, input_delay_s=d)
    u_prev = pm_now.step(x, DT).u
    late = pm_late.step(x, DT, u_prev, input_delay_s=0.010, applied_delay_s=0.010)
    # THEN the delayed plan starts half a period later along the motion (about 1 cm higher)
    x0 = late.mpc.x_plan[0]
    assert x0[2] == pytest.approx(-1.0 - 0.010, abs=3e-3)
    assert pm_now.step(x, 2 * DT).mpc.x_plan[0][2] == -1.0


@pytest.mark.parametrize("bad", [-0.001, math.nan, math.inf])
def test_bad_delays_are_rejected_naming_the_argument(bad):
    with pytest.raises(InputError, match="input_delay_s"):
        _pmpc().step(np.zeros(NX), 0.0, input_delay_s=bad)


def test_delays_beyond_the_period_are_clipped():
    pm = _pmpc()
    pm.step(np.zeros(NX), 0.0, input_delay_s=0.5)
    assert pm.chain.alpha == pytest.approx(0.95)


def _fly_hold_then_helix(compensate: bool, seed: int = 3, mpc: dict | None = None,
                         **pmpc: object) -> float:
    """Hover 4 s, then the helix, vehicle 30 % heavier with a weak rotor from t = 0, setpoints
    acting 5-12 ms after their samples; return the worst position error over the last 2 s [m].

    ``mpc``, ``pmpc``: ``MPCConfig`` and ``PMPCConfig`` fields replacing the defaults."""
    from pmpc_offboard.experiment import reproduce as R
    from pmpc_offboard.experiment.closed_loop import Command, apply_command
    from sim_bridge.core.airframe import Airframe, TrueParams
    from sim_bridge.core.scenario import Scenario
    from sim_bridge.core.scenario_events import MassChange, RotorEfficiencyChange

    def scenario() -> Scenario:
        return Scenario("early", [MassChange(t_s=0.0, factor=1.3),
                                  RotorEfficiencyChange(t_s=0.0, rotor=1, efficiency=0.85)],
                        seed=0, nominal=TrueParams.nominal(Airframe()))

    cfg = R.ExperimentConfig(duration_s=10.0, controllers=("pmpc",), model_error_fraction=0.0,
                             pmpc_overrides=pmpc, mpc_overrides=mpc or {})
    helix = R._reference(cfg)
    hold_s = 4.0

    class HoldThenHelix:
        def target_states(self, t):
            t = np.atleast_1d(np.asarray(t, float))
            out = np.asarray(helix.target_states(np.maximum(t - hold_s, 0.0)), float).copy()
            out[t < hold_s] = 0.0
            out[t < hold_s, 2] = -1.0
            return out

    ref = HoldThenHelix()
    pm = R.build_controllers(cfg, ref, R._new_sim(cfg, scenario()))[0].pmpc  # type: ignore[attr-defined]
    sim = R._new_sim(cfg, scenario())
    rng = np.random.default_rng(seed)
    t0 = sim.t_s
    last_u, last_d, errs = None, None, []
    n = round(cfg.duration_s / DT)
    for k in range(n):
        t = k * DT
        x = sim.state[:NX].copy()
        d = float(rng.uniform(0.005, 0.012))
        st = pm.step(x, t, last_u, input_delay_s=(last_d or 0.0) if compensate else 0.0,
                     applied_delay_s=last_d if compensate else None)
        sim.advance(d)
        apply_command(sim, sim.t_s, Interface.ATTITUDE,
                      Command(u=st.u, onestep_error_m=0.0, model_version=0, learned=False,
                              fallback=False, mpc_time_s=0.0))
        last_u, last_d = st.u.copy(), d
        sim.advance(t0 + (k + 1) * DT - sim.t_s)
        errs.append(float(np.linalg.norm(x[:3] - ref.target_states(t)[0, :3])))
    pm.close()
    return max(errs[-100:])


@pytest.mark.timeout(120)
def test_the_learner_keeps_the_helix_after_a_hover_only_with_delay_compensation():
    # GIVEN hover-only data with a 30 % mass error, then a 2 m jump onto the helix, 5-12 ms delay
    # THEN with compensation PMPC is on the helix 4-6 s after the jump (measured 0.016-0.057 m
    # over delay seeds 1-8) ...
    assert _fly_hold_then_helix(compensate=True) < 0.2
    # ... and without it the biased learned input gains lose it (measured 0.86-2.4 m with seeds
    # 1 and 3-8; seed 2 happened to track, 0.018 m: the failure depends on the delay sequence;
    # seed 3 is used) when nothing but the one-step gate judges the learned model and the MPC
    # has no altitude floor and no prior band (measured on this code: 1.74 m) ...
    unguarded = {"gate": GateConfig(input_gain_bounds=((0.0, math.inf),) * 4, passes_to_fly=1),
                 "supervisor": SupervisorConfig(enabled=False),
                 "prior_band": PriorBandConfig(enabled=False)}
    assert _fly_hold_then_helix(compensate=False, mpc={"altitude_floor_m": None},
                                **unguarded) > 0.5
    # ... while the product's learner-safety layers keep the biased model from losing it
    # (measured 0.080 m; 0.021 m with the floor alone: the floor's descent margin keeps the
    # biased model from the descents in which it lost the helix)
    assert _fly_hold_then_helix(compensate=False) < 0.2


def test_zero_delay_is_bit_identical_to_no_delay_argument():
    a, b = _pmpc(), _pmpc()
    for k, x in enumerate(_states(5)):
        ua = a.step(x, k * DT).u
        ub = b.step(x, k * DT, input_delay_s=0.0).u
        np.testing.assert_array_equal(ua, ub)
    np.testing.assert_array_equal(a.pool.snapshot().s, b.pool.snapshot().s)


