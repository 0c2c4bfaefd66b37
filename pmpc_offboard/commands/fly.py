"""``pmpc-offboard fly``, ``demo`` and ``python -m pmpc_offboard.service``: the daemon's CLI."""

from __future__ import annotations

import argparse
import logging
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pmpc_offboard.commands.console_progress import names_from_arg
from pmpc_offboard.commands.exit_codes import EXIT_CODES_HELP, exit_code_of_outcome, run_command

if TYPE_CHECKING:  # the daemon's modules load when a flight starts, not for --help
    from pmpc_offboard.link.signing import SigningConfig
    from pmpc_offboard.service.flight_config import FlightConfig
    from pmpc_offboard.service.runner import FlightSummary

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

In real time the daemon times a few MPC steps before arming and warns when a step takes more
than half the control period (summary.json: step_margin); `pmpc-offboard bench --check-rate`
finds the highest rate this computer holds.

exit codes: 0 completed or interrupted and landed; 1 aborted or failed; 2 bad usage or
configuration (e.g. a bad URI, a key file others may read); 3 no vehicle / link error; 4 the
vehicle refused a command, a pilot or ground station took over, PX4's failsafe acted, or a
safety stop (ground contact, altitude-floor breach). `python -m pmpc_offboard.service` takes the
same options (plus -q) and exits with the same codes."""

DEMO_HELP = """\
The quick-start demo: fly the built-in simulator through the paper's scenario (helix of eq. 27,
mass +30 % and rotor 1 -15 % at t = 10 s, a 0.25 N push at t = 20 s) with the live console, then
print the flight report. Outputs in DIR (default out/demo): summary.json, controller.csv,
tracking.png."""


def register(sub: Any) -> None:
    """Add the ``fly`` and ``demo`` subcommands."""
    p = sub.add_parser("fly", help="fly the Parallel MPC offboard over MAVLink",
                       description=FLY_HELP, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_fly_arguments(p)
    p.set_defaults(func=run_fly)
    d = sub.add_parser("demo", help="fly the built-in simulator through the paper scenario",
                       description=DEMO_HELP, epilog=EXIT_CODES_HELP,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    d.add_argument("--out", default="out/demo", metavar="DIR", help="output directory")
    d.add_argument("--duration", type=float, default=40.0, metavar="S",
                   help="tracking duration (default 40 s, the paper's)")
    d.add_argument("--console", action=argparse.BooleanOptionalAction, default=None,
                   help="live console view (default: on when stderr is a terminal)")
    d.set_defaults(func=run_demo)


def add_fly_arguments(p: argparse.ArgumentParser) -> None:
    """Add the ``fly`` options to an argparse parser (the CLI subcommand and ``-m service``)."""
    from pmpc_offboard.algorithm.learner_config import LEARNER_PRESETS
    from pmpc_offboard.algorithm.pmpc_config import ABLATIONS

    p.add_argument("--connect", metavar="URI",
                   help="vehicle link: udpin://0.0.0.0:14540 (PX4 SITL), udpout://H:P, "
                        "tcpout://H:P, serial:///dev/ttyACM0:921600; absent: the built-in "
                        "simulator is started on loopback and flown")
    p.add_argument("--config", metavar="FILE.toml",
                   help="TOML file with a [fly] table (FlightConfig fields; flags win)")
    p.add_argument("--trajectory",
                   help="reference: helix (eq. 27, default), circle, figure8, hover, or "
                        "mission: download the vehicle's mission (and fence) and fly it")
    p.add_argument("--plan", metavar="FILE.plan",
                   help="fly a QGroundControl plan file (its mission as the reference, its "
                        "geofence as the safety box); bad or unknown items exit 2")
    p.add_argument("--duration", type=float, metavar="S",
                   help="tracking duration (default 40 s; a mission or plan flies to its end)")
    p.add_argument("--interface", choices=["attitude", "rates"],
                   help="SET_ATTITUDE_TARGET with attitude + thrust (default) or rates + thrust")
    p.add_argument("--rate", type=float, metavar="HZ",
                   help="control rate (default 50 Hz; `bench --check-rate` finds the highest "
                        "this computer holds)")
    p.add_argument("--scenario", help="built-in simulator scenario: paper (default), nominal, "
                                      "payload, rotor_loss, wind, battery")
    p.add_argument("--learner", choices=list(LEARNER_PRESETS),
                   help="the artificial system: product (default) or paper (eq. 6 state "
                        "target, sigmoid features, gradient rule 10), or a benchmark variant")
    p.add_argument("--ablate", metavar="LAYER,...",
                   help=f"switch layers of the parallel MPC off: {','.join(ABLATIONS)} ('none': "
                        "all on, the default)")
    p.add_argument("--sensor-noise", choices=["px4", "off"],
                   help="built-in simulator only: noise of the state estimate it reports, px4 "
                        "(default: white noise of 1 sigma 2 cm, 5 cm/s, 0.5 deg, 0.02 rad/s, "
                        "as SITL and real vehicles have) or off (the exact state)")
    p.add_argument("--out", default="flight", metavar="DIR",
                   help="output directory: summary.json, controller.csv, figures")
    p.add_argument("--console", action=argparse.BooleanOptionalAction, default=None,
                   help="live console view (default: on when stderr is a terminal)")
    p.add_argument("--confirm-real-vehicle", action="store_true",
                   help="required to arm anything that is not the built-in simulator")
    p.add_argument("--resume-airborne", action="store_true", default=None,
                   help="take back a vehicle found armed and in the air in PX4's Hold "
                        "(AUTO_LOITER), e.g. after a daemon restart: no ARM, no take-off; "
                        "refused while PX4 lands or returns (AUTO_LAND, AUTO_RTL)")
    p.add_argument("--model", metavar="CKPT",
                   help="warm-start the learner from a checkpoint: a flight's DIR/model.ckpt or "
                        "`replay --mode fit`'s model.npz")
    p.add_argument("--signing-key", metavar="FILE",
                   help="MAVLink 2 signing, strict: sign every frame and drop unsigned or "
                        "badly signed ones, key from FILE (mode 0600: raw 32 bytes, 64 hex "
                        "digits or a passphrase); or set PMPC_MAVLINK_KEY. Without --connect "
                        "the built-in simulator uses the same key. The key is never logged")

def config_from_args(args: argparse.Namespace) -> FlightConfig:
    """Return the FlightConfig of parsed ``fly`` arguments (TOML ``[fly]`` table, then flags)."""
    from pmpc_offboard.service.flight_config import FlightConfig

    base = FlightConfig() if not args.config else FlightConfig.from_toml(args.config)
    pmpc = dict(base.pmpc)
    if getattr(args, "learner", None):
        learner = pmpc.get("learner")
        pmpc["learner"] = ({**learner, "preset": args.learner} if isinstance(learner, dict)
                           else args.learner)
    if getattr(args, "ablate", None) is not None:
        pmpc["ablate"] = list(names_from_arg(str(args.ablate)))
    return base.with_given(
        pmpc=pmpc if pmpc != base.pmpc else None,
        trajectory=args.trajectory,
        plan_path=getattr(args, "plan", None),
        duration_s=args.duration,
        interface=args.interface,
        rate_hz=args.rate,
        scenario=args.scenario,
        confirm_real_vehicle=True if args.confirm_real_vehicle else None,
        model_path=getattr(args, "model", None),
        resume_airborne=True if getattr(args, "resume_airborne", None) else None,
        sim_sensor_noise=getattr(args, "sensor_noise", None),
    )


def signing_from_args(args: argparse.Namespace) -> SigningConfig | None:
    """Return the SigningConfig of ``--signing-key`` or ``PMPC_MAVLINK_KEY`` (None: unsigned)."""
    from pmpc_offboard.link.signing import KEY_ENV_VAR, SigningConfig

    key_file = getattr(args, "signing_key", None)
    if key_file:
        return SigningConfig.from_file(key_file)
    if os.environ.get(KEY_ENV_VAR):
        return SigningConfig.from_env(KEY_ENV_VAR)
    return None


def fly_from_args(args: argparse.Namespace) -> FlightSummary:
    """Fly what parsed ``fly`` arguments describe (SIGINT/SIGTERM land); return the summary."""
    import asyncio

    from pmpc_offboard.algorithm.learner_config import LearnerConfig
    from pmpc_offboard.service.controller_setup import build_pmpc_config
    from pmpc_offboard.service.runner import fly

    cfg = config_from_args(args)
    # the learner and MPC tables are read when the flight is built: refuse bad ones before
    # anything starts (ConfigError -> exit 2)
    build_pmpc_config(cfg, is_simulator=args.connect is None)
    LearnerConfig.from_table(cfg.pmpc.get("learner", {}), where="pmpc.learner")
    console = args.console if args.console is not None else sys.stderr.isatty()
    signing = signing_from_args(args)
    return asyncio.run(fly(cfg, vehicle_uri=args.connect, out_dir=Path(args.out),
                           console=console, signing=signing, install_signal_handlers=True))


def run_fly(args: argparse.Namespace) -> int:
    """Fly, print the report and return the exit code of the outcome."""
    res = fly_from_args(args)
    print_report(res.summary, res.out_dir)
    return exit_code_of_outcome(res.outcome)


def run_demo(args: argparse.Namespace) -> int:
    """Fly the paper scenario on the built-in simulator and print the report."""
    ns = argparse.Namespace(connect=None, config=None, trajectory="helix",
                            duration=args.duration, interface="attitude", rate=50.0,
                            scenario="paper", out=args.out, console=args.console,
                            confirm_real_vehicle=False, signing_key=None, model=None)
    return run_fly(ns)


def build_service_parser() -> argparse.ArgumentParser:
    """Return the parser of ``python -m pmpc_offboard.service`` (the ``fly`` options and -q)."""
    p = argparse.ArgumentParser(
        prog="python -m pmpc_offboard.service", description=FLY_HELP,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    add_fly_arguments(p)
    p.add_argument("-q", "--quiet", action="store_true",
                   help="warnings only (default: the supervisor's phases and the learner's "
                        "fits are logged)")
    return p


def service_main(argv: Sequence[str] | None = None) -> int:
    """``python -m pmpc_offboard.service``: one flight, logged at INFO; the fly exit codes."""
    args = build_service_parser().parse_args(argv)
    logging.basicConfig(level=logging.WARNING if args.quiet else logging.INFO,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    return run_command(run_fly, args, prog="python -m pmpc_offboard.service")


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
