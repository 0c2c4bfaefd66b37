"""Canned in-process fault runs: the cases of ``tools/soak.py`` and the tests, and flying one."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from pmpc_offboard.algorithm.parallel_mpc import ParallelMPC
from pmpc_offboard.errors import ConfigError
from pmpc_offboard.reliability.faults.clock import FaultClock, FaultWindow
from pmpc_offboard.reliability.faults.harness import FaultInjectingController, FaultLog
from pmpc_offboard.reliability.faults.models import FaultyLearner, FaultyModel, ModelFault
from pmpc_offboard.reliability.faults.outcome import FaultOutcome, fault_outcome
from pmpc_offboard.reliability.faults.qp import FaultyQPBackend, QPFault, faulty_backend
from pmpc_offboard.reliability.faults.state import StateFault, StatePoison


@dataclass(frozen=True)
class InProcessCase:
    """One in-process faulted flight: the helix of eq. (27) from a hover 1 m up.

    ``target`` picks what is faulted: 'qp' (:class:`QPFault` ``kind``), 'model' (the nominal
    model, :class:`ModelFault`), 'learner' (a diverging / NaN network, :class:`ModelFault`),
    'state' (:class:`StateFault`), or 'none' (the clean reference run).
    """

    name: str
    target: str = "none"
    kind: str = ""
    #: fault windows [s] in experiment time
    windows: tuple[FaultWindow, ...] = ()
    duration_s: float = 3.0
    #: learner on (Alg. 3 with the gate) or the nominal MPC only
    learning: bool = False
    #: MPC solver wall-time budget [s] (Clarabel ``time_limit``; None: none)
    solver_time_limit_s: float | None = None
    #: for QPFault.SLOW: [s] extra solve time
    delay_s: float = 0.0
    trajectory: str = "helix"
    #: true mass / nominal mass from t = 0 (a payload the nominal model does not know; > 1 makes
    #: the learned model clearly better, so the gate hands over to it)
    mass_factor: float = 1.0
    #: the gate's margin (GateConfig.margin; > 1 is permissive: a learned model about as good as
    #: the nominal one is used, so a fault can hit a learned model in use)
    gate_margin: float = 0.9
    seed: int = 0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.mass_factor) and 0.5 <= self.mass_factor <= 2.0):
            raise ConfigError(f"mass_factor must be in [0.5, 2], got {self.mass_factor!r}")
        if self.target not in ("none", "qp", "model", "learner", "state"):
            raise ConfigError(f"target must be none|qp|model|learner|state, got {self.target!r}")
        if self.target != "none" and not self.windows:
            raise ConfigError(f"case {self.name!r}: a fault needs windows")
        if not (math.isfinite(self.duration_s) and self.duration_s > 0):
            raise ConfigError(f"duration_s must be > 0, got {self.duration_s!r}")


@dataclass(frozen=True)
class InProcessResult:
    """A case's outcome plus the raw material for further assertions."""

    outcome: FaultOutcome
    record: Any
    log: FaultLog
    controller: FaultInjectingController
    #: the experience pool's rejection counts at the end (eq. 7 pool)
    pool_rejected: dict[str, int]
    #: transitions accepted into the pool
    pool_accepted: int


