"""The simulated vehicle's MAVLink front end: an asyncio service that speaks like PX4 SITL.

:class:`SimVehicle` owns the links (``sim_bridge.links``), one MAVLink parser/encoder per peer,
per-peer telemetry streams (``sim_bridge.streams``), command dispatch with COMMAND_ACK, the
parameter protocol (with PX4's ``_HASH_CHECK``), signing and impairments, and paces a pure
``sim_bridge.sim.Simulation``. Missions, fence and rally points (``sim_bridge.mission_link``) are
kept for the vehicle's lifetime and flown in AUTO.MISSION by ``sim_bridge.navigator``; MAVLink FTP
is refused at once (``sim_bridge.ftp``); SET_MODE is taken like MAV_CMD_DO_SET_MODE.

Time
----
Simulation time drives every time field and every stream rate. Three pacings:

- real time (``speed=1``): the sim follows the event loop clock;
- ``speed=K``: K times faster than the wall clock (``math.inf``: as fast as the CPU allows);
- ``lockstep=True``: **the lockstep protocol**. While no setpoint has arrived on the lockstep link
  (``lockstep_link``, default the first link) for ``lockstep_stall_s`` of wall time, the sim free
  runs at ``speed`` (so arming, takeoff and failsafes work). Each accepted setpoint message
  (SET_ATTITUDE_TARGET, SET_POSITION_TARGET_LOCAL_NED, SET_ACTUATOR_CONTROL_TARGET) received on that
  link is applied, then the sim advances by exactly ``lockstep_dt_s`` and sends the telemetry due in
  that interval, then waits for the next setpoint. A controller that answers each telemetry burst
  with one setpoint therefore drives time, deterministically and as fast as it computes. When the
  setpoints stop for ``lockstep_stall_s`` the sim free runs again (and PX4's offboard-loss
  failsafe follows after COM_OF_LOSS_T of simulated time). With ``lockstep_free_run=False`` time
  never moves without setpoints, from t = 0: runs are reproducible bit for bit.

Physics runs in 1 ms steps (the Simulation's ``physics_dt_s``) batched between telemetry events, on
the event loop.

Receiving
---------
Each sender's bytes go through its own keyless parser and, on a signed link, the link's
:class:`pmpc_offboard.link.signing.SigningState` (verify first, then the timestamp, then record).
A sender gets nothing back until one of its frames has passed every check (``sim_bridge.peers``).
SETUP_SIGNING is obeyed only in a frame whose signature verified, as PX4 does; the key it carries
is used from the next frame on, on every signed link, and is never logged.

Drops are counted by reason in :attr:`SimVehicle.stats` (``drops``): ``bad_data``, ``bad_crc``,
``bad_length``, ``bad_header``, ``truncated``, ``unknown_message``; signing: ``unsigned``,
``bad_signature``, ``replay``, ``old_timestamp``, ``too_many_streams``; ``not_a_peer`` (accepted
unsigned by a strict link's exceptions but from a sender that is not a peer),
``untrusted_setup_signing``, ``setup_signing_refused``; ``wrong_target``, ``non_finite``,
``rejected_setpoint``, ``rx_impairment``.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import logging
import math
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Final

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from pmpc_offboard.errors import ConfigError, InputError, LinkError
from pmpc_offboard.frames import body_rates_from_euler_rates, quat_from_euler
from pmpc_offboard.link.signing import DROP_CHECKS, Check, SigningConfig, SigningState
from pmpc_offboard.link.uri import Endpoint

from . import ftp
from .autopilot import Autopilot, FlightMode
from .impairments import Impairment, ImpairmentConfig
from .links import Link, PeerKey, make_link, parse_link_uri
from .mission_link import MissionLink, Send
from .mission_store import MissionStore, MissionType
from .navigator import Navigator, NavigatorParams
from .params import HASH_PARAM, ParamStore, ParamType, decode_wire, encode_wire, hash_wire
from .peers import Peer, PeerTable
from .sim import Simulation
from .streams import PROFILES, StreamScheduler
from .telemetry import HomeConfig, TelemetryEncoder, VehicleSnapshot

#: Full scale of the torque interface on the wire: SET_ACTUATOR_CONTROL_TARGET group 0 carries
#: [U2/10 N, U3/10 N, U4/1 N·m, U1/40 N] (PX4 order roll, pitch, yaw, thrust), the same fixed
#: constants as ``pmpc_offboard.link.codec.TorqueScale`` (tests/integration check they agree).
TORQUE_FULL_SCALE: tuple[float, float, float, float] = (40.0, 10.0, 10.0, 1.0)

_LOG = logging.getLogger(__name__)

# MAV_RESULT
ACCEPTED: Final = 0
TEMPORARILY_REJECTED: Final = 1
DENIED: Final = 2
UNSUPPORTED: Final = 3
FAILED: Final = 4

# MAV_CMD
CMD_NAV_RETURN_TO_LAUNCH: Final = 20
CMD_NAV_LAND: Final = 21
CMD_NAV_TAKEOFF: Final = 22
CMD_DO_SET_MODE: Final = 176
CMD_COMPONENT_ARM_DISARM: Final = 400
CMD_SET_MESSAGE_INTERVAL: Final = 511
CMD_REQUEST_MESSAGE: Final = 512
CMD_REQUEST_AUTOPILOT_CAPABILITIES: Final = 520
CMD_DO_SET_MISSION_CURRENT: Final = 224
CMD_MISSION_START: Final = 300
#: param2 of MAV_CMD_COMPONENT_ARM_DISARM that forces arming/disarming (PX4's magic number).
FORCE_MAGIC: Final = 21196

_MESSAGE_INTERVAL_ID: Final = 244
#: Parameters served for information only (PARAM_SET answers with the unchanged value).
_READ_ONLY_PARAMS: Final = frozenset(
    {"MAV_SYS_ID", "MAV_COMP_ID", "SYS_AUTOSTART", "SIM_HOVER_THR"}
)
_FRAME_LOCAL_NED: Final = 1


@dataclass(frozen=True)
class LinkConfig:
    """One link of the vehicle: URI, stream profile, signing, impairments per direction."""

    #: ``udpin://host:port``, ``udpout://host:port[?bind=P]`` or ``tcpin://host:port``.
    uri: str
    name: str = ""
    #: Default stream rates: a key of ``sim_bridge.streams.PROFILES`` (onboard, normal, minimal).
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
    """Front-end configuration of :class:`SimVehicle`."""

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


class _LinkState:
    def __init__(
        self,
        index: int,
        config: LinkConfig,
        seed: int,
        new_packer: Callable[[SigningState | None], Any],
        sim_time_s: Callable[[], float],
        count_drop: Callable[[str], None],
    ) -> None:
        self.index = index
        self.config = config
        self.name = config.name or f"link{index}"
        self.link: Link | None = None
        #: one signing state (key, replay timestamps per stream) for the whole link, as PX4 has
        #: per MAVLink channel: a frame replayed from another address is still a replay
        self.signing = SigningState(config.signing) if config.signing is not None else None
        #: admitted peers and candidates; ``peers`` are the admitted ones (telemetry goes there)
        self.table = PeerTable(
            self.name, self.signing, functools.partial(new_packer, self.signing),
            lambda: StreamScheduler(PROFILES[config.profile], sim_time_s()), count_drop,
        )
        self.peers: dict[PeerKey, Peer] = self.table.peers
        self.rx_imp = Impairment(config.rx_impairment, seed * 1000 + 2 * index)
        self.tx_imp = Impairment(config.tx_impairment, seed * 1000 + 2 * index + 1)
        self.opened_wall_s = 0.0
        self.tx_msgs = 0
        self.tx_rate_hz = 0.0
        self._tx_msgs_prev = 0
        #: Messages sent by type, and their measured rate over the last wall second (Hz).
        self.tx_by_type: Counter[str] = Counter()
        self.rates_hz: dict[str, float] = {}
        self._tx_by_type_prev: Counter[str] = Counter()


def _transition(result: Any) -> int:
    """Return the MAV_RESULT PX4's commander sends for a refused state transition.

    PX4's commander answers every refused arming, disarming or mode transition (failed checks,
    disarm in the air, no offboard stream, RTL on the ground) with TEMPORARILY_REJECTED (DENIED
    is kept for malformed parameters); the pure autopilot reports these as DENIED.
    """
    r = int(result)
    return TEMPORARILY_REJECTED if r == DENIED else r


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


def _param_id(raw: Any) -> str:
    if isinstance(raw, bytes | bytearray):
        raw = raw.decode("ascii", errors="replace")
    return str(raw).rstrip("\x00")


class SimVehicle:
    """Asyncio MAVLink service around a pure ``Simulation``: ``async with SimVehicle(cfg) as v``."""

    def __init__(
        self, config: VehicleConfig | None = None, simulation: Simulation | None = None
    ) -> None:
        self.config = config or VehicleConfig()
        self.simulation = simulation if simulation is not None else Simulation()
        self.stats = VehicleStats()
        self._links = [
            _LinkState(i, lc, self.config.seed, self._packer, lambda: float(self.simulation.t_s),
                       self._drop)
            for i, lc in enumerate(self.config.links)
        ]
        self._encoder = TelemetryEncoder(self.config.sysid, self.config.compid, self.config.home)
        #: mission, fence and rally storage, its executor and the protocol edge
        self.missions = MissionStore()
        self.navigator = Navigator(self.missions, self.config.home.frame, NavigatorParams())
        self.simulation.autopilot.attach_navigator(self.navigator)
        self._mission_link = MissionLink(
            self._encoder.mav, self.config.sysid, self.config.compid, self.missions,
            self.navigator.progress, self._encoder.statustext)
        self.params = ParamStore(
            self._initial_params(), on_change=self._param_changed, read_only=_READ_ONLY_PARAMS
        )
        self._runner: asyncio.Task[None] | None = None
        self._timers: set[asyncio.TimerHandle] = set()
        self._last_hb_key: tuple[bool, int] | None = None
        self._last_failsafe: str | None = None
        self._snapshot_cache: VehicleSnapshot | None = None
        self._last_lockstep_wall_s = -math.inf
        self._held = False
        self._wall0 = 0.0
        self._sim0 = 0.0
        self._behind_warned = False
        self._started = False
        #: The exception that stopped the simulation task, if any.
        self.failure: BaseException | None = None

    # ------------------------------------------------------------------ lifecycle

    async def start(self) -> None:
        """Open every link and start the pacing task; raise LinkError if a link cannot open."""
        if self._started:
            raise RuntimeError("SimVehicle already started")
        opened: list[Link] = []
        loop = asyncio.get_running_loop()
        try:
            for ls in self._links:
                ls.link = make_link(
                    ls.config.parsed,
                    functools.partial(self._on_receive, ls),
                    functools.partial(self._peer_gone, ls),
                )
                await ls.link.open()
                opened.append(ls.link)
                ls.opened_wall_s = loop.time()
                for key in ls.link.fixed_peers:
                    ls.table.add_fixed(key)
        except LinkError:
            for link in opened:
                await link.close()
            raise
        self._started = True
        self._runner = asyncio.create_task(self._run(), name="sim-vehicle")
        _LOG.info("sim vehicle sysid %d up on %s", self.config.sysid, self.addresses)

    async def stop(self) -> None:
        """Stop pacing, cancel pending impaired sends and close the links."""
        if self._runner is not None:
            self._runner.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._runner
            self._runner = None
        for h in self._timers:
            h.cancel()
        self._timers.clear()
        for ls in self._links:
            if ls.link is not None:
                await ls.link.close()
        if self.signing_drops():
            _LOG.info("sim vehicle: frames dropped by signing: %s", dict(self.signing_drops()))
        self._started = False

    async def __aenter__(self) -> SimVehicle:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.stop()

    @property
    def addresses(self) -> list[tuple[str, int]]:
        """Return the bound local (host, port) of every link, in config order."""
        return [ls.link.local_address if ls.link else ("", 0) for ls in self._links]

    def peer_rates_hz(self, link_index: int) -> dict[PeerKey, dict[int, float]]:
        """Return the configured stream rates (msg id -> Hz) of every peer of a link."""
        return {k: p.streams.rates_hz() for k, p in self._links[link_index].peers.items()}

    def candidates(self, link_index: int) -> tuple[PeerKey, ...]:
        """Return the senders of a link that are not peers (yet): they get nothing back."""
        return self._links[link_index].table.candidates

    def link_signing(self, link_index: int) -> SigningState | None:
        """Return the signing state of a link (None: unsigned), e.g. for its clock and counts."""
        return self._links[link_index].signing

    def status(self) -> VehicleStatus:
        """Return the current :class:`VehicleStatus`."""
        snap = self.snapshot()
        ap = self.simulation.autopilot
        return VehicleStatus(
            snap.t_s,
            ap.mode.value,
            bool(ap.armed),
            (float(snap.pos_ned_m[0]), float(snap.pos_ned_m[1]), float(snap.pos_ned_m[2])),
            tuple((ls.name, len(ls.peers), ls.tx_rate_hz) for ls in self._links),
            tuple((ls.name, dict(ls.rates_hz)) for ls in self._links),
            self.signing_drops(),
        )

    def signing_drops(self) -> tuple[tuple[str, int], ...]:
        """Return the frames dropped by signing so far, by reason (reasons that occurred)."""
        return tuple((str(c), self.stats.drops[c]) for c in DROP_CHECKS if self.stats.drops[c])

    async def _run(self) -> None:
        try:
            async with asyncio.TaskGroup() as tg:
                tg.create_task(self._pace(), name="sim-pace")
                tg.create_task(self._housekeeping(), name="sim-housekeeping")
        except Exception as exc:
            # A bug in the simulation must not pass in silence: log it and stop pacing (the
            # links stay open, heartbeats stop, so clients see the vehicle go away).
            inner: BaseException = exc
            while isinstance(inner, BaseExceptionGroup) and inner.exceptions:
                inner = inner.exceptions[0]
            _LOG.error("sim vehicle stopped: %r", inner, exc_info=inner)
            self.failure = inner

    # ------------------------------------------------------------------ time

    async def _pace(self) -> None:
        loop = asyncio.get_running_loop()
        self._wall0, self._sim0 = loop.time(), self.simulation.t_s
        self._send_heartbeats()
        unpaced = math.isinf(self.config.speed)
        while True:
            await asyncio.sleep(0.0 if unpaced else self.config.tick_s)
            now = loop.time()
            stall_s = self.config.lockstep_stall_s
            if self.config.lockstep and (
                not self.config.lockstep_free_run or now - self._last_lockstep_wall_s < stall_s
            ):
                self._held = True
                continue
            if self._held:  # leaving lockstep: resume free running from here, no jump
                self._held = False
                self._wall0, self._sim0 = now, self.simulation.t_s
            if unpaced:
                target = self.simulation.t_s + 0.02
            else:
                target = self._sim0 + (now - self._wall0) * self.config.speed
                if target - self.simulation.t_s > 0.5:  # cannot keep up: drop the backlog
                    if not self._behind_warned:
                        _LOG.warning("simulation cannot keep up with speed %.1f", self.config.speed)
                        self._behind_warned = True
                    self._wall0, self._sim0 = now, self.simulation.t_s
                    target = self.simulation.t_s + self.config.tick_s * self.config.speed
            self.advance_to(target)

    def advance_to(self, target_t_s: float) -> None:
        """Step the physics up to ``target_t_s`` (s), sending telemetry when it falls due."""
        sim = self.simulation
        dt = float(sim.physics_dt_s)
        while True:
            n_max = int((target_t_s - sim.t_s) / dt + 1e-6)
            if n_max <= 0:
                return
            next_due = min(
                (p.streams.next_due_s() for ls in self._links for p in ls.peers.values()),
                default=math.inf,
            )
            if math.isfinite(next_due):
                n = min(n_max, max(1, math.ceil((next_due - sim.t_s) / dt - 1e-6)))
            else:
                n = n_max  # nobody listening: nothing falls due
            for _ in range(n):
                sim.step()
            self.stats.physics_steps += n
            self._snapshot_cache = None
            self._after_change()
            self._emit_due()

    def _lockstep_setpoint(self, ls: _LinkState) -> None:
        if not self.config.lockstep or ls.index != self.config.lockstep_link:
            return
        self._last_lockstep_wall_s = asyncio.get_running_loop().time()
        self.stats.lockstep_steps += 1
        dt = self.config.lockstep_dt_s
        self.advance_to(self.simulation.t_s + dt)
        # the state the controller answers must be the one at the instant its setpoint will act
        # (the end of this step): streams of the lockstep link falling due during the next step
        # are sent now and re-phased to the step boundary (no dead time in the loop)
        self._emit_due(lead_s=dt - 1e-6, only_link=ls.index)

    # ------------------------------------------------------------------ state -> telemetry

    def snapshot(self) -> VehicleSnapshot:
        """Return the telemetry view of the simulation now (cached until the next step)."""
        if self._snapshot_cache is None:
            self._snapshot_cache = self._build_snapshot()
        return self._snapshot_cache

    def _build_snapshot(self) -> VehicleSnapshot:
        sim = self.simulation
        ap = sim.autopilot
        x = np.asarray(sim.state, dtype=float)
        euler = x[6:9]
        rates = body_rates_from_euler_rates(euler, x[9:12])
        q = quat_from_euler(float(euler[0]), float(euler[1]), float(euler[2]))
        att = _attitude_target_fields(ap)
        pos = _position_target_fields(ap)
        batt = _battery_fields(sim)
        failsafe = getattr(ap, "failsafe", None)
        status = 5 if failsafe else (4 if ap.armed else 3)
        return VehicleSnapshot(
            t_s=float(sim.t_s),
            pos_ned_m=x[0:3].copy(),
            vel_ned_m_s=x[3:6].copy(),
            acc_ned_m_s2=np.asarray(sim.acc_ned_m_s2, dtype=float),
            q_wxyz=q,
            euler_rad=euler.copy(),
            rates_frd_rad_s=rates,
            armed=bool(ap.armed),
            custom_mode=int(ap.mode.px4_custom_mode),
            landed_state=int(ap.landed_state),
            system_status=status,
            prearm_ok=_prearm_ok(ap, euler) and (
                ap.mode is not FlightMode.AUTO_MISSION or self.navigator.mission_available()),
            geofence_present=self.navigator.geofence_present,
            geofence_breached=self.navigator.fence.breached,
            battery_voltage_v=batt[0],
            battery_current_a=batt[1],
            battery_remaining=batt[2],
            battery_consumed_mah=batt[3],
            att_target_type_mask=att[0],
            att_target_q_wxyz=att[1],
            att_target_rates_frd_rad_s=att[2],
            att_target_thrust_norm=att[3],
            pos_target_type_mask=pos[0],
            pos_target_pos_ned_m=pos[1],
            pos_target_vel_ned_m_s=pos[2],
            pos_target_acc_ned_m_s2=pos[3],
            pos_target_yaw_rad=pos[4],
            pos_target_yaw_rate_rad_s=pos[5],
            home_ned_m=np.asarray(ap.home_ned_m or (0.0, 0.0, 0.0), dtype=float),
        )

    def _after_change(self) -> None:
        """Send a HEARTBEAT at once when the armed state or the mode changed (MAVSDK needs it).

        A new failsafe is also announced with a STATUSTEXT, as PX4 does.
        """
        ap = self.simulation.autopilot
        key = (bool(ap.armed), int(ap.mode.px4_custom_mode))
        if key != self._last_hb_key:
            self._last_hb_key = key
            self._snapshot_cache = None
            self._send_heartbeats()
        failsafe = ap.failsafe
        if failsafe != self._last_failsafe:
            self._last_failsafe = failsafe
            if failsafe is not None:
                _LOG.warning("failsafe at t=%.3f s: %s -> %s", ap.t_s, failsafe, ap.mode.value)
                self._broadcast(self._encoder.statustext(
                    mavlink.MAV_SEVERITY_WARNING, f"Failsafe: {failsafe}, {ap.mode.value}"
                ))
        for severity, text in self.navigator.pop_events():
            self._broadcast(self._encoder.statustext(severity, text))
        self._mission_sends(self._mission_link.tick(
            float(self.simulation.t_s), (ls.index for ls in self._links if ls.peers)))

    def _mission_sends(self, sends: list[Send]) -> None:
        for index, peer, msg in sends:
            ls = self._links[index]
            for p in ([peer] if peer is not None else list(ls.peers.values())):
                self._send(ls, p, msg)

    def _send_heartbeats(self) -> None:
        msg = self._encoder.heartbeat(self.snapshot())
        for ls in self._links:
            for peer in ls.peers.values():
                self._send(ls, peer, msg)

    def _emit_due(self, lead_s: float = 0.0, only_link: int | None = None) -> None:
        t = float(self.simulation.t_s)
        cache: dict[int, Any] = {}
        unix_usec = int(time.time() * 1e6)
        for ls in self._links:
            if only_link is not None and ls.index != only_link:
                continue
            for peer in ls.peers.values():
                for msg_id in peer.streams.due(t, lead_s):
                    msg = cache.get(msg_id)
                    if msg is None:
                        msg = self._encoder.encode(msg_id, self.snapshot(), unix_usec)
                        cache[msg_id] = msg
                    if msg is not None:
                        self._send(ls, peer, msg)

    # ------------------------------------------------------------------ sending

    def _send(self, ls: _LinkState, peer: Peer, msg: Any) -> None:
        try:
            data = bytes(msg.pack(peer.mav))
        except Exception:  # a struct error here is a bug in an encoder: log, keep flying
            _LOG.exception("cannot pack %s", msg.get_type())
            return
        peer.mav.seq = (peer.mav.seq + 1) % 256
        self.stats.tx[msg.get_type()] += 1
        ls.tx_msgs += 1
        ls.tx_by_type[msg.get_type()] += 1
        link = ls.link
        if link is None:
            return
        if not ls.tx_imp.config.active:
            link.send(peer.key, data)
            return
        loop = asyncio.get_running_loop()
        for delay in ls.tx_imp.delays(loop.time() - ls.opened_wall_s):
            if delay <= 0.0:
                link.send(peer.key, data)
            else:
                self._later(delay, link.send, peer.key, data)

    def _later(self, delay_s: float, fn: Callable[..., None], *args: Any) -> None:
        loop = asyncio.get_running_loop()
        holder: list[asyncio.TimerHandle] = []

        def run() -> None:
            self._timers.discard(holder[0])
            fn(*args)

        handle = loop.call_later(delay_s, run)
        holder.append(handle)
        self._timers.add(handle)

    def _broadcast(self, msg: Any) -> None:
        for ls in self._links:
            for peer in ls.peers.values():
                self._send(ls, peer, msg)

    # ------------------------------------------------------------------ receiving

    def _packer(self, signing: SigningState | None) -> Any:
        """Return a pymavlink MAVLink that packs (and signs) as this autopilot, for one peer."""
        mav = mavlink.MAVLink(None, srcSystem=self.config.sysid, srcComponent=self.config.compid)
        if signing is not None:
            signing.attach(mav)
        return mav

    def _peer_gone(self, ls: _LinkState, key: PeerKey) -> None:
        ls.table.forget(key)

    def inject(self, link_index: int, peer: PeerKey, data: bytes) -> None:
        """Process ``data`` as if ``peer`` had sent it on link ``link_index`` (tests, fuzzing).

        The same path as bytes from the socket, impairments included.
        """
        self._on_receive(self._links[link_index], peer, data)

    def _on_receive(self, ls: _LinkState, key: PeerKey, data: bytes) -> None:
        if not ls.rx_imp.config.active:
            self._process(ls, key, data)
            return
        loop = asyncio.get_running_loop()
        delays = ls.rx_imp.delays(loop.time() - ls.opened_wall_s)
        if not delays:
            self.stats.drops["rx_impairment"] += 1
        for delay in delays:
            if delay <= 0.0:
                self._process(ls, key, data)
            else:
                self._later(delay, self._process, ls, key, data)

    def _process(self, ls: _LinkState, key: PeerKey, data: bytes) -> None:
        table = ls.table
        peer = table.sender(key)
        now = asyncio.get_running_loop().time()
        if not peer.admitted:
            peer.last_rx_wall_s = now
        # checked one by one as handled: a SETUP_SIGNING's key applies to the very next frame
        for msg, check in peer.reader.read(data, datagram=key[0] != "tcp"):
            if not peer.admitted:
                if not table.admits(check):
                    self._drop("not_a_peer", msg.get_type())
                    continue
                table.admit(peer)
            peer.last_rx_wall_s = now
            try:
                self._handle(ls, peer, msg, check)
            except Exception:
                _LOG.exception("link %s: handling %s failed", ls.name, msg.get_type())
                self.stats.drops["handler_error"] += 1

    def _drop(self, reason: str, detail: str = "") -> None:
        self.stats.drops[reason] += 1
        _LOG.debug("dropped (%s) %s", reason, detail)

    def _targets_me(self, target_system: int, target_component: int) -> bool:
        return target_system in (0, self.config.sysid) and target_component in (
            0,
            self.config.compid,
        )

    def _handle(self, ls: _LinkState, peer: Peer, msg: Any, check: Check | None) -> None:
        mtype = msg.get_type()
        peer.client_sysid, peer.client_compid = msg.get_srcSystem(), msg.get_srcComponent()
        self.stats.rx[mtype] += 1
        if mtype == "SETUP_SIGNING":
            self._on_setup_signing(ls, peer, msg, check)
            return
        handler = self._HANDLERS.get(mtype)
        if handler is not None:
            handler(self, ls, peer, msg)

    def _on_setup_signing(self, ls: _LinkState, peer: Peer, msg: Any, check: Check | None) -> None:
        """Install the key of a SETUP_SIGNING whose own signature verified (as PX4 does)."""
        if ls.signing is None or check is not Check.SIGNED:
            self._drop("untrusted_setup_signing", f"from {peer.key} on link {ls.name}")
            return
        if not self._targets_me(msg.target_system, msg.target_component):
            self._drop("wrong_target", "SETUP_SIGNING")
            return
        key = bytes(msg.secret_key)
        timestamp = int(msg.initial_timestamp)
        if key == bytes(32) and timestamp == 0:
            # PX4 lets a signed blank key switch signing off; a strict link here stays strict
            self._drop("setup_signing_refused", f"blank key from {peer.key}: signing stays on")
            return
        for other in self._links:  # one key for the vehicle, as PX4 keeps one for its links
            if other.signing is not None:
                other.signing.install_key(key, timestamp)
        _LOG.info("link %s: signing key replaced by SETUP_SIGNING from %s", ls.name, peer.key)

    # ------------------------------------------------------------------ commands

    def _ack(self, ls: _LinkState, peer: Peer, command: int, result: int) -> None:
        self.stats.acks[(command, result)] += 1
        msg = self._encoder.mav.command_ack_encode(
            command, result, 0, 0, peer.client_sysid, peer.client_compid
        )
        self._send(ls, peer, msg)

    def _on_command_long(self, ls: _LinkState, peer: Peer, msg: Any) -> None:
        if not self._targets_me(msg.target_system, msg.target_component):
            self._drop("wrong_target", f"COMMAND_LONG {msg.command} for {msg.target_system}")
            return
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        self._command(ls, peer, int(msg.command), p)

    def _on_command_int(self, ls: _LinkState, peer: Peer, msg: Any) -> None:
        if not self._targets_me(msg.target_system, msg.target_component):
            self._drop("wrong_target", f"COMMAND_INT {msg.command}")
            return
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x * 1e-7, msg.y * 1e-7, msg.z)
        self._command(ls, peer, int(msg.command), p)

    def _command(self, ls: _LinkState, peer: Peer, command: int, p: tuple[float, ...]) -> None:
        result, follow = self.command_result(command, p, peer)
        self._ack(ls, peer, command, result)
        for m in follow:
            self._send(ls, peer, m)
        self._after_change()

    def command_result(
        self, command: int, p: tuple[float, ...], peer: Peer | None = None
    ) -> tuple[int, list[Any]]:
        """Run one MAV_CMD (params p1..p7); return (MAV_RESULT, messages to send after the ACK)."""
        sim = self.simulation
        ap = sim.autopilot
        t = float(sim.t_s)
        if command == CMD_COMPONENT_ARM_DISARM:
            if not math.isfinite(p[0]) or round(p[0]) not in (0, 1):
                return DENIED, []
            force = math.isfinite(p[1]) and round(p[1]) == FORCE_MAGIC
            if round(p[0]) == 0:
                return _transition(ap.disarm(t, force=force)), []
            return _transition(ap.arm(t, force=force)), []
        if command == CMD_DO_SET_MODE:
            return self._set_mode(t, p), []
        if command == CMD_NAV_TAKEOFF:
            alt = p[6] - self.config.home.alt_m if math.isfinite(p[6]) else None
            if alt is not None and not 0.1 <= alt <= 500.0:
                return DENIED, []
            return _transition(ap.takeoff(t, alt)), []
        if command == CMD_NAV_LAND:
            return _transition(ap.land(t)), []
        if command == CMD_NAV_RETURN_TO_LAUNCH:
            return _transition(ap.return_to_launch(t)), []
        if command == CMD_SET_MESSAGE_INTERVAL:
            if peer is None or not _finite(p[0], p[1]):
                return DENIED, []
            ok = peer.streams.set_interval_us(round(p[0]), float(p[1]), t)
            return (ACCEPTED if ok else FAILED), []
        if command == CMD_REQUEST_MESSAGE:
            if not math.isfinite(p[0]):
                return DENIED, []
            msg_id = round(p[0])
            if msg_id == _MESSAGE_INTERVAL_ID and peer is not None and math.isfinite(p[1]):
                rate = peer.streams.rate_hz(int(p[1]))
                iv = int(1e6 / rate) if rate > 0 else -1
                return ACCEPTED, [self._encoder.mav.message_interval_encode(int(p[1]), iv)]
            m = self._encoder.encode(msg_id, self.snapshot(), int(time.time() * 1e6))
            return (ACCEPTED, [m]) if m is not None else (DENIED, [])
        if command == CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            return ACCEPTED, [self._encoder.autopilot_version()]
        if command == CMD_DO_SET_MISSION_CURRENT:
            ok = math.isfinite(p[0]) and self.missions.set_current(round(p[0]))
            return (ACCEPTED if ok else FAILED), []
        if command == CMD_MISSION_START:
            # PX4: start the mission (from param1 if given) by switching to AUTO.MISSION
            if math.isfinite(p[0]) and p[0] >= 0 and round(p[0]) < self.missions.count(
                    MissionType.MISSION):
                self.missions.set_current(round(p[0]))
            return _transition(ap.set_mode(t, FlightMode.AUTO_MISSION)), []
        return UNSUPPORTED, []

    def _set_mode(self, t: float, p: tuple[float, ...]) -> int:
        if not _finite(p[0], p[1], p[2]):
            return DENIED
        base = round(p[0])
        if not base & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return TEMPORARILY_REJECTED  # base-mode-only switching needs RC modes we do not have
        mode = _mode_from_px4(round(p[1]), round(p[2]))
        if mode is None:
            return TEMPORARILY_REJECTED  # PX4 rejects modes it cannot enter (no RC, no mission)
        return _transition(self.simulation.autopilot.set_mode(t, mode))

    # ------------------------------------------------------------------ setpoints

    def _setpoint_target_ok(self, msg: Any) -> bool:
        if self._targets_me(msg.target_system, msg.target_component):
            return True
        self._drop("wrong_target", msg.get_type())
        return False

    def _on_set_attitude_target(self, ls: _LinkState, peer: Peer, msg: Any) -> None:
        if not self._setpoint_target_ok(msg):
            return
        mask = int(msg.type_mask)
        q = np.asarray(msg.q, dtype=float)
        rates = np.array([msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate], dtype=float)
        thrust = float(msg.thrust)
        used = []
        if not mask & 128:
            used += list(q)
        used += [rates[i] for i in range(3) if not mask & (1 << i)]
        if not mask & 64:
            used.append(thrust)
        if not _finite(*used):
            self._drop("non_finite", "SET_ATTITUDE_TARGET")
            return
        if not mask & 128 and not 0.5 < float(np.linalg.norm(q)) < 1.5:
            self._drop("rejected_setpoint", "SET_ATTITUDE_TARGET q is not a unit quaternion")
            return
        rates = np.where([bool(mask & (1 << i)) for i in range(3)], 0.0, rates)
        try:
            self.simulation.autopilot.set_attitude_target(
                float(self.simulation.t_s), q, rates, thrust, mask
            )
        except (InputError, ValueError) as exc:
            self._drop("rejected_setpoint", str(exc))
            return
        self._lockstep_setpoint(ls)

    def _on_set_position_target_local_ned(self, ls: _LinkState, peer: Peer, msg: Any) -> None:
        if not self._setpoint_target_ok(msg):
            return
        mask = int(msg.type_mask)
        if int(msg.coordinate_frame) != _FRAME_LOCAL_NED or mask & 512:
            self._drop("rejected_setpoint", "SET_POSITION_TARGET_LOCAL_NED frame/force")
            return
        groups = (
            np.array([msg.x, msg.y, msg.z], dtype=float),
            np.array([msg.vx, msg.vy, msg.vz], dtype=float),
            np.array([msg.afx, msg.afy, msg.afz], dtype=float),
        )
        vecs: list[np.ndarray | None] = []
        for gi, g in enumerate(groups):
            bits = (mask >> (3 * gi)) & 0b111
            if bits == 0b111:
                vecs.append(None)
            elif bits == 0:
                if not _finite(*g):
                    self._drop("non_finite", "SET_POSITION_TARGET_LOCAL_NED")
                    return
                vecs.append(g)
            else:  # per-axis masks (e.g. xy position + z velocity) are not modelled
                self._drop("rejected_setpoint", f"SET_POSITION_TARGET_LOCAL_NED mask {mask:#x}")
                return
        yaw = None if mask & 1024 else float(msg.yaw)
        yaw_rate = None if mask & 2048 else float(msg.yaw_rate)
        if not _finite(*(v for v in (yaw, yaw_rate) if v is not None)):
            self._drop("non_finite", "SET_POSITION_TARGET_LOCAL_NED yaw")
            return
        if all(v is None for v in vecs) and yaw is None and yaw_rate is None:
            self._drop("rejected_setpoint", "SET_POSITION_TARGET_LOCAL_NED ignores everything")
            return
        try:
            self.simulation.autopilot.set_position_target_ned(
                float(self.simulation.t_s), vecs[0], vecs[1], vecs[2], yaw, yaw_rate
            )
        except (InputError, ValueError) as exc:
            self._drop("rejected_setpoint", str(exc))
            return
        self._lockstep_setpoint(ls)

    def _on_set_actuator_control_target(self, ls: _LinkState, peer: Peer, msg: Any) -> None:
        if not self._setpoint_target_ok(msg):
            return
        if int(msg.group_mlx) != 0:
            self._drop("rejected_setpoint", f"SET_ACTUATOR_CONTROL_TARGET group {msg.group_mlx}")
            return
        c = np.asarray(msg.controls[:4], dtype=float)
        if not _finite(*c):
            self._drop("non_finite", "SET_ACTUATOR_CONTROL_TARGET")
            return
        if np.any(np.abs(c[:3]) > 1.0) or not 0.0 <= c[3] <= 1.0:
            self._drop("rejected_setpoint", "SET_ACTUATOR_CONTROL_TARGET controls out of range")
            return
        # PX4 group 0 order [roll, pitch, yaw, thrust], normalised: U = control x full scale
        u = np.array([c[3] * TORQUE_FULL_SCALE[0], c[0] * TORQUE_FULL_SCALE[1],
                      c[1] * TORQUE_FULL_SCALE[2], c[2] * TORQUE_FULL_SCALE[3]])
        try:
            self.simulation.autopilot.set_actuator_target(float(self.simulation.t_s), u)
        except (InputError, ValueError) as exc:
            self._drop("rejected_setpoint", str(exc))
            return
        self._lockstep_setpoint(ls)

    # ------------------------------------------------------------------ small protocols

    def _on_timesync(self, ls: _LinkState, peer: Peer, msg: Any) -> None:
        if int(msg.tc1) == 0:  # a request: answer with our (simulation) clock in ns
            now_ns = max(1, int(self.simulation.t_s * 1e9))  # tc1 = 0 would read as a request
            self._send(ls, peer, self._encoder.mav.timesync_encode(now_ns, int(msg.ts1)))

    def _on_ping(self, ls: _LinkState, peer: Peer, msg: Any) -> None:
        if int(msg.target_system) == 0:
            reply = self._encoder.mav.ping_encode(
                int(msg.time_usec), int(msg.seq), msg.get_srcSystem(), msg.get_srcComponent()
            )
            self._send(ls, peer, reply)

    def _on_mission(self, ls: _LinkState, peer: Peer, msg: Any) -> None:
        sends = self._mission_link.handle(float(self.simulation.t_s), ls.index, peer, msg)
        if sends is None:
            self._drop("wrong_target", msg.get_type())
            return
        self._mission_sends(sends)
        self._after_change()

    def _on_set_mode(self, ls: _LinkState, peer: Peer, msg: Any) -> None:
        # PX4 turns SET_MODE into MAV_CMD_DO_SET_MODE (and acknowledges that command)
        if int(msg.target_system) != self.config.sysid:
            self._drop("wrong_target", "SET_MODE")
            return
        c = int(msg.custom_mode)
        self._command(ls, peer, CMD_DO_SET_MODE,
                      (float(msg.base_mode), float((c >> 16) & 0xFF), float((c >> 24) & 0xFF),
                       math.nan, math.nan, math.nan, math.nan))

    def _on_file_transfer_protocol(self, ls: _LinkState, peer: Peer, msg: Any) -> None:
        if int(msg.target_system) not in (0, self.config.sysid):
            self._drop("wrong_target", "FILE_TRANSFER_PROTOCOL")
            return
        answer = ftp.reply(bytes(msg.payload))
        if answer is not None:
            self._send(ls, peer, self._encoder.mav.file_transfer_protocol_encode(
                0, peer.client_sysid, peer.client_compid, list(answer)))

    def _hash_value(self) -> Any:
        # PX4: the hash as uint32 bytes in param_value, index -1 (65535 on the uint16 wire)
        return self._encoder.mav.param_value_encode(
            HASH_PARAM.encode("ascii"), hash_wire(self.params.hash_check()),
            int(ParamType.UINT32), self.params.count, 65535)

    def _param_value(self, name: str) -> Any:
        ptype = self.params.type_of(name)
        return self._encoder.mav.param_value_encode(
            name.encode("ascii"), encode_wire(self.params.get(name), ptype), int(ptype),
            self.params.count, self.params.index(name),
        )

    def _on_param_request_list(self, ls: _LinkState, peer: Peer, msg: Any) -> None:
        if not self._targets_me(msg.target_system, msg.target_component):
            self._drop("wrong_target", "PARAM_REQUEST_LIST")
            return
        self._send(ls, peer, self._hash_value())  # PX4 sends the cache hash first
        for name in self.params.names:
            self._send(ls, peer, self._param_value(name))

    def _on_param_request_read(self, ls: _LinkState, peer: Peer, msg: Any) -> None:
        if not self._targets_me(msg.target_system, msg.target_component):
            self._drop("wrong_target", "PARAM_REQUEST_READ")
            return
        index = int(msg.param_index)
        name = self.params.name_at(index) if index >= 0 else _param_id(msg.param_id)
        if index < 0 and name == HASH_PARAM:
            self._send(ls, peer, self._hash_value())
            return
        if name is None or name not in self.params:
            self._drop("unknown_param", str(name))
            return
        self._send(ls, peer, self._param_value(name))

    def _on_param_set(self, ls: _LinkState, peer: Peer, msg: Any) -> None:
        if not self._targets_me(msg.target_system, msg.target_component):
            self._drop("wrong_target", "PARAM_SET")
            return
        name = _param_id(msg.param_id)
        if name == HASH_PARAM:
            return  # a ground station's "cache is current": PX4 stops a list, answers nothing
        if name not in self.params:
            self._drop("unknown_param", name)
            return
        ptype = self.params.type_of(name)
        sent_type = int(msg.param_type)
        wire_type = ParamType(sent_type) if sent_type in (6, 9) else ptype
        value = decode_wire(float(msg.param_value), wire_type)
        if not self.params.set(name, value):
            _LOG.info("PARAM_SET %s=%r refused", name, value)
        self._broadcast(self._param_value(name))  # PX4 answers with the value now in force

    # ------------------------------------------------------------------ parameters

    def _initial_params(self) -> dict[str, float | int]:
        values: dict[str, float | int] = {}
        ap = self.simulation.autopilot
        values.update(ap.params.as_dict())
        values.update(self.navigator.params.as_dict())
        values["MAV_SYS_ID"] = self.config.sysid
        values["MAV_COMP_ID"] = self.config.compid
        values["SYS_AUTOSTART"] = 10016  # PX4 SITL's generic quadrotor airframe id
        hover = _hover_thrust(self.simulation)
        if hover is not None:
            values["SIM_HOVER_THR"] = hover
        return values

    def _param_changed(self, name: str, value: float | int) -> None:
        if name in self.navigator.params.as_dict():
            self.navigator.set_param(name, value)
        else:
            _apply_autopilot_param(self.simulation.autopilot, name, value)

    # ------------------------------------------------------------------ housekeeping

    async def _housekeeping(self) -> None:
        loop = asyncio.get_running_loop()
        while True:
            await asyncio.sleep(1.0)
            now = loop.time()
            for ls in self._links:
                ls.tx_rate_hz = float(ls.tx_msgs - ls._tx_msgs_prev)
                ls._tx_msgs_prev = ls.tx_msgs
                sent = ls.tx_by_type - ls._tx_by_type_prev
                ls.rates_hz = {k: float(v) for k, v in sent.items()}
                ls._tx_by_type_prev = Counter(ls.tx_by_type)
                ls.table.expire(now, self.config.peer_timeout_s)

    _HANDLERS: Final[dict[str, Callable[[SimVehicle, _LinkState, Peer, Any], None]]] = {
        "COMMAND_LONG": _on_command_long,
        "COMMAND_INT": _on_command_int,
        "SET_ATTITUDE_TARGET": _on_set_attitude_target,
        "SET_POSITION_TARGET_LOCAL_NED": _on_set_position_target_local_ned,
        "SET_ACTUATOR_CONTROL_TARGET": _on_set_actuator_control_target,
        "TIMESYNC": _on_timesync,
        "PING": _on_ping,
        "PARAM_REQUEST_LIST": _on_param_request_list,
        "PARAM_REQUEST_READ": _on_param_request_read,
        "PARAM_SET": _on_param_set,
        "SET_MODE": _on_set_mode,
        "FILE_TRANSFER_PROTOCOL": _on_file_transfer_protocol,
        **dict.fromkeys(MissionLink.MESSAGES, _on_mission),
    }


# ---------------------------------------------------------------------- autopilot adapters
# The only place that knows the shape of ``sim_bridge.autopilot`` / ``sim_bridge.sim`` objects.


def _mode_from_px4(main: int, sub: int) -> FlightMode | None:
    try:
        return FlightMode.from_px4(main, sub)
    except (ValueError, KeyError, InputError):
        return None


def _prearm_ok(ap: Autopilot, euler_rad: np.ndarray) -> bool:
    """Return True if ``Autopilot.arm`` would accept now (the PREARM_CHECK health bit)."""
    if ap.armed:
        return True
    if ap.mode in (FlightMode.AUTO_LAND, FlightMode.AUTO_RTL):
        return False
    if ap.mode is FlightMode.OFFBOARD and not ap.offboard_stream_ok:
        return False
    return math.cos(float(euler_rad[0])) * math.cos(float(euler_rad[1])) >= 0.5


def _hover_thrust(sim: Simulation) -> float | None:
    """Return the nominal airframe's hover thrust (0..1) as the autopilot's allocation sees it."""
    alloc = getattr(sim.autopilot, "allocation", None)
    return None if alloc is None else float(alloc.hover_thrust_norm)


def _battery_fields(sim: Simulation) -> tuple[float, float, float, float]:
    """Return (voltage V, current A or NaN, remaining 0..1, consumed mAh) of the battery model."""
    b = sim.scenario.battery
    remaining = float(sim.battery_remaining)
    consumed = 0.0 if b is None else (float(b.initial_soc) - remaining) * float(b.capacity_mah)
    return (float(sim.battery_voltage_v), float(sim.battery_current_a), remaining, consumed)


def _attitude_target_fields(ap: Autopilot) -> tuple[int, np.ndarray, np.ndarray, float]:
    a = ap.attitude_target
    return (
        int(a.type_mask),
        np.asarray(a.q_wxyz, dtype=float),
        np.asarray(a.body_rates_frd_rad_s, dtype=float),
        float(a.thrust_norm),
    )


#: POSITION_TARGET_TYPEMASK: everything ignored.
_POS_IGNORE_ALL: Final = 0x0FFF & ~0x0200


def _position_target_fields(
    ap: Autopilot,
) -> tuple[int, np.ndarray, np.ndarray, np.ndarray, float, float]:
    nan3 = np.full(3, math.nan)
    t = ap.position_target
    if t is None:
        return (_POS_IGNORE_ALL, nan3, nan3, nan3, math.nan, math.nan)
    mask = 0
    vecs = []
    for gi, v in enumerate((t.pos_ned_m, t.vel_ned_m_s, t.acc_ned_m_s2)):
        if v is None:
            mask |= 0b111 << (3 * gi)
            vecs.append(nan3)
        else:
            vecs.append(np.asarray(v, dtype=float))
    yaw = math.nan if t.yaw_rad is None else float(t.yaw_rad)
    yaw_rate = math.nan if t.yaw_rate_rad_s is None else float(t.yaw_rate_rad_s)
    if t.yaw_rad is None:
        mask |= 1024
    if t.yaw_rate_rad_s is None:
        mask |= 2048
    return (mask, vecs[0], vecs[1], vecs[2], yaw, yaw_rate)


def _apply_autopilot_param(ap: Autopilot, name: str, value: float | int) -> None:
    """Apply a PARAM_SET to the autopilot (ConfigError if out of range: the store rolls back)."""
    ap.set_param(name, value)


__all__ = [
    "DEFAULT_LINKS",
    "LinkConfig",
    "SimVehicle",
    "VehicleConfig",
    "VehicleStats",
    "VehicleStatus",
]
