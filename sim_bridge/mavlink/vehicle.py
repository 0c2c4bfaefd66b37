"""The simulated vehicle's MAVLink front end: an asyncio service that speaks like PX4 SITL.

:class:`SimVehicle` paces a pure ``core.simulation.Simulation`` and wires its MAVLink jobs: the
links and their peers (``mavlink.link_set``), per-peer telemetry streams (``mavlink.streams``,
encoded by ``mavlink.telemetry`` from ``mavlink.snapshot``), commands with COMMAND_ACK and their
observer (``mavlink.commands``), the parameter protocol with PX4's ``_HASH_CHECK``
(``mavlink.param_protocol``), offboard setpoints (``mavlink.setpoint_intake``), missions, fence
and rally points (``mavlink.mission_link``, kept for the vehicle's lifetime and flown in
AUTO.MISSION by ``core.navigator``), MAVLink FTP refused at once (``mavlink.ftp``), and SET_MODE
taken like MAV_CMD_DO_SET_MODE.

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

Drops
-----
Dropped frames are counted by reason in :attr:`SimVehicle.stats` (``drops``): ``bad_data``,
``bad_crc``, ``bad_length``, ``bad_header``, ``truncated``, ``unknown_message``; signing:
``unsigned``, ``bad_signature``, ``replay``, ``old_timestamp``, ``too_many_streams``;
``not_a_peer`` (accepted unsigned by a strict link's exceptions but from a sender that is not a
peer), ``untrusted_setup_signing``, ``setup_signing_refused``; ``wrong_target``, ``non_finite``,
``rejected_setpoint``, ``unknown_param``, ``rx_impairment``, ``handler_error``.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections.abc import Callable
from typing import Any, Final

from pymavlink.dialects.v20 import common as mavlink

from pmpc_offboard.link.signing import DROP_CHECKS, Check, SigningState
from pmpc_offboard.px4_modes import px4_mode_numbers
from sim_bridge.core.mission_store import MissionStore
from sim_bridge.core.navigator import Navigator
from sim_bridge.core.navigator_params import NavigatorParams
from sim_bridge.core.param_store import ParamStore
from sim_bridge.core.simulation import Simulation
from sim_bridge.mavlink import ftp, param_protocol, setpoint_intake
from sim_bridge.mavlink.commands import CommandEvent, CommandHandler, CommandObserver
from sim_bridge.mavlink.config import DEFAULT_LINKS, LinkConfig, VehicleConfig
from sim_bridge.mavlink.link_set import LinkSet, LinkState
from sim_bridge.mavlink.links import PeerKey
from sim_bridge.mavlink.mission_link import MissionLink, Send
from sim_bridge.mavlink.param_protocol import ParamProtocol
from sim_bridge.mavlink.peers import Peer
from sim_bridge.mavlink.setpoint_intake import SetpointIntake
from sim_bridge.mavlink.snapshot import build_snapshot
from sim_bridge.mavlink.status import VehicleStats, VehicleStatus
from sim_bridge.mavlink.telemetry import TelemetryEncoder, VehicleSnapshot

__all__ = [
    "DEFAULT_LINKS",
    "LinkConfig",
    "SimVehicle",
    "VehicleConfig",
    "VehicleStats",
    "VehicleStatus",
]

_LOG = logging.getLogger(__name__)

_Handler = Callable[["SimVehicle", LinkState, Peer, Any], None]


class SimVehicle:
    """Asyncio MAVLink service around a pure ``Simulation``: ``async with SimVehicle(cfg) as v``.

    ``command_observer`` (also settable as the attribute of that name) sees every command the
    vehicle runs, with its result, and may substitute the result the ACK carries
    (``mavlink.commands.CommandObserver``).
    """

    def __init__(
        self,
        config: VehicleConfig | None = None,
        simulation: Simulation | None = None,
        *,
        command_observer: CommandObserver | None = None,
    ) -> None:
        self.config = config or VehicleConfig()
        self.simulation = simulation if simulation is not None else Simulation()
        self.stats = VehicleStats()
        self.command_observer = command_observer
        cfg = self.config
        self._links = LinkSet(
            cfg.links, seed=cfg.seed, sysid=cfg.sysid, compid=cfg.compid,
            sim_time_s=lambda: float(self.simulation.t_s), stats=self.stats,
            handle=self._handle, drop=self._drop,
        )
        self._encoder = TelemetryEncoder(cfg.sysid, cfg.compid, cfg.home)
        #: mission, fence and rally storage, its executor and the protocol edge
        self.missions = MissionStore()
        self.navigator = Navigator(self.missions, cfg.home.frame, NavigatorParams())
        self.simulation.autopilot.attach_navigator(self.navigator)
        self._mission_link = MissionLink(
            self._encoder.mav, cfg.sysid, cfg.compid, self.missions,
            self.navigator.progress, self._encoder.statustext)
        self._params = ParamProtocol(self.simulation, self.navigator, cfg.sysid, cfg.compid,
                                     self._encoder.mav, self._targets_me, self._drop)
        self._commands = CommandHandler(self.simulation, self.missions, self._encoder,
                                        self.snapshot, cfg.home.alt_m)
        self._setpoints = SetpointIntake(self.simulation, self._targets_me, self._drop)
        self._runner: asyncio.Task[None] | None = None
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

    @property
    def params(self) -> ParamStore:
        """Return the parameter set the parameter protocol serves."""
        return self._params.store

    # ------------------------------------------------------------------ lifecycle

    async def start(self) -> None:
        """Open every link and start the pacing task; raise LinkError if a link cannot open."""
        if self._started:
            raise RuntimeError("SimVehicle already started")
        await self._links.open()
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
        await self._links.close()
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

    def inject(self, link_index: int, peer: PeerKey, data: bytes) -> None:
        """Process ``data`` as if ``peer`` had sent it on link ``link_index`` (tests, fuzzing).

        The same path as bytes from the socket, impairments included.
        """
        self._links.receive(self._links[link_index], peer, data)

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

    async def _housekeeping(self) -> None:
        loop = asyncio.get_running_loop()
        while True:
            await asyncio.sleep(1.0)
            self._links.housekeeping(loop.time(), self.config.peer_timeout_s)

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

    def _lockstep_setpoint(self, ls: LinkState) -> None:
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
            self._snapshot_cache = build_snapshot(self.simulation, self.navigator)
        return self._snapshot_cache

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
                self._links.broadcast(self._encoder.statustext(
                    mavlink.MAV_SEVERITY_WARNING, f"Failsafe: {failsafe}, {ap.mode.value}"
                ))
        for severity, text in self.navigator.pop_events():
            self._links.broadcast(self._encoder.statustext(severity, text))
        self._mission_sends(self._mission_link.tick(
            float(self.simulation.t_s), (ls.index for ls in self._links if ls.peers)))

    def _mission_sends(self, sends: list[Send]) -> None:
        for index, peer, msg in sends:
            ls = self._links[index]
            if peer is not None:
                self._links.send(ls, peer, msg)
            else:
                self._links.send_all(ls, msg)

    def _send_heartbeats(self) -> None:
        self._links.broadcast(self._encoder.heartbeat(self.snapshot()))

    def _emit_due(self, lead_s: float = 0.0, only_link: int | None = None) -> None:
        t = float(self.simulation.t_s)
        cache: dict[int, Any] = {}
        unix_usec = int(time.time() * 1e6)  # SYSTEM_TIME only: every other field is simulated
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
                        self._links.send(ls, peer, msg)

    # ------------------------------------------------------------------ receiving

    def _drop(self, reason: str, detail: str = "") -> None:
        self.stats.drops[reason] += 1
        _LOG.debug("dropped (%s) %s", reason, detail)

    def _targets_me(self, target_system: int, target_component: int) -> bool:
        return target_system in (0, self.config.sysid) and target_component in (
            0,
            self.config.compid,
        )

    def _handle(self, ls: LinkState, peer: Peer, msg: Any, check: Check | None) -> None:
        mtype = msg.get_type()
        peer.client_sysid, peer.client_compid = msg.get_srcSystem(), msg.get_srcComponent()
        self.stats.rx[mtype] += 1
        if mtype == "SETUP_SIGNING":
            for_me = self._targets_me(msg.target_system, msg.target_component)
            self._links.setup_signing(ls, peer, msg, check, for_me)
            return
        handler = self._HANDLERS.get(mtype)
        if handler is not None:
            handler(self, ls, peer, msg)

    # ------------------------------------------------------------------ commands

    def _on_command_long(self, ls: LinkState, peer: Peer, msg: Any) -> None:
        if not self._targets_me(msg.target_system, msg.target_component):
            self._drop("wrong_target", f"COMMAND_LONG {msg.command} for {msg.target_system}")
            return
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        self._command(ls, peer, int(msg.command), p)

    def _on_command_int(self, ls: LinkState, peer: Peer, msg: Any) -> None:
        if not self._targets_me(msg.target_system, msg.target_component):
            self._drop("wrong_target", f"COMMAND_INT {msg.command}")
            return
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x * 1e-7, msg.y * 1e-7, msg.z)
        self._command(ls, peer, int(msg.command), p)

    def _on_set_mode(self, ls: LinkState, peer: Peer, msg: Any) -> None:
        # PX4 turns SET_MODE into MAV_CMD_DO_SET_MODE (and acknowledges that command)
        if int(msg.target_system) != self.config.sysid:
            self._drop("wrong_target", "SET_MODE")
            return
        main, sub = px4_mode_numbers(int(msg.custom_mode))
        self._command(ls, peer, mavlink.MAV_CMD_DO_SET_MODE,
                      (float(msg.base_mode), float(main), float(sub),
                       math.nan, math.nan, math.nan, math.nan))

    def _command(self, ls: LinkState, peer: Peer, command: int, p: tuple[float, ...]) -> None:
        sim = self.simulation
        t, armed_before = float(sim.t_s), bool(sim.autopilot.armed)
        result, follow = self._commands.run(command, p, peer)
        observer = self.command_observer
        if observer is not None:
            event = CommandEvent(t, int(command), tuple(float(v) for v in p), int(result),
                                 armed_before, bool(sim.autopilot.armed), ls.index)
            substitute = observer(event)
            if substitute is not None:
                result = int(substitute)
        self.stats.acks[(command, result)] += 1
        self._links.send(ls, peer, self._encoder.mav.command_ack_encode(
            command, result, 0, 0, peer.client_sysid, peer.client_compid))
        for m in follow:
            self._links.send(ls, peer, m)
        self._after_change()

    # ------------------------------------------------------------------ other protocols

    def _on_setpoint(self, ls: LinkState, peer: Peer, msg: Any) -> None:
        if self._setpoints.handle(msg):
            self._lockstep_setpoint(ls)

    def _on_param(self, ls: LinkState, peer: Peer, msg: Any) -> None:
        to_sender, to_all = self._params.handle(msg)
        for m in to_sender:
            self._links.send(ls, peer, m)
        for m in to_all:
            self._links.broadcast(m)

    def _on_timesync(self, ls: LinkState, peer: Peer, msg: Any) -> None:
        if int(msg.tc1) == 0:  # a request: answer with our (simulation) clock in ns
            now_ns = max(1, int(self.simulation.t_s * 1e9))  # tc1 = 0 would read as a request
            self._links.send(ls, peer, self._encoder.mav.timesync_encode(now_ns, int(msg.ts1)))

    def _on_ping(self, ls: LinkState, peer: Peer, msg: Any) -> None:
        if int(msg.target_system) == 0:
            reply = self._encoder.mav.ping_encode(
                int(msg.time_usec), int(msg.seq), msg.get_srcSystem(), msg.get_srcComponent()
            )
            self._links.send(ls, peer, reply)

    def _on_mission(self, ls: LinkState, peer: Peer, msg: Any) -> None:
        sends = self._mission_link.handle(float(self.simulation.t_s), ls.index, peer, msg)
        if sends is None:
            self._drop("wrong_target", msg.get_type())
            return
        self._mission_sends(sends)
        self._after_change()

    def _on_file_transfer_protocol(self, ls: LinkState, peer: Peer, msg: Any) -> None:
        if int(msg.target_system) not in (0, self.config.sysid):
            self._drop("wrong_target", "FILE_TRANSFER_PROTOCOL")
            return
        answer = ftp.reply(bytes(msg.payload))
        if answer is not None:
            self._links.send(ls, peer, self._encoder.mav.file_transfer_protocol_encode(
                0, peer.client_sysid, peer.client_compid, list(answer)))

    _HANDLERS: Final[dict[str, _Handler]] = {
        "COMMAND_LONG": _on_command_long,
        "COMMAND_INT": _on_command_int,
        "SET_MODE": _on_set_mode,
        "TIMESYNC": _on_timesync,
        "PING": _on_ping,
        "FILE_TRANSFER_PROTOCOL": _on_file_transfer_protocol,
        **dict.fromkeys(setpoint_intake.MESSAGES, _on_setpoint),
        **dict.fromkeys(param_protocol.MESSAGES, _on_param),
        **dict.fromkeys(MissionLink.MESSAGES, _on_mission),
    }
