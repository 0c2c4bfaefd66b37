"""``sim-bridge demo``: fly take-off -> hover -> position setpoints -> land in-process, and report.

The demo drives ``sim.Simulation`` exactly as an offboard client over MAVLink would drive the
vehicle: arm, take off (AUTO.TAKEOFF), hover (AUTO.LOITER), stream position setpoints at 20 Hz
for more than a second before switching to OFFBOARD (PX4's proof-of-life rule), visit a few
waypoints, then AUTO.LAND until the vehicle auto-disarms. ``run_demo`` is pure (simulated time
only) and returns a ``DemoReport``; ``main_demo`` is the command-line entry point that prints it.
"""

from __future__ import annotations

import argparse
import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from pmpc_offboard.errors import ConfigError, PmpcError
from pmpc_offboard.mavlink_enums import MavResult
from sim_bridge.core.autopilot.modes import FlightMode
from sim_bridge.core.scenario import SCENARIO_NAMES, named_scenario
from sim_bridge.core.simulation import Simulation

__all__ = [
    "DEFAULT_WAYPOINTS_NED_M",
    "BenchReport",
    "DemoPhase",
    "DemoReport",
    "format_report",
    "main_demo",
    "print_report",
    "run_benchmark",
    "run_demo",
]

_LOG = logging.getLogger(__name__)

#: [m] waypoints relative to home (NED: negative z is up) flown in OFFBOARD.
DEFAULT_WAYPOINTS_NED_M: tuple[tuple[float, float, float], ...] = (
    (2.0, 0.0, -2.5),
    (2.0, 2.0, -3.5),
    (0.0, 2.0, -2.5),
    (0.0, 0.0, -2.5),
)
_SETPOINT_PERIOD_S = 0.05  # 20 Hz, MAVSDK's offboard resend rate
_TAKEOFF_ALT_M = 2.5
_WAYPOINT_TOLERANCE_M = 0.25


@dataclass(frozen=True)
class DemoPhase:
    """One phase of the demo flight."""

    name: str  #: what the phase did
    t_start_s: float  #: [s] simulation time at its start
    t_end_s: float  #: [s] simulation time at its end
    ok: bool  #: whether it reached its goal
    detail: str  #: a readable outcome


@dataclass(frozen=True)
class DemoReport:
    """What happened in the demo flight (simulated time; no wall clock in here)."""

    scenario: str  #: scenario name
    seed: int  #: seed of the scenario and the simulation
    phases: tuple[DemoPhase, ...]
    waypoints_ned_m: tuple[tuple[float, float, float], ...]  #: [m] absolute NED waypoints
    waypoint_errors_m: tuple[float, ...]  #: [m] distance to each waypoint at the end of its leg
    waypoint_closest_m: tuple[float, ...]  #: [m] closest approach to each waypoint in its leg
    max_tilt_deg: float  #: [deg] largest tilt while armed
    rotor_speed_range_rad_s: tuple[float, float]  #: [rad/s] min / max rotor speed while armed
    final_pos_ned_m: tuple[float, float, float]  #: [m] where the vehicle ended
    landed: bool  #: the land detector reported ON_GROUND at the end
    disarmed: bool  #: the vehicle auto-disarmed after landing
    sim_time_s: float  #: [s] simulated duration of the whole flight
    steps: int  #: physics steps simulated
    trace_t_s: tuple[float, ...]  #: [s] 10 Hz trace: time
    trace_pos_ned_m: tuple[tuple[float, float, float], ...]  #: [m] 10 Hz trace: position

    @property
    def ok(self) -> bool:
        """Return True if every phase reached its goal."""
        return all(p.ok for p in self.phases)


class _Recorder:
    """Steps the simulation and keeps the statistics and the 10 Hz trace."""

    def __init__(self, sim: Simulation) -> None:
        self.sim = sim
        self.steps = 0
        self.tilt_max = 0.0
        self.w_min = math.inf
        self.w_max = -math.inf
        self.trace_t: list[float] = []
        self.trace_p: list[tuple[float, float, float]] = []
        self._trace_every = max(1, round(0.1 / sim.physics_dt_s))
        self.closest_m = math.inf

    def step(self) -> np.ndarray:
        x = self.sim.step()
        self.steps += 1
        if self.sim.armed:
            tilt = math.acos(max(-1.0, min(1.0, math.cos(x[6]) * math.cos(x[7]))))
            self.tilt_max = max(self.tilt_max, tilt)
            self.w_min = min(self.w_min, float(x[12:16].min()))
            self.w_max = max(self.w_max, float(x[12:16].max()))
        if self.steps % self._trace_every == 0:
            self.trace_t.append(self.sim.t_s)
            self.trace_p.append((float(x[0]), float(x[1]), float(x[2])))
        return x

    def fly(
        self,
        seconds: float,
        send: Callable[[float], None] | None = None,
        until: Callable[[Simulation], bool] | None = None,
        target: tuple[float, float, float] | None = None,
    ) -> bool:
        """Fly for up to ``seconds``, calling ``send`` at 20 Hz; stop early when ``until``.

        With ``target``, ``self.closest_m`` is the smallest distance to it (checked at 100 Hz).
        """
        dt = self.sim.physics_dt_s
        per_sp = max(1, round(_SETPOINT_PERIOD_S / dt))
        self.closest_m = math.inf
        for k in range(round(seconds / dt)):
            if send is not None and k % per_sp == 0:
                send(self.sim.t_s)
            x = self.step()
            if k % 10 == 0:
                if target is not None:
                    d = math.dist((x[0], x[1], x[2]), target)
                    self.closest_m = min(self.closest_m, d)
                if until is not None and until(self.sim):
                    return True
        return until is None or until(self.sim)


