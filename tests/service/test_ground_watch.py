"""The pure parts of the daemon's ground safety: the ground watch and the hover-thrust estimate."""

from __future__ import annotations

import asyncio
import math

import numpy as np
import pytest

from pmpc_offboard.algorithm.layout import Interface
from pmpc_offboard.constants import GRAVITY_M_S2
from pmpc_offboard.errors import ConfigError
from pmpc_offboard.service.control_loop import ControlLoop
from pmpc_offboard.service.ground_watch import GroundEvent, GroundWatch, GroundWatchConfig
from pmpc_offboard.service.hover_thrust import HoverEstimateConfig, HoverThrustEstimator
from pmpc_offboard.service.loop_types import LoopMode
from pmpc_offboard.service.plan import FlightPlan
from pmpc_offboard.service.safety import SafetyLimits
from pmpc_offboard.service.state_assembly import AttitudeSample, PositionSample, StateAssembler
from tests.service.fakes import FakeStep
from tests.service.test_supervisor import LineTrajectory
from tests.virtual_time import virtual_time
from tests.waiting import until


def _at(height_m: float, v_down: float = 0.0) -> np.ndarray:
    x = np.zeros(12)
    x[2], x[5] = -height_m, v_down
    return x


def test_a_dip_within_the_margin_is_counted_but_no_event() -> None:
    watch = GroundWatch(GroundWatchConfig(altitude_floor_m=0.3, breach_margin_m=0.1))
    for k, h in enumerate((1.0, 0.5, 0.29, 0.22, 0.35)):
        obs = watch.observe(0.02 * k, _at(h), landed_state=2)
        assert not obs.contact and obs.event is None
    assert watch.ticks_below_floor == 2 and not watch.tripped
    assert watch.min_height_m == pytest.approx(0.22)


def test_the_first_breach_is_one_event_and_later_ticks_raise_none() -> None:
    watch = GroundWatch()
    assert watch.observe(1.0, _at(0.25), 2).event is None
    first = watch.observe(1.02, _at(0.19, 0.8), 2)
    assert first.event is GroundEvent.FLOOR_BREACH and not first.contact
    assert watch.observe(1.04, _at(0.15), 2).event is None
    assert watch.tripped
    (ev,) = watch.summary()["events"]  # type: ignore[misc]
    assert ev == {"t_s": 1.02, "kind": "altitude_floor_breach", "height_m": 0.19,
                  "vz_down_m_s": 0.8}


@pytest.mark.parametrize(("height", "landed"), [(0.5, 1), (0.05, 2), (0.05, 0)])
def test_ground_contact_from_px4s_land_detector_or_the_height(height, landed) -> None:
    # PX4's MAV_LANDED_STATE_ON_GROUND, or lower than 0.1 m (a link without the landed state)
    obs = GroundWatch().observe(3.0, _at(height), landed)
    assert obs.contact and obs.event is GroundEvent.GROUND_CONTACT


def test_without_a_floor_only_contact_is_watched() -> None:
    watch = GroundWatch(GroundWatchConfig(altitude_floor_m=None))
    assert watch.observe(0.0, _at(0.15), 2).event is None
    assert watch.observe(0.02, _at(0.05), 2).event is GroundEvent.GROUND_CONTACT
    assert watch.summary()["ticks_below_floor"] == 0


def test_a_non_finite_state_is_no_event_but_px4s_contact_counts() -> None:
    obs = GroundWatch().observe(0.0, np.full(12, math.nan), landed_state=1)
    assert obs.contact and obs.event is None


def test_ground_watch_config_is_validated() -> None:
    with pytest.raises(ConfigError, match="breach_margin_m"):
        GroundWatchConfig(breach_margin_m=-1.0)
    with pytest.raises(ConfigError, match="altitude_floor_m"):
        GroundWatchConfig(altitude_floor_m=math.inf)


def _fly_hover(est: HoverThrustEstimator, hover: float, seconds: float, noise_m_s: float,
               seed: int = 0) -> None:
    """Feed ``seconds`` of 50 Hz samples of a vehicle whose hover thrust is ``hover``.

    The thrust flown varies around hover (the controller at work); the vertical acceleration
    follows eq. (1): a_down = g (1 − T cos φ cos θ / hover); velocities carry white noise.
    """
    rng = np.random.default_rng(seed)
    dt = 0.02
    v_true = 0.0
    prev = np.zeros(12)
    prev[6] = 0.1
    for k in range(round(seconds / dt)):
        thrust = hover * (1.0 + 0.2 * math.sin(0.7 * k * dt))
        a_down = GRAVITY_M_S2 * (1.0 - thrust * math.cos(0.1) / hover)
        v_true += a_down * dt
        now = np.zeros(12)
        now[6] = 0.1
        now[5] = v_true + noise_m_s * rng.normal()
        est.update(thrust, prev, now, dt)
        prev = now


