"""The in-process fault harness: a closed-loop controller over a ParallelMPC with faults injected.

It advances the shared fault clock, poisons the state, steps the MPC and logs what happened each
tick (``experiment.closed_loop`` flies it against the simulator).
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pmpc_offboard.algorithm.layout import NU
from pmpc_offboard.algorithm.model_handover import ModelSource
from pmpc_offboard.algorithm.mpc_result import MPCStatus
from pmpc_offboard.algorithm.parallel_mpc import ParallelMPC
from pmpc_offboard.errors import InputError
from pmpc_offboard.reliability.faults.clock import FaultClock, FaultWindow
from pmpc_offboard.reliability.faults.state import StatePoison

FloatArray = NDArray[np.float64]


@dataclass
class FaultLog:
    """What the fault-injecting controller saw, per tick (experiment time order)."""

    t_s: list[float] = field(default_factory=list)
    #: MPCStatus value, or 'hover_bad_state' when the state was rejected (non-finite)
    status: list[str] = field(default_factory=list)
    #: the setpoint sent (4,), interface units
    u: list[FloatArray] = field(default_factory=list)
    #: model source used ('nominal' / 'learned' / '' when no MPC ran)
    source: list[str] = field(default_factory=list)
    #: fault active this tick
    active: list[bool] = field(default_factory=list)
    #: the last gate evaluation (gate.GateReport) at this tick, or None
    gate: list[Any] = field(default_factory=list)
    counts: Counter[str] = field(default_factory=Counter)

    def u_array(self) -> FloatArray:
        """Return the setpoints as (T, 4)."""
        return np.array(self.u, dtype=float).reshape(-1, NU)


class FaultInjectingController:
    """An in-process ``closed_loop.Controller`` over a ParallelMPC with faults injected.

    Each step: advance the shared :class:`FaultClock`, poison the measured state (optional),
    call ``ParallelMPC.step``; a rejected state (``InputError``: non-finite) takes the
    documented path ``ParallelMPC.hover_setpoint`` in the same tick, as the daemon does. A
    setpoint that is ever non-finite is counted (``counts['non_finite_setpoint']``) and
    replaced by the hover setpoint so the run goes on and the test can fail on the count.
    """

    def __init__(
        self,
        name: str,
        pmpc: ParallelMPC,
        clock: FaultClock,
        *,
        poison: StatePoison | None = None,
        windows: Sequence[FaultWindow] = (),
    ) -> None:
        """Wrap ``pmpc``; ``windows`` mark the log's ``active`` column."""
        self.name = name
        self.pmpc = pmpc
        self.clock = clock
        self.poison = poison
        self.windows = tuple(windows) or (poison.windows if poison is not None else ())
        self.log = FaultLog()

    def step(self, t_s: float, state: FloatArray, sim: Any) -> Any:
        """Return the command for experiment time ``t_s`` (``closed_loop.Command``)."""
        from pmpc_offboard.experiment.closed_loop import Command

        self.clock.advance(t_s)
        x = self.poison.apply(state) if self.poison is not None else np.array(state, dtype=float)
        status = ""
        source = ""
        err = math.nan
        version = 0
        gate = None
        try:
            cs = self.pmpc.step(x, t_s)
            u = np.asarray(cs.u, dtype=float)
            status = str(cs.status)
            source = str(cs.model_source)
            err = cs.onestep_pred_error_m
            version = cs.model_version
            gate = cs.gate
        except InputError:
            u = self.pmpc.hover_setpoint(x)
            status = "hover_bad_state"
        if u.shape != (NU,) or not np.all(np.isfinite(u)):
            self.log.counts["non_finite_setpoint"] += 1
            u = self.pmpc.hover_setpoint(None)
        self.log.t_s.append(float(t_s))
        self.log.status.append(status)
        self.log.u.append(u.copy())
        self.log.source.append(source)
        self.log.gate.append(gate)
        self.log.active.append(bool(self.windows) and self.clock.active(self.windows))
        self.log.counts[status] += 1
        return Command(
            u=u,
            onestep_error_m=err,
            model_version=version,
            learned=source == ModelSource.LEARNED.value,
            fallback=status not in (MPCStatus.SOLVED.value,),
        )
