"""Overrun accounting: the share of tick boundaries lost over a sliding window of tracking ticks.

Inputs held over several periods break the MPC's one-period model (eq. 19). Each tracking tick
adds a boundary to the window, marked lost when the previous step was still running as it
passed (samples lost on the link do not count) or when the tick flew a held input because its
step missed the budget. When more than ``fraction`` of a full window is lost, the window trips,
once: the control loop sets its ``overrun_event`` and the supervisor ends the flight. Pure.
"""

from __future__ import annotations

import logging

log = logging.getLogger(__name__)


class OverrunWindow:
    """Lost tick boundaries over the last ``window`` boundaries (module docstring)."""

    def __init__(self, fraction: float, window: int) -> None:
        self.fraction = fraction
        self.window = window
        #: 1 per lost boundary, 0 per kept one, oldest first
        self._marks: list[int] = []
        #: the window has tripped (it trips once)
        self.tripped = False

    def note_boundaries(self, lost: int) -> bool:
        """Add ``lost`` lost boundaries and this tick's; return True if the window trips now."""
        self._marks.extend([1] * min(lost, self.window))
        self._marks.append(0)
        excess = len(self._marks) - self.window
        if excess > 0:
            del self._marks[:excess]
        return self._check()

    def mark_held_tick(self) -> bool:
        """Count this tick's boundary as lost (it flew a held input); return True if it trips."""
        if not self._marks:
            return False
        self._marks[-1] = 1
        return self._check()

    def _check(self) -> bool:
        if len(self._marks) == self.window and not self.tripped:
            frac = sum(self._marks) / self.window
            if frac > self.fraction:
                log.error("control loop overrun: %.0f %% of the last %d tick boundaries lost",
                          100 * frac, self.window)
                self.tripped = True
                return True
        return False
