"""``pmpc-offboard fly`` and ``pmpc-offboard demo``: the offboard daemon."""

from __future__ import annotations

import argparse
from typing import Any

FLY_HELP = """\
Fly a multicopter offboard with the Parallel MPC over MAVLink. The daemon connects, waits for a
healthy vehicle, streams setpoints for > 1 s, arms, takes off (AUTO.TAKEOFF), switches to
OFFBOARD, tracks the reference while the artificial system learns online, then lands and
disarms. If the vehicle leaves OFFBOARD (pilot or ground station) the daemon stops commanding
and never switches back. Ctrl-C lands, disarms, writes the logs and exits 0.

Without --connect the built-in simulator (sim_bridge) is started on loopback and flown in
lockstep. Arming anything else needs --confirm-real-vehicle.

The MPC keeps the vehicle above an altitude floor (altitude_floor_m, 0.3 m above the take-off
ground by default) and the safety filter never lets it descend near it; ground contact or a
breach of the floor while tracking is a safety stop: the daemon lands the vehicle.

exit codes: 0 completed or interrupted and landed; 1 aborted or failed; 2 bad usage or
configuration (e.g. a bad URI, a key file others may read); 3 no vehicle / link error; 4 taken
over by a pilot or ground station, PX4's failsafe acted, or a safety stop (ground contact,
altitude-floor breach)."""

DEMO_HELP = """\
The quick-start demo: fly the built-in simulator through the paper's scenario (helix of eq. 27,
mass +30 % and rotor 1 -15 % at t = 10 s, a 0.25 N push at t = 20 s) with the live console, then
print the flight report. Outputs in DIR (default out/demo): summary.json, controller.csv,
tracking.png."""


def register(sub: Any) -> None:
    """Add the ``fly`` and ``demo`` subcommands."""
    from pmpc_offboard.service.runner import add_fly_arguments

    p = sub.add_parser("fly", help="fly the Parallel MPC offboard over MAVLink",
                       description=FLY_HELP, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_fly_arguments(p)
    p.set_defaults(func=run_fly)
    d = sub.add_parser("demo", help="fly the built-in simulator through the paper scenario",
                       description=DEMO_HELP,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    d.add_argument("--out", default="out/demo", metavar="DIR", help="output directory")
    d.add_argument("--duration", type=float, default=40.0, metavar="S",
                   help="tracking duration (default 40 s, the paper's)")
    d.add_argument("--console", action=argparse.BooleanOptionalAction, default=None,
                   help="live console view (default: on when stderr is a terminal)")
    d.set_defaults(func=run_demo)


def _exit_code(outcome: str) -> int:
    from pmpc_offboard.service.supervisor import Outcome

    return {Outcome.COMPLETED: 0, Outcome.INTERRUPTED: 0, Outcome.TAKEN_OVER: 4,
            Outcome.FAILSAFE: 4, Outcome.SAFETY_STOP: 4}.get(Outcome(outcome), 1)


def run_fly(args: argparse.Namespace) -> int:
    """Fly and return the exit code of the outcome."""
    from pmpc_offboard.service.runner import run_from_args

    res = run_from_args(args)
    print_report(res.summary, res.out_dir)
    return _exit_code(res.outcome)


def run_demo(args: argparse.Namespace) -> int:
    """Fly the paper scenario on the built-in simulator and print the report."""
    ns = argparse.Namespace(connect=None, config=None, trajectory="helix",
                            duration=args.duration, interface="attitude", rate=50.0,
                            scenario="paper", out=args.out, console=args.console,
                            confirm_real_vehicle=False, signing_key=None, model=None)
    return run_fly(ns)


def print_report(summary: dict[str, Any], out_dir: Any) -> None:
    """Print the flight's headline figures as a rich table."""
    from rich.console import Console
    from rich.table import Table

    def f(v: Any, unit: str = "", digits: int = 3) -> str:
        return "—" if v is None else f"{v:.{digits}f}{unit}"

    console = Console()
    t = Table(title=f"flight: {summary.get('outcome')} — {summary.get('reason', '')}")
    t.add_column("figure")
    t.add_column("value", justify="right")
    rm = summary.get("rmse_m", {}) or {}
    for phase in ("full", "pre_change", "post_change", "post_disturbance"):
        if phase in rm:
            t.add_row(f"RMSE {phase.replace('_', ' ')}", f(rm.get(phase), " m"))
    t.add_row("max error", f(summary.get("max_err_m"), " m"))
    t.add_row("convergence time", f(summary.get("convergence_time_s"), " s", 2))
    lat = summary.get("tick_latency_ms", {}) or {}
    t.add_row("tick latency p50 / p99 / max",
              f"{f(lat.get('p50'), '', 1)} / {f(lat.get('p99'), '', 1)} / "
              f"{f(lat.get('max'), '', 1)} ms")
    t.add_row("deadline misses", str(summary.get("deadline_misses", "—")))
    t.add_row("learner updates", str(summary.get("learner_updates", "—")))
    t.add_row("MPC fallbacks", str(summary.get("fallbacks", "—")))
    console.print(t)
    console.print(f"logs and figures in {out_dir}")
