"""What the control loop talks to and counts: its modes, setpoint sink, controller and stats."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from pmpc_offboard.algorithm.layout import Interface

FloatArray = NDArray[np.float64]


class LoopMode(StrEnum):
    """What the loop sends each tick."""

    #: nothing (before pre-stream, after a takeover, after the stale limit, after the flight).
    OFF = "off"
    #: level hover setpoints at the current yaw (pre-stream before OFFBOARD).
    HOVER = "hover"
    #: ParallelMPC.step on the flight plan (approach, tracking, hold).
    TRACK = "track"


class SetpointSink(Protocol):
    """Where safe setpoints go (the link adapter encodes SET_ATTITUDE_TARGET)."""

    def send_setpoint(self, u: FloatArray, interface: Interface, t_vehicle_s: float) -> None:
        """Send one setpoint now (u in the interface's layout; vehicle time in s)."""
        ...


class StepController(Protocol):
    """What the loop needs of ``ParallelMPC`` (Alg. 3)."""

    def step(
        self,
        state12: FloatArray,
        t_s: float,
        u_applied: FloatArray | None = None,
        input_delay_s: float = 0.0,
        applied_delay_s: float | None = None,
        ground_contact: bool = False,
    ) -> Any:
        """Return a ControlStep (``u``, ``status``, ``model_source``, ``model_version``...).

        ``u_applied``: the setpoint last sent (what the vehicle flew since the previous step);
        ``input_delay_s``: the expected sample -> setpoint-in-effect delay of this step [s];
        ``applied_delay_s``: the delay with which ``u_applied`` took effect [s];
        ``ground_contact``: the sample touches the ground (not to be learned from).
        """
        ...


@dataclass
class LoopStats:
    """Figures of the run (summary.json)."""

    ticks: int = 0
    track_ticks: int = 0
    sent: int = 0
    #: [s] telemetry received -> setpoint sent, per tick (track and hover ticks).
    latencies_s: list[float] = field(default_factory=list)
    #: [s] wall time of ParallelMPC.step per track tick.
    step_s: list[float] = field(default_factory=list)
    #: ticks over the period, plus tick boundaries lost while a step was still running.
    deadline_misses: int = 0
    skipped_boundaries: int = 0
    #: ticks whose setpoint was not the MPC's solution (status not solved, step error).
    fallbacks: int = 0
    step_errors: int = 0
    #: track ticks whose step missed its budget (or a late step still ran): the last plan's
    #: input for this tick (else the previous setpoint) was sent in that same tick instead,
    #: and the late result dropped
    step_overruns: int = 0
    #: the last setpoint re-sent unchanged because a step was still running one period after
    #: the previous send (keeps every gap in the setpoint stream within one period)
    keepalives: int = 0
    #: ticks whose step finished after the loop was switched off (logged, nothing sent)
    not_sent_ticks: int = 0
    #: setpoints the safety filter changed, by flag name.
    safety_limited: dict[str, int] = field(default_factory=dict)
    stale_hold_ticks: int = 0
    stale_events: int = 0
    #: model versions seen in ControlStep results (learner publications).
    model_versions: set[int] = field(default_factory=set)
    stalls: int = 0
    #: lockstep: samples left unanswered because the simulator was a step ahead (module doc)
    lockstep_resyncs: int = 0
