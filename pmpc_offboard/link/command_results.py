"""MAV_CMD ids, COMMAND_ACK results, and the errors of a command or stream the vehicle refused."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from enum import IntEnum

from pmpc_offboard.errors import VehicleError

__all__ = [
    "CommandFailed",
    "CommandResult",
    "MavCmd",
    "MavResult",
    "StreamError",
    "VehicleTimeout",
    "command_name",
]


class MavCmd(IntEnum):
    """MAV_CMD ids used here."""

    NAV_LAND = 21
    NAV_TAKEOFF = 22
    DO_SET_MODE = 176
    COMPONENT_ARM_DISARM = 400
    SET_MESSAGE_INTERVAL = 511
    REQUEST_MESSAGE = 512


class MavResult(IntEnum):
    """MAV_RESULT of a COMMAND_ACK, plus ``NO_ACK`` (-1) when none came before the timeout."""

    NO_ACK = -1
    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4
    IN_PROGRESS = 5
    CANCELLED = 6

    @classmethod
    def of(cls, value: int) -> MavResult:
        """Return the member of ``value``, or FAILED for a value this dialect does not define."""
        try:
            return cls(value)
        except ValueError:
            return cls.FAILED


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
