"""The commands a simulated vehicle receives, recorded as its command observer.

The vehicle shows each command it ran (``sim_bridge.mavlink.commands.CommandEvent``); the tap
notes it with the vehicle time, the wall time and, for MAV_CMD_COMPONENT_ARM_DISARM, the armed
state before and after.
"""

from __future__ import annotations

import math
import time
from typing import Any

from pmpc_offboard.mavlink_enums import MavCmd
from pmpc_offboard.reliability.restarts.records import ArmCommand


class CommandTap:
    """Record every COMMAND_LONG/INT a ``SimVehicle`` runs (its command observer)."""

    def __init__(self, vehicle: Any) -> None:
        self.vehicle = vehicle
        #: [(vehicle time s, MAV_CMD)] of every command, in order, and their wall times
        self.commands: list[tuple[float, int]] = []
        self.commands_wall_s: list[float] = []
        self.arm_commands: list[ArmCommand] = []
        vehicle.command_observer = self._observe

    def _observe(self, ev: Any) -> None:
        """Record one ``CommandEvent``; returning None keeps the vehicle's result."""
        self.commands.append((ev.t_s, ev.command))
        self.commands_wall_s.append(time.monotonic())
        if ev.command == MavCmd.COMPONENT_ARM_DISARM and math.isfinite(ev.params[0]):
            self.arm_commands.append(ArmCommand(ev.t_s, round(ev.params[0]) == 1,
                                                ev.armed_before, ev.armed_after, ev.result))

    def first_command_after(self, t_s: float) -> float | None:
        """Return the vehicle time of the first command received at or after ``t_s``."""
        return next((t for t, _ in self.commands if t >= t_s), None)

    def first_command_wall_after(self, wall_s: float) -> float | None:
        """Return the wall time (monotonic) of the first command received at/after ``wall_s``."""
        return next((w for w in self.commands_wall_s if w >= wall_s), None)

    def arms_between(self, t0_s: float, t1_s: float) -> list[ArmCommand]:
        """Return the ARM (not disarm) commands received in [t0_s, t1_s)."""
        return [a for a in self.arm_commands if a.arm and t0_s <= a.t_s < t1_s]