@pytest.mark.parametrize("noise_m_s", [0.0, 0.05])
def test_the_hover_estimate_finds_a_payloads_hover_thrust(noise_m_s) -> None:
    # GIVEN a prior of 0.33 and a vehicle 35 % heavier (hover 0.445): the paper's payload
    est = HoverThrustEstimator()
    assert est.hover_thrust(0.33) == 0.33  # nothing flown yet: the prior
    _fly_hover(est, 0.445, 4.0, noise_m_s)
    # THEN within 2 % without noise and 6 % with a PX4 estimator's 5 cm/s velocity noise
    tol = 0.02 if noise_m_s == 0.0 else 0.06
    assert est.hover_thrust(0.33) == pytest.approx(0.445, rel=tol)


def test_the_hover_estimate_is_bounded_and_restarts_after_a_gap() -> None:
    est = HoverThrustEstimator(HoverEstimateConfig(min_factor=0.7, max_factor=2.0))
    _fly_hover(est, 0.9, 3.0, 0.0)
    assert est.hover_thrust(0.3) == pytest.approx(0.6)  # 2 x the prior at most
    est.reset()
    assert est.hover_thrust(0.3) == 0.3
    est.update(math.nan, np.zeros(12), np.zeros(12), 0.02)  # skipped, never raises
    with pytest.raises(ConfigError, match="factors"):
        HoverEstimateConfig(min_factor=1.5)


class _SinkingSim:
    """Lockstep: each setpoint advances 20 ms and the vehicle is 1 cm lower (from 0.5 m)."""

    def __init__(self, assembler) -> None:
        self.a = assembler
        self.k = 0
        self.loop = None
        self.sent: list[np.ndarray] = []

    def publish(self) -> None:
        import time

        rx = time.monotonic()
        pos = np.array([0.0, 0.0, -(0.5 - 0.01 * self.k)])
        self.a.on_position(PositionSample(0.02 * self.k, pos, np.array([0, 0, 0.5]), rx))
        self.a.on_attitude(AttitudeSample(0.02 * self.k, np.zeros(3), np.zeros(3), rx))
        self.loop.notify()

    def send_setpoint(self, u, interface, t_vehicle_s) -> None:
        self.sent.append(np.array(u))
        self.k += 1
        if self.k < 48:
            asyncio.get_running_loop().call_soon(self.publish)


class _RecordingController:
    def __init__(self) -> None:
        self.contact: list[tuple[float, bool]] = []

    def step(self, x, t_s, u_applied=None, ground_contact=False, **_):
        self.contact.append((-float(x[2]), ground_contact))
        return FakeStep(u=np.array([0.2, 0.0, 0.0, 0.0]))


@virtual_time
async def test_the_control_loop_flags_ground_samples_and_raises_the_safety_event() -> None:
    # GIVEN the control loop tracking a vehicle that sinks 1 cm per tick from 0.5 m
    a = StateAssembler()
    sim = _SinkingSim(a)
    ctrl = _RecordingController()
    limits = SafetyLimits(altitude_floor_m=0.3)
    plan = FlightPlan(LineTrajectory(), limits)
    plan.hold([0, 0, -1.0], 0.0)
    loop = ControlLoop(controller=ctrl, assembler=a, plan=plan, sink=sim, limits=limits,
                       interface=Interface.ATTITUDE, period_s=0.02,
                       hover_thrust_fn=lambda x: 0.4, step_in_thread=False, stale_limit_s=5.0,
                       ground_watch=GroundWatch(), landed_state_fn=lambda: 2,
                       hover_estimator=HoverThrustEstimator(),
                       clock=asyncio.get_running_loop().time)
    sim.loop = loop
    loop.set_mode(LoopMode.TRACK)
    task = asyncio.create_task(loop.run())
    sim.publish()
    await until(lambda: len(sim.sent) >= 47, 10.0)
    task.cancel()
    with pytest.raises(asyncio.CancelledError):
        await task
    # THEN the safety event was raised once, at the first tick below 0.2 m
    assert loop.safety_event.is_set()
    assert "altitude_floor_breach" in loop.safety_reason and "0.19 m" in loop.safety_reason
    assert len(loop.ground_watch.events) == 1
    # AND every sample below 0.1 m was passed to the step as ground contact, none above
    for height, contact in ctrl.contact:
        assert contact == (height < 0.1), (height, contact)
    # AND the safety filter turned the 0.2 thrust into a climb near the floor (1.25 x 0.4)
    assert loop.stats.safety_limited.get("ALTITUDE_FLOOR", 0) >= 20
    assert min(u[0] for u in sim.sent[25:]) >= 0.5 - 1e-9
