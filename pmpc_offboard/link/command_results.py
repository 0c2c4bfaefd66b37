"""A command's outcome (its COMMAND_ACK or none) and the errors of a refused command or stream."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from pmpc_offboard.errors import VehicleError
from pmpc_offboard.mavlink_enums import MavCmd, MavResult

__all__ = [
    "CommandFailed",
    "CommandResult",
    "StreamError",
    "VehicleTimeout",
    "command_name",
]


@dataclass(frozen=True)
class CommandResult:
    """Outcome of :meth:`Px4Client.command`: the final ACK (or NO_ACK) and how it went."""

    command: int
    result: MavResult
    attempts: int  #: COMMAND_LONG sends tried (confirmation 0..attempts-1)
    elapsed_s: float  #: [s] from first send to final ACK or timeout
    progress: int = 0
    result_param2: int = 0

    @property
    def ok(self) -> bool:
        """Return True if the vehicle accepted the command."""
        return self.result is MavResult.ACCEPTED

    def describe(self) -> str:
        """Return a one-line human description (for logs and errors)."""
        name = command_name(self.command)
        if self.result is MavResult.NO_ACK:
            return (f"{name} ({self.command}): no COMMAND_ACK after {self.attempts} attempts "
                    f"in {self.elapsed_s:.2f} s")
        return (f"{name} ({self.command}): vehicle answered {self.result.name} "
                f"after {self.attempts} attempt(s)")


def command_name(cmd: int) -> str:
    """Return ``MAV_CMD_<NAME>`` of a command id (or ``MAV_CMD <id>`` for one not listed)."""
    try:
        return f"MAV_CMD_{MavCmd(cmd).name}"
    except ValueError:
        return f"MAV_CMD {cmd}"


class CommandFailed(VehicleError):
    """The vehicle denied or did not acknowledge a command; carries the :class:`CommandResult`."""

    def __init__(self, what: str, result: CommandResult) -> None:
        super().__init__(f"{what} failed: {result.describe()}")
        self.what = what
        self.result = result

    @property
    def command(self) -> int:
        """Return the MAV_CMD id that was attempted."""
        return self.result.command


class VehicleTimeout(VehicleError, TimeoutError):
    """The vehicle did not show something (heartbeat, mode, armed state) in time."""


class StreamError(VehicleError):
    """Requested telemetry streams do not arrive at the rate asked for."""

    def __init__(self, message: str, measured_hz: Mapping[int, float]) -> None:
        super().__init__(message)
        self.measured_hz = dict(measured_hz)