def run_demo(
    duration_s: float = 20.0,
    seed: int = 0,
    scenario: str = "nominal",
    waypoints_ned_m: Sequence[Sequence[float]] = DEFAULT_WAYPOINTS_NED_M,
) -> DemoReport:
    """Return the report of a take-off -> hover -> waypoints -> land flight of ``duration_s``.

    ``duration_s`` [s] is the time given to the waypoint legs (split evenly, at least 3 s each);
    take-off and landing take what they need (with timeouts). ``waypoints_ned_m`` are relative
    to home, NED (negative z is up). ``scenario`` names a ``sim_bridge.core.scenario`` scenario.
    """
    d = float(duration_s)
    if not (math.isfinite(d) and 0.0 < d <= 600.0):
        raise ConfigError(f"duration_s: {duration_s!r} must be in (0, 600] s")
    wps = [tuple(float(c) for c in w) for w in waypoints_ned_m]
    if not wps or any(len(w) != 3 or not all(math.isfinite(c) for c in w) for w in wps):
        raise ConfigError(f"waypoints_ned_m: {waypoints_ned_m!r} must be finite (n, 3) points")
    if any(w[2] > -0.5 for w in wps):
        raise ConfigError("waypoints_ned_m: every waypoint must be at least 0.5 m up (z <= -0.5)")
    sim = Simulation(scenario=named_scenario(scenario, seed=seed), seed=seed)
    ap = sim.autopilot
    rec = _Recorder(sim)
    phases: list[DemoPhase] = []

    def phase(name: str, t0: float, ok: bool, detail: str) -> None:
        phases.append(DemoPhase(name, t0, sim.t_s, ok, detail))
        _LOG.info("%s: %s (t = %.2f s)", name, detail, sim.t_s)

    # 1. arm and take off
    rec.fly(0.5)
    t0 = sim.t_s
    r_arm = ap.arm(sim.t_s)
    r_tko = ap.takeoff(sim.t_s, _TAKEOFF_ALT_M)
    ok = r_arm is MavResult.ACCEPTED and r_tko is MavResult.ACCEPTED
    ok = ok and rec.fly(15.0, until=lambda s: s.mode is FlightMode.AUTO_LOITER)
    phase("take-off", t0, ok, f"arm {r_arm.name}, take-off {r_tko.name}, "
          f"height {-sim.state[2]:.2f} m")
    # 2. hover
    t0 = sim.t_s
    hold = sim.state[:3].copy()
    rec.fly(2.0)
    drift = float(np.linalg.norm(sim.state[:3] - hold))
    phase("hover", t0, drift < 0.2, f"AUTO.LOITER for 2 s, drift {drift:.3f} m")
    # 3. offboard: stream > 1 s, switch, fly the waypoints
    home = np.array(ap.home_ned_m if ap.home_ned_m is not None else (0.0, 0.0, 0.0))
    targets: list[tuple[float, float, float]] = [
        (float(home[0] + w[0]), float(home[1] + w[1]), float(home[2] + w[2])) for w in wps
    ]
    t0 = sim.t_s
    here = tuple(float(v) for v in sim.state[:3])
    rec.fly(1.2, lambda t: ap.set_position_target_ned(t, here))
    r_off = ap.set_mode(sim.t_s, FlightMode.OFFBOARD)
    phase("offboard", t0, r_off is MavResult.ACCEPTED,
          f"20 Hz setpoint stream for 1.2 s, OFFBOARD {r_off.name}")
    leg_s = max(3.0, d / len(targets))
    errors: list[float] = []
    closest: list[float] = []
    for i, tgt in enumerate(targets):
        t0 = sim.t_s
        rec.fly(leg_s, lambda t, tg=tgt: ap.set_position_target_ned(t, tg),  # type: ignore[misc]
                target=tgt)
        err = float(np.linalg.norm(sim.state[:3] - np.array(tgt)))
        errors.append(err)
        closest.append(rec.closest_m)
        # reached: within tolerance during the leg (a scenario change may push it off later)
        reached = rec.closest_m < _WAYPOINT_TOLERANCE_M and ap.mode is FlightMode.OFFBOARD
        phase(f"waypoint {i + 1}", t0, reached,
              f"NED ({tgt[0]:.1f}, {tgt[1]:.1f}, {tgt[2]:.1f}) m, closest "
              f"{rec.closest_m:.3f} m, error at the end {err:.3f} m")
    # 4. land and auto-disarm
    t0 = sim.t_s
    r_land = ap.land(sim.t_s)
    disarmed = rec.fly(30.0, until=lambda s: not s.armed)
    landed = bool(sim.on_ground and ap.landed_state.name == "ON_GROUND")
    phase("land", t0, r_land is MavResult.ACCEPTED and disarmed and landed,
          f"land {r_land.name}, landed {landed}, auto-disarmed {disarmed}")
    x = sim.state
    return DemoReport(
        scenario=scenario,
        seed=seed,
        phases=tuple(phases),
        waypoints_ned_m=tuple(targets),
        waypoint_errors_m=tuple(errors),
        waypoint_closest_m=tuple(closest),
        max_tilt_deg=math.degrees(rec.tilt_max),
        rotor_speed_range_rad_s=(rec.w_min, rec.w_max),
        final_pos_ned_m=(float(x[0]), float(x[1]), float(x[2])),
        landed=landed,
        disarmed=disarmed,
        sim_time_s=sim.t_s,
        steps=rec.steps,
        trace_t_s=tuple(rec.trace_t),
        trace_pos_ned_m=tuple(rec.trace_p),
    )


