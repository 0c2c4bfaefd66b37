"""Closed-loop runs in process: a 50 Hz controller on the simulator's 1 kHz plant and autopilot.

The vehicle starts hovering (AUTO.LOITER) at the start position; the harness streams hover
setpoints for ``pre_roll_s`` (PX4 needs > 1 s of stream before OFFBOARD), switches to OFFBOARD at
experiment time t = 0 and then calls the controller every control period with the state
estimate (the true state, the paper's full state feedback, unless the simulation has
``SensorNoise``). Scenario events are in experiment time.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from pmpc_offboard import frames
from pmpc_offboard.algorithm import layout
from pmpc_offboard.algorithm.layout import Interface
from pmpc_offboard.algorithm.quadrotor import QuadrotorParams
from pmpc_offboard.algorithm.references import Reference, ReferenceSample
from pmpc_offboard.errors import InputError, PmpcError
from pmpc_offboard.experiment.report import RunRecord
from sim_bridge.core import airframe, rotor_maps
from sim_bridge.core.autopilot.modes import FlightMode
from sim_bridge.core.simulation import Simulation

FloatArray = NDArray[np.float64]
log = logging.getLogger(__name__)

#: SET_ATTITUDE_TARGET type_mask: ignore the three body rates (attitude + thrust).
_ATTITUDE_MASK = 1 | 2 | 4
#: SET_ATTITUDE_TARGET type_mask: ignore the attitude (body rates + thrust).
_RATES_MASK = 128


@dataclass(frozen=True)
class Command:
    """What a controller asks for in one control period."""

    #: interface input (layout.INPUT_NAMES order), or None when ``position_target`` is used
    u: FloatArray | None = None
    #: a PX4 position/velocity/acceleration target (the ``px4_cascade`` baseline)
    position_target: ReferenceSample | None = None
    #: [m] position error of the model's one-step prediction made one period ago (NaN: none)
    onestep_error_m: float = math.nan
    #: version of the model used (0: nominal / none)
    model_version: int = 0
    #: the learned model was used for this step
    learned: bool = False
    #: the MPC fell back (QP failed or over budget)
    fallback: bool = False
    #: [s] the MPC step alone (linearise + build + solve), NaN for non-MPC controllers
    mpc_time_s: float = math.nan


class Controller(Protocol):
    """An in-process controller: one call per control period."""

    name: str

    def step(self, t_s: float, state: FloatArray, sim: Simulation) -> Command:
        """Return the command for experiment time ``t_s`` given the 12-state ``state``."""
        ...


def oracle_params(sim: Simulation, base: QuadrotorParams | None = None) -> QuadrotorParams:
    """Return the model parameters equal to the plant's true ones now (the oracle MPC's model).

    Mass and inertia are the scenario's; the collective thrust range folds in the battery scale
    and the mean rotor efficiency (a lost rotor's thrust is compensated by the attitude loop, so
    its collective effect is what the translational dynamics sees).
    """
    true = sim.true_params()
    af = sim.airframe
    eff = float(np.mean(true.rotor_efficiency))
    w_max = af.omega_max_rad_s * true.battery_scale
    t_min = 4.0 * af.k_thrust * af.omega_min_rad_s**2 * eff
    t_max = 4.0 * af.k_thrust * w_max**2 * eff
    return dataclasses.replace(
        base or QuadrotorParams(),
        mass_kg=true.mass_kg,
        inertia_kg_m2=true.inertia_kg_m2,
        rotor_inertia_kg_m2=af.rotor_inertia_kg_m2,
        arm_length_m=af.arm_length_m,
        gravity_m_s2=af.gravity_m_s2,
        thrust_min_n=t_min,
        thrust_max_n=t_max,
    )


def apply_command(sim: Simulation, t_sim_s: float, interface: Interface, cmd: Command) -> None:
    """Send a command to the simulated autopilot as the MAVLink front end would."""
    ap = sim.autopilot
    if cmd.position_target is not None:
        p = cmd.position_target
        ap.set_position_target_ned(
            t_sim_s, p.pos_ned_m, p.vel_ned_m_s, p.acc_ned_m_s2, p.yaw_rad, p.yaw_rate_rad_s
        )
        return
    if cmd.u is None:
        raise PmpcError("a command needs an input or a position target")
    u = cmd.u
    if interface is Interface.ATTITUDE:
        q = frames.quat_from_euler(float(u[1]), float(u[2]), float(u[3]))
        ap.set_attitude_target(t_sim_s, q, None, float(u[0]), _ATTITUDE_MASK)
    elif interface is Interface.RATES:
        ap.set_attitude_target(t_sim_s, None, u[1:4], float(u[0]), _RATES_MASK)
    else:
        ap.set_actuator_target(t_sim_s, u)


def start_in_offboard(
    sim: Simulation, start_ned_m: tuple[float, float, float], pre_roll_s: float = 1.5
) -> None:
    """Reset ``sim`` hovering at ``start_ned_m`` and engage OFFBOARD after a pre-roll.

    The pre-roll streams hover attitude setpoints at 50 Hz for ``pre_roll_s`` (PX4 needs > 1 s of
    stream before it accepts OFFBOARD: docs/px4-protocol.md); the scenario's clock starts when
    OFFBOARD engages, which is experiment time t = 0 (``experiment_time_s``).
    """
    x0 = np.zeros(airframe.PLANT_NX)
    x0[layout.POS] = start_ned_m
    x0[12:] = rotor_maps.hover_omega_rad_s(sim.airframe, sim.scenario.params_at(0.0))
    sim.reset(x0, in_air=True, scenario_start_s=pre_roll_s)
    hover = rotor_maps.hover_thrust_norm(sim.airframe, sim.scenario.params_at(0.0))
    q = frames.quat_from_euler(0.0, 0.0, 0.0)
    period = 0.02
    while sim.t_s < pre_roll_s - 1e-9:
        sim.autopilot.set_attitude_target(sim.t_s, q, None, hover, _ATTITUDE_MASK)
        sim.advance(min(period, pre_roll_s - sim.t_s))
    sim.autopilot.set_attitude_target(sim.t_s, q, None, hover, _ATTITUDE_MASK)
    result = sim.autopilot.set_mode(sim.t_s, FlightMode.OFFBOARD)
    if sim.autopilot.mode is not FlightMode.OFFBOARD:
        raise PmpcError(f"the simulated autopilot refused OFFBOARD after the pre-roll: {result!r}")


def run_closed_loop(
    sim: Simulation,
    controller: Controller,
    reference: Reference,
    interface: Interface,
    duration_s: float,
    control_rate_hz: float = 50.0,
    progress: Callable[[float], None] | None = None,
    clock: Callable[[], float] = time.perf_counter,
    input_delay_s: float = 0.0,
) -> RunRecord:
    """Fly ``controller`` for ``duration_s`` from OFFBOARD at t = 0; return the run's record.

    Each period: time the controller's step on the estimated 12-state (``Simulation.estimate``:
    the true state unless the simulation has ``SensorNoise``) with ``clock``, send its command,
    advance the plant one period. The record (true states) is sampled at the control instants.
    ``input_delay_s`` (< one period) makes each command act that long after the state it
    answered, as over a real link (telemetry + compute + setpoint transport). If the plant
    leaves its physical bounds (a diverged flight) the run stops there and the record says why
    (``RunRecord.sim_failure``), its series ending at the last sample.
    """
    if not 0.0 <= input_delay_s < 1.0 / control_rate_hz:
        raise PmpcError(f"input_delay_s must be in [0, one period), got {input_delay_s!r}")
    period = 1.0 / control_rate_hz
    n = round(duration_s * control_rate_hz)
    t_start = sim.t_s
    t_rec = np.empty(n)
    states = np.empty((n, layout.NX))
    u_rec = np.full((n, layout.NU), np.nan)
    step_time = np.empty(n)
    mpc_time = np.full(n, np.nan)
    err = np.full(n, np.nan)
    ver = np.zeros(n, dtype=np.int64)
    learned = np.zeros(n, dtype=bool)
    ground = np.zeros(n, dtype=bool)
    fallbacks = 0
    failure: str | None = None
    for k in range(n):
        t = k * period
        x = sim.state[: layout.NX].copy()
        ground[k] = sim.on_ground
        t0 = clock()
        cmd = controller.step(t, sim.estimate, sim)
        step_time[k] = clock() - t0
        try:
            if input_delay_s > 0.0:
                sim.advance(input_delay_s)
            apply_command(sim, sim.t_s, interface, cmd)
        except InputError as exc:  # the vehicle refused the command: a diverged run
            failure = f"t = {t:.2f} s: {exc}"
        t_rec[k] = t
        states[k] = x
        if cmd.u is not None:
            u_rec[k] = cmd.u
        err[k] = cmd.onestep_error_m
        ver[k] = cmd.model_version
        learned[k] = cmd.learned
        fallbacks += int(cmd.fallback)
        mpc_time[k] = cmd.mpc_time_s
        if failure is None:
            try:
                sim.advance(t_start + (k + 1) * period - sim.t_s)
            except InputError as exc:  # the plant left its physical bounds
                failure = f"t = {t:.2f} s: {exc}"
        if failure is not None:
            log.warning("%s: simulation stopped at %s", controller.name, failure)
            n = k + 1
            break
        if progress is not None and k % 25 == 0:
            progress(t)
    ref = reference.target_states(t_rec[:n])
    return RunRecord(
        controller=controller.name,
        t_s=t_rec[:n],
        state=states[:n],
        reference=ref,
        u=u_rec[:n],
        step_time_s=step_time[:n],
        mpc_time_s=mpc_time[:n],
        onestep_error_m=err[:n],
        model_version=ver[:n],
        learned_in_use=learned[:n],
        fallbacks=fallbacks,
        on_ground=ground[:n],
        sim_failure=failure,
    )


class CascadeController:
    """The ``px4_cascade`` baseline: the reference as PX4 position/velocity/acceleration targets.

    What a PX4 user flies today: SET_POSITION_TARGET_LOCAL_NED with feed-forward, tracked by the
    PX4-like position controller of the simulator.
    """

    name = "px4_cascade"

    def __init__(self, reference: Reference) -> None:
        """Track ``reference``."""
        self._ref = reference

    def step(self, t_s: float, state: FloatArray, sim: Simulation) -> Command:
        """Return the reference sample at ``t_s`` as a position target."""
        return Command(position_target=self._ref.sample(t_s))
