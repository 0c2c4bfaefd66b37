"""Benchmarks of the simulated vehicle (``tools/bench_vehicle.py``): CPU use and steps per second.

Not part of the flight path. Each function starts a :class:`SimVehicle` with two UDP links, each
feeding a cheap counting client in the same process, and measures the process CPU time over
wall time (the clients' share is small: they only count datagrams).
"""

from __future__ import annotations

import asyncio
import math
import time
from dataclasses import dataclass

from . import streams as sid
from .client import MavClient
from .vehicle import LinkConfig, SimVehicle, VehicleConfig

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
            f"({self.physics_steps_per_cpu_s:6.0f}/cpu-s)  lockstep {self.lockstep_steps_per_s:6.1f}"
            f" /s  telemetry {self.telemetry_msgs_per_s:6.0f} msg/s"
        )


def _raise_rates(client: MavClient) -> None:
    for msg_id, hz in BENCH_RATES_HZ.items():
        client.send(
            client.mav.command_long_encode(1, 1, 511, 0, msg_id, 1e6 / hz, *[math.nan] * 5)
        )


async def run_bench(
    duration_s: float = 5.0, speed: float = 1.0, lockstep: bool = False
) -> BenchResult:
    """Run the vehicle for ``duration_s`` of wall time and return what it cost."""
    async with MavClient(parse=lockstep) as a, MavClient(parse=False) as b:
        links = (
            LinkConfig(f"udpout://127.0.0.1:{a.port}", "offboard", "onboard"),
            LinkConfig(f"udpout://127.0.0.1:{b.port}", "gcs", "normal"),
        )
        cfg = VehicleConfig(links=links, speed=speed, lockstep=lockstep)
        async with SimVehicle(cfg) as vehicle:
            for _ in range(100):
                if a.remote is not None and b.remote is not None:
                    break
                await asyncio.sleep(0.01)
            _raise_rates(a)
            _raise_rates(b)
            await asyncio.sleep(0.2)
            sim0, steps0, ls0 = vehicle.simulation.t_s, vehicle.stats.physics_steps, 0
            rx0 = a.rx_datagrams + b.rx_datagrams
            cpu0, wall0 = time.process_time(), time.perf_counter()
            if lockstep:
                ls0 = vehicle.stats.lockstep_steps
                sp = a.mav.set_attitude_target_encode(0, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.0)
                end = wall0 + duration_s
                while time.perf_counter() < end:
                    a.drain()
                    a.send(sp)
                    await a.recv("LOCAL_POSITION_NED", 2.0)
            else:
                await asyncio.sleep(duration_s)
            cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
            return BenchResult(
                mode="lockstep" if lockstep else f"speed {speed:g}",
                wall_s=wall,
                cpu_fraction=cpu / wall,
                sim_speed=(vehicle.simulation.t_s - sim0) / wall,
                physics_steps_per_s=(vehicle.stats.physics_steps - steps0) / wall,
                lockstep_steps_per_s=(vehicle.stats.lockstep_steps - ls0) / wall,
                telemetry_msgs_per_s=(a.rx_datagrams + b.rx_datagrams - rx0) / wall,
                physics_steps_per_cpu_s=(vehicle.stats.physics_steps - steps0) / max(cpu, 1e-9),
            )
