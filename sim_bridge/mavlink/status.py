"""What the simulated vehicle counts and shows: its statistics and the console status line."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import Final

__all__ = ["VehicleStats", "VehicleStatus"]


@dataclass
class VehicleStats:
    """Counters exposed to tests and the status line."""

    #: Dropped inbound frames / messages by reason.
    drops: Counter[str] = field(default_factory=Counter)
    #: Accepted inbound messages by type name.
    rx: Counter[str] = field(default_factory=Counter)
    #: Sent messages by type name (all links, all peers).
    tx: Counter[str] = field(default_factory=Counter)
    #: (command id, MAV_RESULT) of every COMMAND_ACK sent.
    acks: Counter[tuple[int, int]] = field(default_factory=Counter)
    #: Physics steps taken, lockstep steps taken.
    physics_steps: int = 0
    lockstep_steps: int = 0


_SHORT: Final = {
    "ATTITUDE": "ATT", "ATTITUDE_QUATERNION": "ATTQ", "LOCAL_POSITION_NED": "LPOS",
    "HIGHRES_IMU": "IMU", "ODOMETRY": "ODOM", "GLOBAL_POSITION_INT": "GPOS",
}


@dataclass(frozen=True)
class VehicleStatus:
    """One-line summary for the console."""

    t_s: float
    mode: str
    armed: bool
    pos_ned_m: tuple[float, float, float]
    #: Per link: (name, number of peers, messages sent per second over the last second).
    links: tuple[tuple[str, int, float], ...]
    #: Per link: (name, {message type: Hz over the last second}), all peers together.
    stream_rates_hz: tuple[tuple[str, dict[str, float]], ...] = ()
    #: Frames dropped by signing so far, by reason (only the reasons that occurred).
    signing_drops: tuple[tuple[str, int], ...] = ()

    def line(self) -> str:
        """Return the status as one console line."""
        n, e, d = self.pos_ned_m
        parts = [
            f"t={self.t_s:8.2f}s",
            f"{self.mode:<12}",
            "ARMED   " if self.armed else "disarmed",
            f"ned=({n:+7.2f},{e:+7.2f},{d:+7.2f})m",
        ]
        rates = dict(self.stream_rates_hz)
        for name, peers, rate in self.links:
            top = sorted(rates.get(name, {}).items(), key=lambda kv: -kv[1])[:3]
            streams = ",".join(f"{_SHORT.get(k, k[:6])}:{v:.0f}" for k, v in top)
            parts.append(f"{name}:{peers}p {rate:4.0f}msg/s[{streams}]")
        if self.signing_drops:
            parts.append("sig-drops[" + ",".join(f"{k}:{n}" for k, n in self.signing_drops) + "]")
        return " ".join(parts)
