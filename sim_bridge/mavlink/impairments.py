"""Seeded link impairments for reliability work: loss, latency, jitter, duplication, outages.

Pure: the caller passes the time (seconds since the link opened) and schedules the deliveries.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from pmpc_offboard.errors import ConfigError


@dataclass(frozen=True)
class ImpairmentConfig:
    """Impairments applied to every datagram of one direction of a link."""

    #: Probability 0..1 that a datagram is lost.
    loss: float = 0.0
    #: [s] fixed one-way delay.
    latency_s: float = 0.0
    #: [s] uniform extra delay in [0, jitter_s] (may reorder datagrams, as UDP does).
    jitter_s: float = 0.0
    #: Probability 0..1 that a datagram is delivered twice.
    duplicate: float = 0.0
    #: [s] (start, end) windows, since the link opened, during which everything is lost.
    outages_s: tuple[tuple[float, float], ...] = field(default=())

    def __post_init__(self) -> None:
        for name in ("loss", "duplicate"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.0 <= v <= 1.0):
                raise ConfigError(f"impairments.{name}: {v!r} not in [0, 1]")
        for name in ("latency_s", "jitter_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.0 <= v <= 60.0):
                raise ConfigError(f"impairments.{name}: {v!r} not in [0, 60] s")
        windows = tuple((float(a), float(b)) for a, b in self.outages_s)
        for a, b in windows:
            if not (math.isfinite(a) and math.isfinite(b) and 0.0 <= a < b):
                raise ConfigError(f"impairments.outages_s: ({a}, {b}) is not 0 <= start < end")
        object.__setattr__(self, "outages_s", windows)

    @property
    def active(self) -> bool:
        """Return True if any impairment is configured."""
        c = self
        return bool(c.loss or c.latency_s or c.jitter_s or c.duplicate or c.outages_s)


class Impairment:
    """Decides, per datagram, whether and when it is delivered."""

    def __init__(self, config: ImpairmentConfig, seed: int = 0) -> None:
        self.config = config
        self._rng = np.random.default_rng(seed)
        self.lost = 0
        self.lost_outage = 0
        self.duplicated = 0

    def in_outage(self, t_s: float) -> bool:
        """Return True if ``t_s`` (s since the link opened) lies in an outage window."""
        return any(a <= t_s < b for a, b in self.config.outages_s)

    def delays(self, t_s: float) -> list[float]:
        """Return the delivery delays in s of one datagram sent at ``t_s`` ([] = lost)."""
        c = self.config
        if self.in_outage(t_s):
            self.lost_outage += 1
            return []
        if c.loss > 0.0 and self._rng.random() < c.loss:
            self.lost += 1
            return []
        copies = 1
        if c.duplicate > 0.0 and self._rng.random() < c.duplicate:
            copies = 2
            self.duplicated += 1
        out = []
        for _ in range(copies):
            jitter = float(self._rng.uniform(0.0, c.jitter_s)) if c.jitter_s > 0.0 else 0.0
            out.append(c.latency_s + jitter)
        return out
