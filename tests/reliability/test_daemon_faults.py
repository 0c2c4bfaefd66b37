"""Faults at the daemon: a stalled step and a full disk in the control loop.

The control loop runs against a 50 Hz wall-clocked telemetry source (as PX4 streams it), on a
virtual clock (tests/virtual_time.py): a stalled step declares its compute time, so the gaps in
the setpoint stream are exact and the same on an idle and on a busy machine.
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import logging

import numpy as np
import pytest

from pmpc_offboard.algorithm.layout import Interface
from pmpc_offboard.algorithm.references import Hover
from pmpc_offboard.service.control_loop import ControlLoop
from pmpc_offboard.service.loop_types import LoopMode
from pmpc_offboard.service.plan import FlightPlan
from pmpc_offboard.service.recorder import ControllerLog
from pmpc_offboard.service.safety import SafetyLimits
from pmpc_offboard.service.state_assembly import AttitudeSample, PositionSample, StateAssembler
from tests.virtual_time import spend, virtual_time

PERIOD_S = 0.02


class _Step:
    def __init__(self, u: np.ndarray) -> None:
        self.u = u
        self.status = "solved"
        self.model_source = "nominal"
        self.model_version = 0
        self.onestep_pred_error_m = 0.0
        self.pool_size = 0


class StallingController:
    """Thrust 0.4 + 0.1 t; every step in [stall_from, stall_to) s of vehicle time takes ``stall_s``.

    The thrust grows with the step's vehicle time, so a re-sent or held setpoint can be told
    from a fresh one.
    """

    def __init__(self, stall_from: float = 1e9, stall_to: float = 1e9, stall_s: float = 0.1):
        self.stall = (stall_from, stall_to, stall_s)
        self.calls = 0

    def step(self, x, t_s, u_applied=None, **_):
        self.calls += 1
        if self.stall[0] <= t_s < self.stall[1]:
            spend(self.stall[2])
        return _Step(np.array([0.4 + 0.1 * t_s, 0.0, 0.0, 0.0]))


class Sink:
    def __init__(self) -> None:
        self.wall: list[float] = []
        self.u: list[np.ndarray] = []

    def send_setpoint(self, u, interface, t_vehicle_s):
        assert np.all(np.isfinite(u))
        self.wall.append(asyncio.get_running_loop().time())
        self.u.append(np.array(u))


async def _telemetry(a: StateAssembler, loop: ControlLoop, until_s: float) -> None:
    clock = asyncio.get_running_loop().time
    t = 0.0
    t0 = clock()
    while t < until_s:
        t = round(t + PERIOD_S, 9)
        rx = clock()
        a.on_position(PositionSample(t, np.array([0.0, 0.0, -1.0]), np.zeros(3), rx))
        a.on_attitude(AttitudeSample(t, np.zeros(3), np.zeros(3), rx))
        loop.notify()
        await asyncio.sleep(max(0.0, t0 + t - clock()))


def _control_loop(ctrl, sink, recorder=None) -> tuple[ControlLoop, StateAssembler]:
    limits = SafetyLimits(altitude_floor_m=None)
    plan = FlightPlan(Hover((0.0, 0.0, -1.0)), limits)
    plan.hold([0.0, 0.0, -1.0], 0.0)
    a = StateAssembler()
    loop = ControlLoop(controller=ctrl, assembler=a, plan=plan, sink=sink, limits=limits,
                       interface=Interface.ATTITUDE, period_s=PERIOD_S,
                       hover_thrust_fn=lambda x: 0.4, recorder=recorder, step_in_thread=True,
                       stale_limit_s=5.0, clock=asyncio.get_running_loop().time)
    return loop, a


async def _fly(loop: ControlLoop, a: StateAssembler, seconds: float) -> BaseException | None:
    loop.set_mode(LoopMode.TRACK)
    task = asyncio.create_task(loop.run())
    await _telemetry(a, loop, seconds)
    err: BaseException | None = None
    if task.done():
        err = task.exception()
    else:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task
    return err


@pytest.mark.timeout(60)
@virtual_time
async def test_setpoint_stream_has_no_gap_when_steps_are_fast():
    sink = Sink()
    loop, a = _control_loop(StallingController(), sink)
    assert await _fly(loop, a, 1.0) is None
    # one setpoint per telemetry sample (1 s at 50 Hz), each one period after the last
    assert len(sink.wall) == 50 and loop.stats.ticks == 50
    np.testing.assert_allclose(np.diff(sink.wall), PERIOD_S, atol=1e-9)
    assert loop.stats.keepalives == 0 and loop.stats.step_overruns == 0


@pytest.mark.timeout(60)
@virtual_time
async def test_a_stalled_step_leaves_no_gap_longer_than_one_period():
    # GIVEN steps that take 100 ms (5 periods) between t = 0.4 s and 0.6 s
    sink = Sink()
    loop, a = _control_loop(StallingController(0.4, 0.6, 0.1), sink)
    assert await _fly(loop, a, 1.0) is None
    # THEN the stream never goes silent for more than one period: one period after the last
    # send the unchanged setpoint is re-sent while the step runs (a keepalive, once per stalled
    # step), and once the budget (0.8 of the period) is spent the last plan's input replaces
    # the late step; the ticks while that step still runs fall back at once
    assert float(np.diff(sink.wall).max()) <= PERIOD_S + 1e-9
    assert loop.stats.keepalives == 2
    assert loop.stats.step_overruns == 10  # every tick from 0.40 to 0.58 s
    assert loop.stats.ticks == 50 and len(sink.wall) == 50 + 2  # no tick lost
    # AND what was flown meanwhile is the last fresh setpoint (these steps give no plan), the
    # late results were dropped, and fresh steps fly again from t = 0.6 s
    thrust = {round(w, 6): float(u[0]) for w, u in zip(sink.wall, sink.u, strict=True)}
    stalled = [th for w, th in thrust.items() if 0.4 <= w - sink.wall[0] + PERIOD_S < 0.6]
    assert len(stalled) == 10 + 2 and stalled == pytest.approx([0.4 + 0.1 * 0.38] * 12)
    assert thrust[max(thrust)] == pytest.approx(0.4 + 0.1 * 1.0)


class _FillingFile:
    """A text file that raises ENOSPC once ``capacity`` characters have been written."""

    def __init__(self, inner, capacity: int) -> None:
        self.inner = inner
        self.left = capacity

    def write(self, s: str) -> int:
        if len(s) > self.left:
            raise OSError(errno.ENOSPC, "No space left on device")
        self.left -= len(s)
        return self.inner.write(s)

    def flush(self) -> None:
        self.inner.flush()

    def close(self) -> None:
        self.inner.close()


def _full_disk_recorder(path, capacity: int) -> ControllerLog:
    import csv

    rec = ControllerLog(path)
    rec.open()
    rec._fh = _FillingFile(rec._fh, capacity)
    rec._writer = csv.writer(rec._fh)
    return rec


@pytest.mark.timeout(60)
@virtual_time
async def test_disk_full_while_recording_keeps_flying_and_warns(tmp_path, caplog):
    # GIVEN a recorder whose disk is full after a few rows
    sink = Sink()
    path = tmp_path / "controller.csv"
    rec = _full_disk_recorder(path, capacity=3000)
    inner = rec._fh.inner
    try:
        loop, a = _control_loop(StallingController(), sink, recorder=rec)
        with caplog.at_level(logging.WARNING):
            err = await _fly(loop, a, 1.0)
        # THEN the loop kept running and sending for the whole second
        assert err is None
        assert len(sink.wall) == 50
        # AND a clear warning says recording stopped
        assert any("record" in r.getMessage().lower() for r in caplog.records
                   if r.levelno >= logging.WARNING)
        # AND the disk did fill (fewer rows than ticks), the rows before it are readable
        assert rec.rows < len(sink.wall)
    finally:
        rec.close()
        inner.close()
    lines = path.read_text().splitlines()
    assert len(lines) >= 2
