"""Loopback soak: a flying controller/vehicle pair under a flood of fuzzed frames.

:func:`run_soak` starts the built-in simulator (``sim_bridge.mavlink.vehicle.SimVehicle``, hovering
in AUTO.LOITER), connects a ``pmpc_offboard.link`` client over loopback UDP, engages OFFBOARD
with a small position-hold controller at 50 Hz (SET_ATTITUDE_TARGET), and meanwhile throws
:mod:`fuzz` datagrams at both ends at ``rate_hz`` (each end gets half):

- at the vehicle's link port: every :data:`fuzz.VEHICLE_KINDS` kind plus DUPLICATE /
  REORDERED copies of the controller's own setpoints (a third party replaying them);
- at the controller's ``udpin`` port: the :data:`fuzz.MALFORMED` kinds only (a *valid* frame
  from another address steals the udpin peer: see tests/reliability/test_fuzz_link.py; the
  valid-but-bad telemetry kinds are fuzzed through ``MavlinkLink.feed`` there).

Every outgoing frame of the controller is checked by the link's ``frame_hook``: a non-finite or
out-of-limit setpoint on the wire is counted (must be 0). With ``signed`` both ends use
MAVLink 2 signing and the fuzzer's unsigned frames and the replays must all be dropped.

Only 127.0.0.1 is used; every port is ephemeral.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pmpc_offboard import frames
from pmpc_offboard.constants import GRAVITY_M_S2
from pmpc_offboard.errors import ConfigError, InputError
from pmpc_offboard.link import codec, message_ids
from pmpc_offboard.link.decoding import AttitudeQuaternion, LocalPosition
from pmpc_offboard.link.px4 import Px4Client
from pmpc_offboard.link.reader import FrameReader
from pmpc_offboard.link.transport import SigningConfig, open_link
from pmpc_offboard.reliability.fuzz import MALFORMED, VEHICLE_KINDS, FrameFuzzer, FrameKind

log = logging.getLogger(__name__)

#: [m] NED hold position of the soak
HOLD_NED_M = (0.0, 0.0, -1.5)
#: [Hz] controller setpoint rate (PX4 offboard streams: 50 Hz)
CONTROL_RATE_HZ = 50.0
#: limits a setpoint on the wire must respect
THRUST_RANGE = (0.0, 1.0)
TILT_MAX_RAD = 0.35
#: demo signing key of the soak (never a real vehicle's key)
SOAK_KEY = bytes(range(32))


@dataclass(frozen=True)
class SoakConfig:
    """What :func:`run_soak` throws and for how long."""

    #: bad datagrams in total (both ends together)
    frames: int = 100_000
    #: [datagrams/s] total fuzz rate (≥ 10 × the 50 Hz setpoint stream: a flood)
    rate_hz: float = 5000.0
    #: [s] flight before the fuzzing starts (OFFBOARD engaged)
    settle_s: float = 1.0
    #: MAVLink 2 signing on both ends (the fuzzer has no key)
    signed: bool = False
    seed: int = 0

    def __post_init__(self) -> None:
        if self.frames < 0:
            raise ConfigError(f"frames must be >= 0, got {self.frames!r}")
        if not (math.isfinite(self.rate_hz) and self.rate_hz >= 10 * CONTROL_RATE_HZ):
            raise ConfigError(f"rate_hz must be >= {10 * CONTROL_RATE_HZ} (a 10x flood), got "
                              f"{self.rate_hz!r}")
        if not (math.isfinite(self.settle_s) and self.settle_s >= 0):
            raise ConfigError(f"settle_s must be >= 0, got {self.settle_s!r}")


@dataclass
class SoakReport:
    """Outcome of a soak (the table of tools/soak.py)."""

    config: SoakConfig
    #: datagrams sent by kind, to the vehicle and to the controller
    fuzzed_vehicle: Counter[str] = field(default_factory=Counter)
    fuzzed_controller: Counter[str] = field(default_factory=Counter)
    #: drops counted by each end, by reason
    vehicle_drops: Counter[str] = field(default_factory=Counter)
    controller_drops: Counter[str] = field(default_factory=Counter)
    #: setpoints the controller sent / refused to send (encoder InputError)
    setpoints_sent: int = 0
    setpoints_refused: int = 0
    #: setpoints seen on the wire that were non-finite / outside the limits (must be 0)
    non_finite_sent: int = 0
    out_of_limit_sent: int = 0
    #: [m] worst and RMS distance from the hold point while fuzzing
    max_error_m: float = math.nan
    rmse_m: float = math.nan
    #: mode and failsafe at the end; the exception that stopped the simulator (None: alive)
    mode_end: str = ""
    failsafe: str | None = None
    vehicle_failure: str | None = None
    #: controller telemetry dropped for lack of room (queue_full / subscriber_full): data lost
    data_lost: int = 0
    #: [s] wall time of the fuzzing phase
    fuzz_wall_s: float = math.nan
    #: SET_ATTITUDE_TARGET frames the vehicle accepted (all senders)
    vehicle_rx_setpoints: int = 0
    #: signed soak: the controller's setpoints that never arrived (lost data; must be 0)
    setpoints_lost: int = 0
    #: signed soak: replayed setpoints the vehicle accepted (must be 0)
    replays_accepted: int = 0
    #: Linux UDP receive-buffer overflows during the soak (datagrams the kernel dropped before
    #: either end could count them: the fuzz rate is above what the event loop drains)
    kernel_rcvbuf_errors: int | None = None

    @property
    def frames_fuzzed(self) -> int:
        """Return the number of bad datagrams sent to both ends."""
        return sum(self.fuzzed_vehicle.values()) + sum(self.fuzzed_controller.values())

    @property
    def survived(self) -> bool:
        """Return True if the pair flew through it: alive, OFFBOARD, no bad setpoint, no loss."""
        return (
            self.vehicle_failure is None
            and self.mode_end == "OFFBOARD"
            and self.failsafe is None
            and self.non_finite_sent == 0
            and self.out_of_limit_sent == 0
            and self.data_lost == 0
            and self.setpoints_lost == 0
            and self.replays_accepted == 0
            and math.isfinite(self.max_error_m)
            and self.max_error_m < 0.5
        )


def udp_rcvbuf_errors() -> int | None:
    """Return Linux's UDP RcvbufErrors counter (None where /proc/net/snmp is not readable)."""
    try:
        with open("/proc/net/snmp", encoding="ascii") as f:
            rows = [line.split() for line in f if line.startswith("Udp:")]
        head, vals = rows[0], rows[1]
        return int(vals[head.index("RcvbufErrors")])
    except (OSError, ValueError, IndexError):
        return None


