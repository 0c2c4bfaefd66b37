"""Small fakes for the service tests: a PX4-like vehicle in-process and a controller.

The fake vehicle reads the running loop's clock (``loop.time()``), so the tests run it on a
virtual clock (tests/virtual_time.py) and get the same flight on an idle and on a busy machine.
"""

from __future__ import annotations

import asyncio
import math
import random
from dataclasses import dataclass, field

import numpy as np

from pmpc_offboard.algorithm.layout import Interface
from pmpc_offboard.errors import VehicleError
from pmpc_offboard.mavlink_enums import MavLandedState
from pmpc_offboard.service.state_assembly import AttitudeSample, PositionSample, StateAssembler
from pmpc_offboard.service.vehicle_status import VehicleStatus


@dataclass
class FakeStep:
    u: np.ndarray
    status: str = "solved"
    model_source: str = "nominal"
    model_version: int = 0
    onestep_pred_error_m: float = 0.01
    pool_size: int = 0


class FakeController:
    """ParallelMPC stand-in: hover thrust, a small tilt towards the reference; versions grow."""

    def __init__(self, plan=None, hover: float = 0.4, fail_at: float | None = None) -> None:
        self.plan = plan
        self.hover = hover
        self.calls = 0
        self.fail_at = fail_at

    def step(self, x, t_s, u_applied=None, **_):
        self.calls += 1
        if self.fail_at is not None and t_s >= self.fail_at:
            raise RuntimeError("boom")
        u = np.array([self.hover, 0.0, 0.0, 0.0])
        if self.plan is not None:
            ref = self.plan.ref_position(t_s)
            e = ref - x[0:3]
            u[1] = float(np.clip(0.2 * e[1], -0.3, 0.3))  # east error -> roll right
            u[2] = float(np.clip(-0.2 * e[0], -0.3, 0.3))  # north error -> pitch down
            u[0] = self.hover - 0.05 * e[2]
        return FakeStep(u=u, model_version=self.calls // 25)


@dataclass
class Sent:
    t_vehicle_s: float
    wall_s: float
    mode: str
    u: np.ndarray


@dataclass
class FakeVehicle:
    """A kinematic PX4 stand-in at ``speed`` x real time with PX4's offboard rules.

    It publishes telemetry into the assembler/status every ``dt_s`` of vehicle time, takes
    commands like ``Px4Client`` (raising VehicleError on denial), applies offboard setpoints as a
    point mass and runs the offboard-loss failsafe (COM_OF_LOSS_T) to AUTO_LOITER.

    The link can be impaired both ways: ``link_loss`` drops each telemetry sample and each
    setpoint with that probability (seeded ``rng``), ``link_cut`` (vehicle time) drops all of
    them (heartbeats included); ``telemetry_cut`` drops telemetry only. Dropped setpoints never
    reach the vehicle.
    """

    assembler: StateAssembler
    status: VehicleStatus
    speed: float = 4.0
    dt_s: float = 0.02
    com_of_loss_t_s: float = 1.0
    t_s: float = 0.0
    mode: str = "AUTO_LOITER"
    armed: bool = False
    landed_state: int = MavLandedState.ON_GROUND
    pos: np.ndarray = field(default_factory=lambda: np.zeros(3))
    vel: np.ndarray = field(default_factory=lambda: np.zeros(3))
    yaw: float = 0.0
    sent: list[Sent] = field(default_factory=list)
    commands: list[str] = field(default_factory=list)
    telemetry_cut: tuple[float, float] | None = None
    link_cut: tuple[float, float] | None = None
    link_loss: float = 0.0
    rng: random.Random = field(default_factory=lambda: random.Random(0))
    #: setpoints and telemetry samples the impaired link dropped
    setpoints_lost: int = 0
    telemetry_lost: int = 0
    first_setpoint_t: float | None = None
    last_setpoint_t: float | None = None
    failsafe: str | None = None
    notify: object = None
    takeoff_target_m: float = 1.2
    disarm_after_land_s: float = 0.5
    _landed_t: float | None = None

    def _link_drops(self) -> bool:
        cut = self.link_cut
        if cut is not None and cut[0] <= self.t_s < cut[1]:
            return True
        return self.link_loss > 0.0 and self.rng.random() < self.link_loss

    # -- the SetpointSink ----------------------------------------------------------------
    def send_setpoint(self, u, interface, t_vehicle_s):
        assert interface is Interface.ATTITUDE
        assert np.all(np.isfinite(u))
        if self._link_drops():
            self.setpoints_lost += 1
            return
        now = asyncio.get_running_loop().time()
        self.sent.append(Sent(t_vehicle_s, now, self.mode, np.array(u)))
        if self.first_setpoint_t is None or (
            self.last_setpoint_t is not None and self.t_s - self.last_setpoint_t > 0.5
        ):
            self.first_setpoint_t = self.t_s
        self.last_setpoint_t = self.t_s
        if self.mode == "OFFBOARD":
            self._u = np.array(u)

    # -- commands (Px4Client-like) ---------------------------------------------------------
    async def arm(self):
        self.commands.append("arm")
        self.armed = True
        self._hb()

    async def disarm(self, force=False):
        self.commands.append("disarm")
        if self.landed_state != MavLandedState.ON_GROUND and not force:
            raise VehicleError("disarm denied in air")
        self.armed = False
        self._hb()

    async def takeoff(self, alt_m=math.nan):
        self.commands.append("takeoff")
        if not self.armed:
            raise VehicleError("takeoff denied: disarmed")
        self.mode = "AUTO_TAKEOFF"
        self.landed_state = MavLandedState.TAKEOFF
        self._hb()

    async def set_mode_offboard(self):
        self.commands.append("offboard")
        ok = (
            self.last_setpoint_t is not None
            and self.t_s - self.last_setpoint_t < 0.5
            and self.first_setpoint_t is not None
            and self.t_s - self.first_setpoint_t > 1.0
        )
        if not ok:
            raise VehicleError("offboard denied: no setpoint stream")
        self._u = np.array([0.4, 0.0, 0.0, self.yaw])
        self.mode = "OFFBOARD"
        self._hb()

    async def land(self):
        self.commands.append("land")
        self.mode = "AUTO_LAND"
        self.landed_state = MavLandedState.LANDING
        self._hb()

    def gcs_set_mode(self, mode: str) -> None:
        """A second client (ground station) switches the mode."""
        self.mode = mode
        self._hb()

    # -- simulation ------------------------------------------------------------------------
    def _hb(self):
        """Send a HEARTBEAT over the (possibly impaired) link."""
        if self._link_drops():
            self.telemetry_lost += 1
            return
        self._deliver_hb()

    def _deliver_hb(self):
        self.status.on_heartbeat(self.mode, self.armed, self.t_s)

    def _physics(self, dt):
        if self.mode == "AUTO_TAKEOFF":
            self.vel = np.array([0.0, 0.0, -1.0])
            if -self.pos[2] >= self.takeoff_target_m:
                self.vel[:] = 0.0
                self.mode = "AUTO_LOITER"
                self.landed_state = MavLandedState.IN_AIR
                self._hb()
        elif self.mode == "AUTO_LAND":
            self.vel = np.array([0.0, 0.0, 0.7])
            if self.pos[2] >= 0.0:
                self.pos[2] = 0.0
                self.vel[:] = 0.0
                self.landed_state = MavLandedState.ON_GROUND
                if self._landed_t is None:
                    self._landed_t = self.t_s
                if self.armed and self.t_s - self._landed_t > self.disarm_after_land_s:
                    self.armed = False
                    self._hb()
        elif self.mode == "OFFBOARD":
            u = self._u
            acc = np.array([-9.8 * math.tan(u[2]), 9.8 * math.tan(u[1]), -(u[0] - 0.4) * 20.0])
            self.vel = 0.98 * self.vel + acc * dt
            lost = self.last_setpoint_t is not None and (
                self.t_s - self.last_setpoint_t > self.com_of_loss_t_s
            )
            if lost:
                self.failsafe = "offboard_loss"
                self.mode = "AUTO_LOITER"
                self._hb()
        else:
            self.vel = 0.9 * self.vel
        self.pos = self.pos + self.vel * dt

    async def run(self, stop: asyncio.Event | None = None):
        clock = asyncio.get_running_loop().time
        n = 0
        while stop is None or not stop.is_set():
            self.t_s = round(self.t_s + self.dt_s, 9)
            self._physics(self.dt_s)
            cut = self.telemetry_cut
            if self._link_drops():
                self.telemetry_lost += 1
            elif cut is None or not (cut[0] <= self.t_s < cut[1]):
                rx = clock()
                self.assembler.on_position(
                    PositionSample(self.t_s, self.pos.copy(), self.vel.copy(), rx)
                )
                self.assembler.on_attitude(
                    AttitudeSample(self.t_s, np.array([0.0, 0.0, self.yaw]), np.zeros(3), rx)
                )
                if n % 10 == 0:
                    self.status.on_landed_state(self.landed_state)
                if n % 25 == 0:
                    self._deliver_hb()
                if self.notify is not None:
                    self.notify()
            n += 1
            await asyncio.sleep(self.dt_s / self.speed)

