"""The sample -> in-effect delay of the setpoints sent: what the step learns and compensates with.

Each setpoint sent on a tracking tick takes effect ``latency * time_scale + transport_delay_s``
of vehicle time after the sample it answers (the measured receive -> send latency in wall time
plus the unmeasured legs: telemetry and setpoint transport, the autopilot picking the setpoint
up). The next step gets that delay as ``applied_delay_s`` (the pool stores the transition of
the input that was really in effect; ``controller.csv``'s ``input_delay_s`` keeps it for a
replay) and its running average as ``input_delay_s`` (the MPC's delay compensation). Without
delay compensation (``transport_delay_s`` None: the simulator's lockstep, where vehicle time
waits for the setpoint) both stay 0. Pure.
"""

from __future__ import annotations

import math

#: weight of the newest tick in the expected-delay average (≈ the last 5 ticks)
DELAY_EWMA_ALPHA = 0.2


class InputDelay:
    """Delay of the last setpoint sent and its running average (module docstring).

    ``transport_delay_s`` [s] vehicle time of the unmeasured legs, or None (no compensation);
    ``time_scale`` vehicle seconds per wall second.
    """

    def __init__(self, transport_delay_s: float | None, time_scale: float) -> None:
        self.transport_delay_s = transport_delay_s
        self.time_scale = time_scale
        #: [s] delay of the last setpoint sent on a tracking tick (None before one)
        self.applied_s: float | None = None
        self._ewma_s: float | None = None

    @property
    def expected_s(self) -> float:
        """Return the delay the next setpoint is expected to have [s] (0.0 before any)."""
        return self._ewma_s if self._ewma_s is not None else 0.0

    def note(self, latency_wall_s: float) -> float:
        """Record the setpoint just sent, ``latency_wall_s`` after its sample arrived [s wall].

        Returns the delay the pool will use for it [s vehicle time] (0.0 without delay
        compensation, or the previous one if the latency is unknown).
        """
        if self.transport_delay_s is None or not math.isfinite(latency_wall_s):
            return 0.0 if self.applied_s is None else self.applied_s
        d = max(0.0, latency_wall_s) * self.time_scale + self.transport_delay_s
        self.applied_s = d
        prev = self._ewma_s
        self._ewma_s = d if prev is None else prev + DELAY_EWMA_ALPHA * (d - prev)
        return d