def format_report(report: DemoReport, wall_s: float | None = None) -> list[str]:
    """Return the report as readable lines (plain text)."""
    lines = [f"sim-bridge demo: scenario {report.scenario!r}, seed {report.seed}"]
    for p in report.phases:
        mark = "ok  " if p.ok else "FAIL"
        lines.append(f"  [{mark}] {p.t_start_s:6.2f}-{p.t_end_s:6.2f} s  {p.name:<11} {p.detail}")
    lo, hi = report.rotor_speed_range_rad_s
    lines.append(f"  max tilt {report.max_tilt_deg:.1f} deg, rotor speeds {lo:.0f}..{hi:.0f} rad/s "
                 f"(limits 110..860)")
    fx, fy, fz = report.final_pos_ned_m
    lines.append(f"  final position NED ({fx:.2f}, {fy:.2f}, {fz:.2f}) m, landed {report.landed}, "
                 f"disarmed {report.disarmed}")
    speed = ""
    if wall_s is not None and wall_s > 0:
        speed = f" in {wall_s:.2f} s wall ({report.sim_time_s / wall_s:.1f}x real time)"
    lines.append(f"  {report.sim_time_s:.1f} s simulated, {report.steps} physics steps{speed}")
    lines.append("  result: " + ("OK" if report.ok else "FAILED"))
    return lines


def print_report(report: DemoReport, wall_s: float | None = None) -> None:
    """Print the report with ``rich`` (a table of phases and a summary)."""
    from rich.console import Console
    from rich.table import Table

    console = Console()
    table = Table(title=f"sim-bridge demo — scenario {report.scenario!r}, seed {report.seed}")
    for col in ("phase", "t [s]", "result", "detail"):
        table.add_column(col)
    for p in report.phases:
        table.add_row(p.name, f"{p.t_start_s:.2f}–{p.t_end_s:.2f}",
                      "[green]ok[/green]" if p.ok else "[red]FAIL[/red]", p.detail)
    console.print(table)
    for line in format_report(report, wall_s)[-4:]:
        console.print(line)


@dataclass(frozen=True)
class BenchReport:
    """Speed of the in-process simulation (physics at 1 kHz + autopilot), measured."""

    scenario: str  #: scenario name
    sim_s: float  #: [s] simulated flight time
    steps: int  #: physics steps
    wall_s: float  #: [s] wall-clock time of the clean run
    cpu_s: float  #: [s] process CPU time of the clean run (robust to other load)
    autopilot_us: float  #: [µs] CPU per autopilot.update (instrumented run)
    plant_us: float  #: [µs] CPU per plant step (instrumented run)

    @property
    def realtime_factor(self) -> float:
        """Return simulated seconds per wall second."""
        return self.sim_s / self.wall_s if self.wall_s > 0 else math.inf

    @property
    def realtime_factor_cpu(self) -> float:
        """Return simulated seconds per CPU second."""
        return self.sim_s / self.cpu_s if self.cpu_s > 0 else math.inf

    @property
    def step_us(self) -> float:
        """Return [µs] wall time per physics step."""
        return 1e6 * self.wall_s / max(1, self.steps)