def run_inprocess_case(case: InProcessCase, clean_rmse_m: float = math.nan) -> InProcessResult:
    """Fly ``case`` in process (``experiment.closed_loop``) and return its figures.

    The models are the default nominal ones (paper Sec. 4 parameters, attitude interface, 50 Hz);
    learning cases use the default ``ArtificialSystem`` with a shortened warm-up (first fit after
    1 s, every 0.2 s) so a learned model can be in use within a short CI run.
    """
    from pmpc_offboard.algorithm.artificial_system import ArtificialSystem
    from pmpc_offboard.algorithm.gate import GateConfig
    from pmpc_offboard.algorithm.layout import Interface
    from pmpc_offboard.algorithm.mpc_config import MPCConfig
    from pmpc_offboard.algorithm.pmpc_config import ModelSelection, PMPCConfig
    from pmpc_offboard.algorithm.quadrotor import QuadrotorParams, nominal_model
    from pmpc_offboard.algorithm.references import reference_from_name
    from pmpc_offboard.experiment.closed_loop import run_closed_loop, start_in_offboard
    from sim_bridge.core.scenario import Scenario
    from sim_bridge.core.scenario_events import MassChange
    from sim_bridge.core.simulation import Simulation

    iface = Interface.ATTITUDE
    center = (0.0, 0.0, -1.0)
    ref = (reference_from_name("hover", pos_ned_m=center) if case.trajectory == "hover"
           else reference_from_name(case.trajectory, center_ned_m=center))
    clock = FaultClock()
    # the paper's setting (Sec. 4): the nominal model's parameters 5 % off, seeded
    params = QuadrotorParams().perturbed(np.random.default_rng(case.seed), 0.05)
    nominal: Any = nominal_model(iface, params)
    if case.target == "model":
        nominal = FaultyModel(nominal, clock, case.windows, case.kind)
    learner: Any = None
    if case.learning or case.target == "learner":
        learner = ArtificialSystem(interface=iface, dt_s=nominal.dt_s,
                                   nominal=nominal_model(iface, params))
        if case.target == "learner":
            learner = FaultyLearner(learner, clock, case.windows, case.kind)
    gate_extra: dict[str, Any] = {}
    if case.gate_margin > 1.0:  # permissive gate: the error test only, from the first fit
        gate_extra.update(max_input_gain_deviation=1e9, passes_to_fly=1,
                          input_gain_bounds=((0.0, math.inf),) * 4)
    cfg = PMPCConfig(
        mpc=MPCConfig(interface=iface, solver_time_limit_s=case.solver_time_limit_s),
        train_every_ticks=10 if learner is not None else 0,
        min_train_samples=50,
        pool_capacity=500,
        gate=GateConfig(min_holdout=10, margin=case.gate_margin, **gate_extra),
        model_selection=ModelSelection.GATE if learner is not None else ModelSelection.NOMINAL,
    )
    fq: FaultyQPBackend | None = None
    if case.target == "qp":
        fq = faulty_backend(cfg.mpc, clock, case.windows, case.kind, delay_s=case.delay_s)
    pm = ParallelMPC(cfg, nominal, learner, ref, qp_backend=fq)
    injected: Callable[[], int]
    poison: StatePoison | None = None
    if case.target == "qp":
        injected = lambda: fq.faults_injected if fq is not None else 0  # noqa: E731
    elif case.target == "state":
        poison = StatePoison(clock, case.windows, case.kind, seed=case.seed)
        injected = lambda: poison.faults_injected if poison is not None else 0  # noqa: E731
    elif case.target in ("model", "learner"):
        injected = lambda: int(nominal.faults_injected if case.target == "model"  # noqa: E731
                               else learner.faults_injected)
    else:
        injected = lambda: 0  # noqa: E731
    ctl = FaultInjectingController(case.name, pm, clock, poison=poison, windows=case.windows)
    scenario = (Scenario("payload_at_0", events=(MassChange(0.0, case.mass_factor),))
                if case.mass_factor != 1.0 else None)
    sim = Simulation(scenario=scenario, seed=case.seed)
    p0 = ref.sample(0.0).pos_ned_m
    start_in_offboard(sim, (float(p0[0]), float(p0[1]), float(p0[2])))
    try:
        rec = run_closed_loop(sim, ctl, ref, iface, case.duration_s)
    finally:
        pm.close()
    windows = case.windows or (FaultWindow(0.0, case.duration_s),)
    out = fault_outcome(case.name, rec, ctl.log, windows, injected(), clean_rmse_m)
    return InProcessResult(out, rec, ctl.log, ctl, dict(pm.pool.rejected), pm.pool.accepted)


#: [s] solver budget of the 'slow solve' cases: above a real solve on a loaded 2-core machine
#: (p99 ~ 75 ms measured in a daemon flight), so only the injected delay exceeds it
SLOW_BUDGET_S = 0.1
#: [s] injected extra solve time of the 'slow solve' cases
SLOW_DELAY_S = 0.15


def standard_cases(duration_s: float = 4.0) -> list[InProcessCase]:
    """Return the in-process fault suite of tools/soak.py: solver, model, learner, state.

    Solver and model faults on the nominal MPC (fault on [1.0, 1.2) s or [1.0, 1.6) s); learner
    and sensor faults with learning on (30 % payload unknown to the nominal model, permissive
    gate so a learned model flies before the fault on [2.0, 2.6) s). The first two cases are
    the clean references of the two groups.
    """
    short, long_ = (FaultWindow(1.0, 1.2),), (FaultWindow(1.0, 1.6),)
    late = (FaultWindow(2.0, 2.6),)
    learn: dict[str, Any] = dict(learning=True, mass_factor=1.3, gate_margin=3.0)
    cases = [InProcessCase("clean_nominal", duration_s=duration_s),
             InProcessCase("clean_learning", duration_s=duration_s, **learn)]
    for qkind in QPFault:
        if qkind is QPFault.SLOW:
            cases.append(InProcessCase("qp_slow_over_budget", "qp", qkind, short,
                                       duration_s=duration_s, solver_time_limit_s=SLOW_BUDGET_S,
                                       delay_s=SLOW_DELAY_S))
            continue
        cases.append(InProcessCase(f"qp_{qkind.value}_0.2s", "qp", qkind, short,
                                   duration_s=duration_s))
    cases.append(InProcessCase("qp_infeasible_0.6s", "qp", QPFault.INFEASIBLE, long_,
                               duration_s=duration_s))
    cases.append(InProcessCase("qp_time_limit_1us", solver_time_limit_s=1e-6,
                               duration_s=min(duration_s, 1.0)))
    for kind in (ModelFault.NAN, ModelFault.INF, ModelFault.RAISE):
        cases.append(InProcessCase(f"model_{kind.value}", "model", kind, short,
                                   duration_s=duration_s))
    for kind in (ModelFault.DIVERGE, ModelFault.NAN):
        cases.append(InProcessCase(f"learner_{kind.value}", "learner", kind, late,
                                   duration_s=duration_s, **learn))
    for sk in StateFault:
        cases.append(InProcessCase(f"state_{sk.value}", "state", sk, late,
                                   duration_s=duration_s, **learn))
    return cases
