"""Benchmark of the simulated vehicle (``tools/bench_vehicle.py``): CPU use and steps per second.

:func:`run_bench` starts a ``sim_bridge.mavlink.vehicle.SimVehicle`` with two UDP links, each
feeding a counting sink (a blocking socket read in a thread, so a busy event loop cannot make the
sink lose datagrams), and measures the process CPU time over wall time (the sinks' share is small:
they only count). In lockstep the offboard link is the simulator's test client
(``sim_bridge.mavlink.client.MavClient``), which answers each LOCAL_POSITION_NED with one setpoint.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import socket
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

from pmpc_offboard.link import codec
from sim_bridge.mavlink import streams as sid
from sim_bridge.mavlink.client import MavClient
from sim_bridge.mavlink.vehicle import LinkConfig, SimVehicle, VehicleConfig

#: MAV_CMD_SET_MESSAGE_INTERVAL
SET_MESSAGE_INTERVAL = 511
#: Streams raised on both links for the benchmark (Hz): 50–100 Hz telemetry as a controller asks.
BENCH_RATES_HZ = {
    sid.ATTITUDE: 100.0,
    sid.ATTITUDE_QUATERNION: 100.0,
    sid.LOCAL_POSITION_NED: 50.0,
    sid.ODOMETRY: 50.0,
    sid.HIGHRES_IMU: 50.0,
}


@dataclass(frozen=True)
class BenchResult:
    """What one benchmark run measured."""

    mode: str
    wall_s: float
    #: Process CPU time / wall time (1.0 = one core busy).
    cpu_fraction: float
    #: Simulated seconds per wall second achieved.
    sim_speed: float
    #: Physics steps per wall second.
    physics_steps_per_s: float
    #: Lockstep setpoint round trips per wall second (0 outside lockstep).
    lockstep_steps_per_s: float
    #: Datagrams per wall second received by the two clients together.
    telemetry_msgs_per_s: float
    #: Physics steps per second of process CPU time (what a free core would reach).
    physics_steps_per_cpu_s: float

    def line(self) -> str:
        """Return the result as one line of text."""
        return (
            f"{self.mode:<14} cpu {100 * self.cpu_fraction:5.1f} % of a core  "
            f"sim x{self.sim_speed:6.2f}  physics {self.physics_steps_per_s:8.0f} steps/s  "
            f"({self.physics_steps_per_cpu_s:6.0f}/cpu-s)  "
            f"lockstep {self.lockstep_steps_per_s:6.1f} /s  "
            f"telemetry {self.telemetry_msgs_per_s:6.0f} msg/s"
        )


class _Sink:
    """A UDP socket on 127.0.0.1 counting datagrams in a thread; it can also send."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.1)
        self.port = int(self.sock.getsockname()[1])
        self.count = 0
        self.remote: tuple[str, int] | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="bench-sink", daemon=True)

    def _loop(self) -> None:
        while not self._stop.is_set():
            try:
                _, addr = self.sock.recvfrom(65536)
            except (TimeoutError, OSError):
                continue
            self.remote = (str(addr[0]), int(addr[1]))
            self.count += 1

    @contextlib.contextmanager
    def running(self) -> Iterator[_Sink]:
        self._thread.start()
        try:
            yield self
        finally:
            self._stop.set()
            self._thread.join()
            self.sock.close()


def _rate_commands(client: MavClient) -> list[bytes]:
    """Return SET_MESSAGE_INTERVAL commands for :data:`BENCH_RATES_HZ`, packed by ``client``."""
    return [client.pack(codec.command_long(SET_MESSAGE_INTERVAL, (msg_id, 1e6 / hz,
                                                                  *[math.nan] * 5)))
            for msg_id, hz in BENCH_RATES_HZ.items()]


async def run_bench(
    duration_s: float = 5.0, speed: float = 1.0, lockstep: bool = False
) -> BenchResult:
    """Run the vehicle for ``duration_s`` of wall time and return what it cost."""
    sink_a, sink_b = _Sink(), _Sink()
    with sink_a.running(), sink_b.running():
        async with MavClient() as client:
            first = client if lockstep else sink_a
            links = (
                LinkConfig(f"udpout://127.0.0.1:{first.port}", "offboard", "onboard"),
                LinkConfig(f"udpout://127.0.0.1:{sink_b.port}", "gcs", "normal"),
            )
            cfg = VehicleConfig(links=links, speed=speed, lockstep=lockstep)
            async with SimVehicle(cfg) as vehicle:
                for _ in range(200):
                    if first.remote is not None and sink_b.remote is not None:
                        break
                    await asyncio.sleep(0.01)
                for sink in (sink_a, sink_b) if not lockstep else (sink_b,):
                    assert sink.remote is not None
                    for data in _rate_commands(client):
                        sink.sock.sendto(data, sink.remote)
                if lockstep:
                    for data in _rate_commands(client):
                        client.send_bytes(data)
                await asyncio.sleep(0.2)
                sim0, steps0 = vehicle.simulation.t_s, vehicle.stats.physics_steps
                ls0 = vehicle.stats.lockstep_steps
                rx0 = client.rx_datagrams + sink_a.count + sink_b.count
                cpu0, wall0 = time.process_time(), time.perf_counter()
                if lockstep:
                    sp = codec.attitude_target_msg((1.0, 0.0, 0.0, 0.0), 0.0, time_boot_ms=0)
                    end = wall0 + duration_s
                    while time.perf_counter() < end:
                        client.drain()
                        client.send(sp)
                        await client.recv("LOCAL_POSITION_NED", 2.0)
                else:
                    await asyncio.sleep(duration_s)
                cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
                steps = vehicle.stats.physics_steps - steps0
                rx = client.rx_datagrams + sink_a.count + sink_b.count - rx0
                return BenchResult(
                    mode="lockstep" if lockstep else f"speed {speed:g}",
                    wall_s=wall,
                    cpu_fraction=cpu / wall,
                    sim_speed=(vehicle.simulation.t_s - sim0) / wall,
                    physics_steps_per_s=steps / wall,
                    lockstep_steps_per_s=(vehicle.stats.lockstep_steps - ls0) / wall,
                    telemetry_msgs_per_s=rx / wall,
                    physics_steps_per_cpu_s=steps / max(cpu, 1e-9),
                )


def run_vehicle_benchmarks(
    duration_s: float,
    speeds: Sequence[float],
    lockstep: bool = True,
    emit: Callable[[str], None] = lambda line: None,
) -> list[BenchResult]:
    """Run :func:`run_bench` at each of ``speeds`` and then (``lockstep``) in lockstep.

    Each run gets its own event loop; ``emit`` receives each result's :meth:`BenchResult.line`
    as soon as the run ends.
    """
    runs: list[dict[str, Any]] = [{"speed": float(s)} for s in speeds]
    if lockstep:
        runs.append({"lockstep": True})
    out = []
    for kw in runs:
        r = asyncio.run(run_bench(duration_s, **kw))
        emit(r.line())
        out.append(r)
    return out
