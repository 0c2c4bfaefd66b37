"""Configuration of the simulated vehicle's MAVLink front end: its links and its pacing."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Final

from pmpc_offboard.errors import ConfigError
from pmpc_offboard.link.signing import SigningConfig
from pmpc_offboard.link.uri import Endpoint
from sim_bridge.mavlink.impairments import ImpairmentConfig
from sim_bridge.mavlink.links import parse_link_uri
from sim_bridge.mavlink.streams import PROFILES
from sim_bridge.mavlink.telemetry import HomeConfig

__all__ = ["DEFAULT_LINKS", "LinkConfig", "VehicleConfig"]


@dataclass(frozen=True)
class LinkConfig:
    """One link of the vehicle: URI, stream profile, signing, impairments per direction."""

    #: ``udpin://host:port``, ``udpout://host:port[?bind=P]`` or ``tcpin://host:port``.
    uri: str
    name: str = ""
    #: Default stream rates: a key of ``mavlink.streams.PROFILES`` (onboard, normal, minimal).
    profile: str = "onboard"
    signing: SigningConfig | None = None
    rx_impairment: ImpairmentConfig = field(default_factory=ImpairmentConfig)
    tx_impairment: ImpairmentConfig = field(default_factory=ImpairmentConfig)

    def __post_init__(self) -> None:
        parse_link_uri(self.uri)
        if self.profile not in PROFILES:
            raise ConfigError(f"link.profile: {self.profile!r} is not one of {sorted(PROFILES)}")

    @property
    def parsed(self) -> Endpoint:
        """Return the parsed URI."""
        return parse_link_uri(self.uri)


#: PX4 SITL's two default links: offboard/API (14580 -> 14540) and ground station (18570 -> 14550).
DEFAULT_LINKS: Final = (
    LinkConfig("udpout://127.0.0.1:14540?bind=14580", "offboard", "onboard"),
    LinkConfig("udpout://127.0.0.1:14550?bind=18570", "gcs", "normal"),
)


@dataclass(frozen=True)
class VehicleConfig:
    """Front-end configuration of ``SimVehicle`` (``sim_bridge.mavlink.vehicle``)."""

    links: tuple[LinkConfig, ...] = DEFAULT_LINKS
    #: MAVLink system / component id of the autopilot (MAVSDK takes only component 1).
    sysid: int = 1
    compid: int = 1
    #: Simulated seconds per wall second (math.inf = as fast as possible).
    speed: float = 1.0
    lockstep: bool = False
    #: [s] simulated time advanced per lockstep setpoint.
    lockstep_dt_s: float = 0.02
    #: [s] wall time without lockstep setpoints after which the sim free runs again.
    lockstep_stall_s: float = 0.5
    #: Index in ``links`` of the link whose setpoints drive lockstep.
    lockstep_link: int = 0
    #: Lockstep only: free run at ``speed`` while no setpoints arrive. False: time moves only with
    #: setpoints, from t = 0 (bit-for-bit reproducible runs; the client streams from the start).
    lockstep_free_run: bool = True
    #: [s] wall period of the pacing loop.
    tick_s: float = 0.004
    #: [s] wall time after which a silent (non-fixed) UDP peer is forgotten.
    peer_timeout_s: float = 10.0
    home: HomeConfig = field(default_factory=HomeConfig)
    #: Seed of the impairment generators.
    seed: int = 0

    def __post_init__(self) -> None:
        if not self.links:
            raise ConfigError("vehicle.links: at least one link is needed")
        if not 1 <= self.sysid <= 255:
            raise ConfigError(f"vehicle.sysid: {self.sysid} not in 1..255")
        if not 1 <= self.compid <= 255:
            raise ConfigError(f"vehicle.compid: {self.compid} not in 1..255")
        if not (self.speed > 0.0) or math.isnan(self.speed):
            raise ConfigError(f"vehicle.speed: {self.speed!r} must be > 0 (inf = unpaced)")
        if not (math.isfinite(self.lockstep_dt_s) and 1e-3 <= self.lockstep_dt_s <= 1.0):
            raise ConfigError(f"vehicle.lockstep_dt_s: {self.lockstep_dt_s!r} not in [0.001, 1]")
        if not (math.isfinite(self.lockstep_stall_s) and 0.01 <= self.lockstep_stall_s <= 60.0):
            raise ConfigError(
                f"vehicle.lockstep_stall_s: {self.lockstep_stall_s!r} not in [0.01, 60]"
            )
        if not 0 <= self.lockstep_link < len(self.links):
            raise ConfigError(f"vehicle.lockstep_link: {self.lockstep_link} is not a link index")
        if not (math.isfinite(self.tick_s) and 5e-4 <= self.tick_s <= 0.1):
            raise ConfigError(f"vehicle.tick_s: {self.tick_s!r} not in [0.0005, 0.1]")
        if not (math.isfinite(self.peer_timeout_s) and self.peer_timeout_s > 0.0):
            raise ConfigError(f"vehicle.peer_timeout_s: {self.peer_timeout_s!r} must be > 0")