def _bench_flight(sim: Simulation, duration_s: float) -> None:
    """Fly ``duration_s`` of an offboard circle (2 m radius, 0.5 rad/s, setpoints at 50 Hz)."""
    ap = sim.autopilot
    c = sim.state[:3].copy()
    per_sp = max(1, round(0.02 / sim.physics_dt_s))

    def target(t: float) -> tuple[float, float, float]:
        w = 0.5 * max(0.0, t - 1.2)
        return (float(c[0] + 2.0 * math.cos(w) - 2.0), float(c[1] + 2.0 * math.sin(w)),
                float(c[2]))

    for k in range(round(duration_s / sim.physics_dt_s)):
        if k % per_sp == 0:
            t = sim.t_s
            ap.set_position_target_ned(t, target(t))
            if ap.mode is not FlightMode.OFFBOARD and ap.offboard_stream_ok:
                ap.set_mode(t, FlightMode.OFFBOARD)
        sim.step()


def run_benchmark(
    duration_s: float = 60.0,
    scenario: str = "nominal",
    seed: int = 0,
    *,
    wall_clock: Callable[[], float] = time.perf_counter,
    cpu_clock: Callable[[], float] = time.process_time,
) -> BenchReport:
    """Return the measured speed of simulating ``duration_s`` [s] of offboard flight in-process.

    The flight starts hovering and follows a circle of position setpoints in OFFBOARD; physics
    at 1 kHz (RK4, ``Effects.all()``) plus the full autopilot every step. A second,
    instrumented run splits the CPU time between ``autopilot.update`` and the plant step.
    ``wall_clock`` and ``cpu_clock`` [s] are injectable (a test's fake clocks).
    """
    d = float(duration_s)
    if not (math.isfinite(d) and 0.0 < d <= 3600.0):
        raise ConfigError(f"duration_s: {duration_s!r} must be in (0, 3600] s")
    sim = Simulation(scenario=named_scenario(scenario, seed=seed), seed=seed)
    sim.reset(in_air=True)
    w0, c0 = wall_clock(), cpu_clock()
    _bench_flight(sim, d)
    wall, cpu = wall_clock() - w0, cpu_clock() - c0
    steps = round(d / sim.physics_dt_s)
    # instrumented run: a shorter flight, timing the two halves of each step
    sim2 = Simulation(scenario=named_scenario(scenario, seed=seed), seed=seed)
    sim2.reset(in_air=True)
    acc = {"ap": 0.0, "plant": 0.0}
    ap_update, plant_step = sim2.autopilot.update, sim2.plant.step
    clock = cpu_clock

    def timed_update(*a: Any) -> Any:
        t0 = clock()
        r = ap_update(*a)
        acc["ap"] += clock() - t0
        return r

    def timed_step(*a: Any) -> Any:
        t0 = clock()
        r = plant_step(*a)
        acc["plant"] += clock() - t0
        return r

    # instance attributes shadow the methods for this run only
    setattr(sim2.autopilot, "update", timed_update)  # noqa: B010
    setattr(sim2.plant, "step", timed_step)  # noqa: B010
    d2 = min(d, 10.0)
    _bench_flight(sim2, d2)
    n2 = round(d2 / sim2.physics_dt_s)
    return BenchReport(scenario, d, steps, wall, cpu, 1e6 * acc["ap"] / n2,
                       1e6 * acc["plant"] / n2)


def main_demo(argv: list[str] | None = None) -> int:
    """Run the demo from the command line; return 0 if the flight succeeded, 1 if not."""
    parser = argparse.ArgumentParser(
        prog="sim-bridge demo",
        description="Fly take-off -> hover -> position setpoints -> land in the built-in "
        "simulator (in-process, no MAVLink) and print what happened.",
    )
    parser.add_argument("--duration", type=float, default=20.0,
                        help="seconds given to the waypoint legs (default 20)")
    parser.add_argument("--seed", type=int, default=0, help="scenario seed (default 0)")
    parser.add_argument("--scenario", choices=SCENARIO_NAMES, default="nominal",
                        help="simulator scenario (default nominal)")
    parser.add_argument("--plain", action="store_true", help="plain text instead of rich")
    parser.add_argument("-v", "--verbose", action="store_true", help="log every phase")
    args = parser.parse_args(argv)
    if args.verbose:
        logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    t0 = time.perf_counter()
    try:
        report = run_demo(duration_s=args.duration, seed=args.seed, scenario=args.scenario)
    except PmpcError as exc:
        parser.error(str(exc))
    wall = time.perf_counter() - t0
    if args.plain:
        print("\n".join(format_report(report, wall)))
    else:
        print_report(report, wall)
    return 0 if report.ok else 1


if __name__ == "__main__":
    raise SystemExit(main_demo())