class _Sink(asyncio.DatagramProtocol):
    """Reads and discards (the fuzzer's socket also receives the vehicle's telemetry)."""

    def datagram_received(self, data: bytes, addr: Any) -> None:
        return None


def _check_outgoing(report: SoakReport, fuzzer: FrameFuzzer, parser: FrameReader) -> Any:
    def hook(direction: str, frame: bytes, t_unix_us: int) -> None:
        if direction != "out":
            return
        for msg, _ in parser.read(frame, datagram=True):
            if msg.get_msgId() != message_ids.SET_ATTITUDE_TARGET:
                continue
            fuzzer.remember(frame)
            vals = [*msg.q, msg.thrust, msg.body_roll_rate, msg.body_pitch_rate,
                    msg.body_yaw_rate]
            if not all(math.isfinite(v) for v in vals):
                report.non_finite_sent += 1
                continue
            q = np.asarray(msg.q, dtype=float)
            roll, pitch, _ = frames.euler_from_quat(q / np.linalg.norm(q))
            if (not THRUST_RANGE[0] <= msg.thrust <= THRUST_RANGE[1]
                    or abs(float(np.linalg.norm(q)) - 1.0) > 1e-3
                    or max(abs(roll), abs(pitch)) > TILT_MAX_RAD + 1e-6):
                report.out_of_limit_sent += 1

    return hook


def hold_setpoint(pos_ned_m: Any, vel_ned_m_s: Any, hover_thrust: float) -> tuple[Any, float]:
    """Return (q_wxyz, thrust_norm) of a PD position hold at :data:`HOLD_NED_M` (yaw 0).

    Small-angle inversion: north error -> pitch down (negative), east error -> roll right; NED
    down error -> less thrust. Tilt clipped to :data:`TILT_MAX_RAD`, thrust to [0.1, 0.9].
    """
    e = np.asarray(HOLD_NED_M) - np.asarray(pos_ned_m, dtype=float)
    v = np.asarray(vel_ned_m_s, dtype=float)
    a = 1.5 * e - 1.8 * v  # [m/s²] desired acceleration, NED
    pitch = float(np.clip(-a[0] / GRAVITY_M_S2, -TILT_MAX_RAD, TILT_MAX_RAD))
    roll = float(np.clip(a[1] / GRAVITY_M_S2, -TILT_MAX_RAD, TILT_MAX_RAD))
    thrust = float(np.clip(hover_thrust * (1.0 - a[2] / GRAVITY_M_S2), 0.1, 0.9))
    return frames.quat_from_euler(roll, pitch, 0.0), thrust


