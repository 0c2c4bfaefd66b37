"""Experiment time for fault injection: the windows a fault is active in and the clock reading them.

Pure: the harness advances the :class:`FaultClock` each control tick, so a fault hits exactly
the ticks it is scheduled for.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from pmpc_offboard.errors import ConfigError, InputError, PmpcError


class InjectedFault(PmpcError):
    """The exception a ``RAISE`` fault throws (distinguishable from real bugs in the logs)."""


@dataclass(frozen=True)
class FaultWindow:
    """A fault is active on experiment time [start_s, stop_s)."""

    #: [s] first instant the fault is active
    start_s: float
    #: [s] first instant after the fault (inf: until the end of the run)
    stop_s: float = math.inf

    def __post_init__(self) -> None:
        if not math.isfinite(self.start_s) or self.start_s < 0.0:
            raise ConfigError(f"start_s must be finite and >= 0, got {self.start_s!r}")
        if math.isnan(self.stop_s) or self.stop_s <= self.start_s:
            raise ConfigError(f"stop_s must be > start_s ({self.start_s}), got {self.stop_s!r}")

    def contains(self, t_s: float) -> bool:
        """Return True if the fault is active at experiment time ``t_s`` [s]."""
        return self.start_s <= t_s < self.stop_s


def as_windows(windows: FaultWindow | Sequence[FaultWindow]) -> tuple[FaultWindow, ...]:
    """Return ``windows`` as a non-empty tuple of :class:`FaultWindow` (ConfigError if not)."""
    out = (windows,) if isinstance(windows, FaultWindow) else tuple(windows)
    if not out or not all(isinstance(w, FaultWindow) for w in out):
        raise ConfigError("windows must be one FaultWindow or a non-empty sequence of them")
    return out


class FaultClock:
    """Experiment time shared by the fault wrappers of one run (set by the harness each tick)."""

    def __init__(self) -> None:
        #: [s] experiment time of the tick in progress (NaN before the first tick: no fault)
        self.t_s = math.nan
        #: control ticks started
        self.tick = 0

    def advance(self, t_s: float) -> None:
        """Enter the control tick at experiment time ``t_s`` [s]."""
        if not math.isfinite(t_s):
            raise InputError(f"t_s must be finite, got {t_s!r}")
        self.t_s = float(t_s)
        self.tick += 1

    def active(self, windows: Sequence[FaultWindow]) -> bool:
        """Return True if any window contains the current time."""
        return any(w.contains(self.t_s) for w in windows)

    def since(self, windows: Sequence[FaultWindow]) -> float:
        """Return [s] since the start of the active window containing now (NaN if none)."""
        for w in windows:
            if w.contains(self.t_s):
                return self.t_s - w.start_s
        return math.nan
