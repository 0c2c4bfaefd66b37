"""The commands a simulated vehicle receives, recorded by wrapping its ``command_result`` handler.

The wrapper calls the vehicle's own handler and notes each command with the vehicle time, the
wall time and, for MAV_CMD_COMPONENT_ARM_DISARM, the armed state before and after.
"""

from __future__ import annotations

import math
import time
from typing import Any

from pmpc_offboard.reliability.restarts.records import ArmCommand
from pmpc_offboard.reliability.restarts.scenario import CMD_ARM_DISARM


class CommandTap:
    """Record every COMMAND_LONG/INT a ``SimVehicle`` handles (wraps ``command_result``)."""

    def __init__(self, vehicle: Any) -> None:
        self.vehicle = vehicle
        self._inner = vehicle.command_result
        #: [(vehicle time s, MAV_CMD)] of every command, in order, and their wall times
        self.commands: list[tuple[float, int]] = []
        self.commands_wall_s: list[float] = []
        self.arm_commands: list[ArmCommand] = []
        vehicle.command_result = self._tap

    def _tap(self, command: int, p: tuple[float, ...], peer: Any = None) -> Any:
        sim = self.vehicle.simulation
        t = float(sim.t_s)
        before = bool(sim.autopilot.armed)
        out = self._inner(command, p, peer)
        self.commands.append((t, int(command)))
        self.commands_wall_s.append(time.monotonic())
        if int(command) == CMD_ARM_DISARM and math.isfinite(p[0]):
            self.arm_commands.append(ArmCommand(t, round(p[0]) == 1, before,
                                                bool(sim.autopilot.armed), int(out[0])))
        return out

    def first_command_after(self, t_s: float) -> float | None:
        """Return the vehicle time of the first command received at or after ``t_s``."""
        return next((t for t, _ in self.commands if t >= t_s), None)

    def first_command_wall_after(self, wall_s: float) -> float | None:
        """Return the wall time (monotonic) of the first command received at/after ``wall_s``."""
        return next((w for w in self.commands_wall_s if w >= wall_s), None)

    def arms_between(self, t0_s: float, t1_s: float) -> list[ArmCommand]:
        """Return the ARM (not disarm) commands received in [t0_s, t1_s)."""
        return [a for a in self.arm_commands if a.arm and t0_s <= a.t_s < t1_s]