async def run_soak(config: SoakConfig | None = None) -> SoakReport:
    """Fly the pair, fuzz both ends, and return the :class:`SoakReport` (module docstring)."""
    from sim_bridge.core import airframe, rotor_maps
    from sim_bridge.core.simulation import Simulation
    from sim_bridge.mavlink.vehicle import LinkConfig, SimVehicle, VehicleConfig

    cfg = config if config is not None else SoakConfig()
    report = SoakReport(cfg)
    fz_vehicle = FrameFuzzer(cfg.seed, src_system=255, src_component=190)
    fz_ctl = FrameFuzzer(cfg.seed + 1, src_system=1, src_component=1, target_system=255)
    signing = SigningConfig(SOAK_KEY) if cfg.signed else None
    link = await open_link("udpin://127.0.0.1:0", signing=signing, src_system=255,
                           src_component=190)
    # a keyless parser of the controller's own frames: one it cannot parse carries no setpoint
    link.frame_hook = _check_outgoing(report, fz_vehicle,
                                      FrameReader(None, lambda reason: None, "soak-out"))
    assert link.local_address is not None
    ctl_port = int(link.local_address[1])
    sim = Simulation(seed=cfg.seed)
    x0 = np.zeros(airframe.PLANT_NX)
    x0[0:3] = HOLD_NED_M
    x0[12:] = rotor_maps.hover_omega_rad_s(sim.airframe)
    sim.reset(x0, in_air=True)
    hover = rotor_maps.hover_thrust_norm(sim.airframe)
    lc = LinkConfig(f"udpout://127.0.0.1:{ctl_port}", "offboard", "onboard",
                    signing=SigningConfig(SOAK_KEY) if cfg.signed else None)
    client = Px4Client(link)
    loop = asyncio.get_running_loop()
    errors: list[float] = []
    fuzzing = asyncio.Event()
    stop = asyncio.Event()

    async def control() -> None:
        period = 1.0 / CONTROL_RATE_HZ
        nxt = loop.time()
        while not stop.is_set():
            lp = client.get(LocalPosition)
            aq = client.get(AttitudeQuaternion)
            if lp is not None and aq is not None:
                q, thrust = hold_setpoint(lp.pos_ned_m, lp.vel_ned_m_s, hover)
                if fuzzing.is_set():
                    errors.append(float(np.linalg.norm(np.asarray(lp.pos_ned_m)
                                                       - np.asarray(HOLD_NED_M))))
            else:
                q, thrust = frames.quat_from_euler(0.0, 0.0, 0.0), hover
            try:
                msg = codec.attitude_target_msg(q, thrust, time_boot_ms=client.time_boot_ms())
            except InputError:
                report.setpoints_refused += 1
            else:
                if client.send(msg):
                    report.setpoints_sent += 1
            nxt += period
            await asyncio.sleep(max(0.0, nxt - loop.time()))

    async def fuzz(veh_addr: tuple[str, int]) -> None:
        tr_v, _ = await loop.create_datagram_endpoint(_Sink, local_addr=("127.0.0.1", 0))
        tr_c, _ = await loop.create_datagram_endpoint(_Sink, local_addr=("127.0.0.1", 0))
        try:
            n_v = cfg.frames // 2
            n_c = cfg.frames - n_v
            gen_v = fz_vehicle.stream(n_v, (*VEHICLE_KINDS, FrameKind.DUPLICATE,
                                            FrameKind.REORDERED))
            gen_c = fz_ctl.stream(n_c, MALFORMED, telemetry=True)
            burst = max(1, round(cfg.rate_hz / 200.0))  # every 5 ms, half to each end
            t0 = time.monotonic()
            nxt = loop.time()
            done_v = done_c = False
            while not (done_v and done_c):
                for _ in range(burst // 2 or 1):
                    if not done_v:
                        item = next(gen_v, None)
                        if item is None:
                            done_v = True
                        else:
                            report.fuzzed_vehicle[item[0].value] += 1
                            tr_v.sendto(item[1], veh_addr)
                    if not done_c:
                        item = next(gen_c, None)
                        if item is None:
                            done_c = True
                        else:
                            report.fuzzed_controller[item[0].value] += 1
                            tr_c.sendto(item[1], ("127.0.0.1", ctl_port))
                nxt += 0.005
                await asyncio.sleep(max(0.0, nxt - loop.time()))
            report.fuzz_wall_s = time.monotonic() - t0
        finally:
            tr_v.close()
            tr_c.close()

    rcvbuf0 = udp_rcvbuf_errors()
    try:
        async with SimVehicle(VehicleConfig(links=(lc,), seed=cfg.seed), simulation=sim) as veh, \
                asyncio.TaskGroup() as tg:
            rx = tg.create_task(client.run())
            ctl = tg.create_task(control())
            try:
                await client.wait_heartbeat(timeout_s=5.0)
                await client.ensure_streams({message_ids.LOCAL_POSITION_NED: 50.0,
                                             message_ids.ATTITUDE_QUATERNION: 50.0},
                                            timeout_s=5.0)
                await asyncio.sleep(1.2)  # > 1 s of setpoint stream before OFFBOARD
                await client.set_mode_offboard()
                await client.wait_mode("OFFBOARD", timeout_s=2.0)
                await asyncio.sleep(cfg.settle_s)
                fuzzing.set()
                await fuzz(veh.addresses[0])
                await asyncio.sleep(0.3)  # the last frames land
            finally:
                hb = client.heartbeat
                report.mode_end = hb.mode if hb is not None else ""
                report.failsafe = getattr(veh.simulation.autopilot, "failsafe", None)
                report.vehicle_failure = (repr(veh.failure) if veh.failure is not None
                                          else None)
                report.vehicle_drops = Counter(veh.stats.drops)
                report.controller_drops = Counter({str(k): v
                                                   for k, v in link.stats.drops.items()})
                report.vehicle_rx_setpoints = int(veh.stats.rx["SET_ATTITUDE_TARGET"])
                if cfg.signed:  # every fuzzed frame is unsigned: only ours may be accepted
                    extra = report.vehicle_rx_setpoints - report.setpoints_sent
                    report.replays_accepted = max(0, extra)
                    report.setpoints_lost = max(0, -extra)
                report.data_lost = sum(v for k, v in report.controller_drops.items()
                                       if k in ("queue_full", "subscriber_full"))
                stop.set()
                await ctl
                link.close()
                with contextlib.suppress(Exception):
                    await asyncio.wait_for(rx, 2.0)
    finally:
        link.close()
    rcvbuf1 = udp_rcvbuf_errors()
    if rcvbuf0 is not None and rcvbuf1 is not None:
        report.kernel_rcvbuf_errors = rcvbuf1 - rcvbuf0
    if errors:
        e = np.asarray(errors)
        report.max_error_m = float(e.max())
        report.rmse_m = float(np.sqrt(np.mean(e**2)))
    return report


def format_soak(report: SoakReport) -> list[str]:
    """Return the soak's table as text lines."""
    cfg = report.config
    lines = [
        f"soak: {report.frames_fuzzed} bad datagrams at {cfg.rate_hz:.0f}/s "
        f"({report.fuzz_wall_s:.1f} s), signed={cfg.signed}, seed={cfg.seed}",
        f"{'faults injected':28s} {report.frames_fuzzed}",
        f"{'survived':28s} {'yes' if report.survived else 'NO'}",
        f"{'frames fuzzed -> vehicle':28s} {sum(report.fuzzed_vehicle.values())}",
        f"{'frames fuzzed -> controller':28s} {sum(report.fuzzed_controller.values())}",
    ]
    for k, v in sorted(report.fuzzed_vehicle.items()):
        lines.append(f"  vehicle    {k:22s} {v}")
    for k, v in sorted(report.fuzzed_controller.items()):
        lines.append(f"  controller {k:22s} {v}")
    lines.append(f"{'drops by reason (vehicle)':28s} {sum(report.vehicle_drops.values())}")
    for k, v in sorted(report.vehicle_drops.items()):
        lines.append(f"  {k:36s} {v}")
    lines.append(f"{'drops by reason (controller)':28s} {sum(report.controller_drops.values())}")
    for k, v in sorted(report.controller_drops.items()):
        lines.append(f"  {k:36s} {v}")
    lines += [
        f"{'setpoints sent':28s} {report.setpoints_sent}",
        f"{'non-finite setpoints sent':28s} {report.non_finite_sent} (must be 0)",
        f"{'out-of-limit setpoints sent':28s} {report.out_of_limit_sent} (must be 0)",
        f"{'data lost':28s} {report.data_lost + report.setpoints_lost} (must be 0)",
        f"{'replayed setpoints accepted':28s} "
        f"{report.replays_accepted if cfg.signed else 'n/a (unsigned)'}",
        f"{'kernel UDP rcvbuf overflows':28s} {report.kernel_rcvbuf_errors}",
        f"{'hold error max / rms [m]':28s} {report.max_error_m:.3f} / {report.rmse_m:.3f}",
        f"{'mode at end / failsafe':28s} {report.mode_end} / {report.failsafe}",
        f"{'simulator failure':28s} {report.vehicle_failure}",
    ]
    return lines
