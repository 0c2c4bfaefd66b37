"""``sim-bridge`` / ``python -m sim_bridge``: run the loopback vehicle (``run``) or the demo.

``sim-bridge run`` (also ``sim-bridge`` with no subcommand, or with only ``run``'s options)
starts a :class:`sim_bridge.mavlink.vehicle.SimVehicle` with PX4 SITL's two default
links (offboard/API: 127.0.0.1:14580 -> 14540, ground station: 18570 -> 14550) and prints a
status line on stderr once a second while it runs (Ctrl-C stops it).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import importlib
import logging
import math
import sys
import tomllib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from pmpc_offboard.errors import ConfigError, LinkError
from pmpc_offboard.link.signing import SigningConfig, SigningMode, load_key
from sim_bridge.core.airframe import PLANTS, Effects
from sim_bridge.core.simulation import SENSOR_NOISE_PRESETS
from sim_bridge.mavlink.impairments import ImpairmentConfig
from sim_bridge.mavlink.telemetry import HomeConfig
from sim_bridge.mavlink.vehicle import LinkConfig, SimVehicle, VehicleConfig

_LOG = logging.getLogger("sim_bridge")

DEFAULT_OFFBOARD_URI = "udpout://127.0.0.1:14540?bind=14580"
DEFAULT_GCS_URI = "udpout://127.0.0.1:14550?bind=18570"


def _floats(text: str, n: int, what: str) -> tuple[float, ...]:
    try:
        vals = tuple(float(v) for v in text.split(","))
    except ValueError as exc:
        raise ConfigError(f"{what}: {text!r} is not {n} comma-separated numbers") from exc
    if len(vals) != n or not all(math.isfinite(v) for v in vals):
        raise ConfigError(f"{what}: {text!r} is not {n} finite comma-separated numbers")
    return vals


def _outage(text: str) -> tuple[float, float]:
    a, b = _floats(text.replace(":", ","), 2, "--outage")
    return (a, b)


def build_parser() -> argparse.ArgumentParser:
    """Return the argument parser of ``sim-bridge``."""
    parser = argparse.ArgumentParser(prog="sim-bridge", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command")
    run = sub.add_parser("run", help="run the simulated PX4-like vehicle (the default)")
    run.add_argument("--offboard-uri", default=DEFAULT_OFFBOARD_URI,
                     help="offboard/API link (default %(default)s); 'none' disables it")
    run.add_argument("--gcs-uri", default=DEFAULT_GCS_URI,
                     help="ground-station link (default %(default)s); 'none' disables it")
    run.add_argument("--link", action="append", default=[], metavar="URI[,PROFILE]",
                     help="an extra link, e.g. tcpin://127.0.0.1:5760,normal (repeatable)")
    run.add_argument("--sysid", type=int, default=1, help="MAVLink system id (default 1)")
    run.add_argument("--speed", type=float, default=1.0,
                     help="simulated seconds per wall second (inf = unpaced)")
    run.add_argument("--lockstep", action="store_true",
                     help="advance by --lockstep-dt per setpoint on the offboard link")
    run.add_argument("--lockstep-dt", type=float, default=0.02, help="[s] per lockstep setpoint")
    run.add_argument("--scenario", default="nominal",
                     help="named scenario (nominal, paper, wind, payload, ...) or a TOML file")
    run.add_argument("--wind", default=None, metavar="N,E,D",
                     help="[m/s] mean NED wind added to the scenario")
    run.add_argument("--gust", type=float, default=0.0, help="[m/s] RMS gust with --wind")
    run.add_argument("--seed", type=int, default=0, help="seed of scenario and impairments")
    run.add_argument("--scenario-start", type=float, default=0.0, metavar="S",
                     help="[s] vehicle time at which the scenario's clock starts (its event times "
                          "count from here; e.g. the daemon's track_start_s, so the flight and "
                          "the scenario line up as in the in-process reproduction)")
    run.add_argument("--sensor-noise", choices=list(SENSOR_NOISE_PRESETS), default="off",
                     help="state-estimate noise of telemetry and autopilot: off (the exact "
                          "state, default) or px4 (white noise of 1 sigma 2 cm position, "
                          "5 cm/s velocity, 0.5 deg attitude, 0.02 rad/s Euler rates, drawn "
                          "every physics step from --seed)")
    run.add_argument("--estimator-delay", type=float, default=0.0, metavar="S",
                     help="[s] the state estimate lags the true state by this much (0..0.5, "
                          "default 0)")
    run.add_argument("--plant", choices=list(PLANTS), default="full",
                     help="physics: full (eq. 1 plus motor lag, drag, blade flapping, hub force, "
                          "exact rigid body; default) or paper (eq. 1 only, rotors in [110, 860] "
                          "rad/s)")
    run.add_argument("--home", default=None, metavar="LAT,LON,ALT",
                     help="geodetic origin (deg, deg, m AMSL); default PX4 SITL's Zurich")
    sig = run.add_argument_group(
        "signing (MAVLink 2)",
        "With a key, the chosen links sign every frame and drop unsigned (strict) or badly "
        "signed, replayed and stale frames, counted by reason; a sender gets telemetry only "
        "once a frame of it passed. --signing strict without a key is refused.")
    sig.add_argument("--signing-key-file", default=None, metavar="FILE",
                     help="key file, mode 0600: 32 raw bytes, 64 hex digits or a passphrase")
    sig.add_argument("--signing-key-env", default=None, metavar="VAR",
                     help="environment variable with the key (hex or passphrase)")
    sig.add_argument("--signing", choices=[m.value for m in SigningMode],
                     default=SigningMode.ALLOW_UNSIGNED.value,
                     help="receive policy of signed links (default %(default)s: MAVSDK can't "
                          "sign); strict needs a key")
    sig.add_argument("--signing-links", default=None, metavar="NAMES",
                     help="comma-separated link names to sign (offboard, gcs, linkN) or 'all' "
                          "(default all); needs a key")
    imp = run.add_argument_group("link impairments (both directions, every link)")
    imp.add_argument("--loss", type=float, default=0.0, help="packet loss probability 0..1")
    imp.add_argument("--latency", type=float, default=0.0, help="[s] one-way latency")
    imp.add_argument("--jitter", type=float, default=0.0, help="[s] uniform extra delay")
    imp.add_argument("--duplicate", type=float, default=0.0, help="duplication probability")
    imp.add_argument("--outage", action="append", type=_outage, default=[], metavar="T0:T1",
                     help="[s] since start: everything lost in [T0, T1) (repeatable)")
    run.add_argument("--duration", type=float, default=None, help="[s] wall time, then exit")
    run.add_argument("--no-status", action="store_true", help="no console status line")
    run.add_argument("--log-level", default="WARNING", help="logging level (default WARNING)")
    demo = sub.add_parser("demo", help="the autopilot demo (sim_bridge.demo)", add_help=False)
    demo.add_argument("rest", nargs=argparse.REMAINDER)
    return parser


def build_scenario(args: argparse.Namespace) -> Any:
    """Return the ``sim_bridge.core.scenario.Scenario`` selected by --scenario / --wind / --seed."""
    from sim_bridge.core import scenario as sc
    from sim_bridge.core.environment import Wind

    spec = str(args.scenario)
    if spec.endswith(".toml"):
        try:
            data = tomllib.loads(Path(spec).read_text(encoding="utf-8"))
        except (OSError, tomllib.TOMLDecodeError) as exc:
            raise ConfigError(f"--scenario {spec}: cannot read TOML ({exc})") from exc
        table = dict(data.get("scenario", data))
        table.setdefault("seed", args.seed)
        scenario = sc.scenario_from_dict(table)
    else:
        scenario = sc.named_scenario(spec, seed=args.seed)
    if args.wind is not None:
        n, e, d = _floats(args.wind, 3, "--wind")
        mean = (n, e, d)
        g = float(args.gust)
        if not (math.isfinite(g) and g >= 0.0):
            raise ConfigError(f"--gust: {g} must be >= 0")
        wind = Wind(mean_ned_m_s=mean, gust_rms_m_s=(g, g, g / 3.0))
        scenario = sc.Scenario(scenario.name, scenario.events, wind=wind,
                               battery=scenario.battery, seed=scenario.seed,
                               nominal=scenario.nominal)
    return scenario


def _signing_key(args: argparse.Namespace) -> bytes | None:
    """Return the key of --signing-key-file / --signing-key-env; fail closed without one."""
    if args.signing_key_file or args.signing_key_env:
        return load_key(args.signing_key_file, args.signing_key_env)
    if args.signing == SigningMode.STRICT:
        raise ConfigError("--signing strict needs a signing key: give --signing-key-file FILE "
                          "(mode 0600) or --signing-key-env VAR")
    if args.signing_links is not None:
        raise ConfigError("--signing-links needs a signing key: give --signing-key-file FILE "
                          "(mode 0600) or --signing-key-env VAR")
    return None


def _signed_links(args: argparse.Namespace, names: list[str]) -> set[str]:
    """Return the names of the links to sign; an unknown name is an error naming the valid ones."""
    text = "all" if args.signing_links is None else str(args.signing_links)
    chosen = {n.strip() for n in text.split(",") if n.strip()}
    unknown = sorted(chosen - set(names) - {"all"})
    if unknown or not chosen:
        bad = ", ".join(repr(n) for n in unknown) if unknown else repr(text)
        raise ConfigError(f"--signing-links: unknown link name {bad} "
                          f"(links: {', '.join(names)}, or all)")
    return set(names) if "all" in chosen else chosen


def build_config(args: argparse.Namespace) -> VehicleConfig:
    """Return the :class:`VehicleConfig` of parsed ``run`` arguments (ConfigError if invalid)."""
    impair = ImpairmentConfig(loss=args.loss, latency_s=args.latency, jitter_s=args.jitter,
                              duplicate=args.duplicate, outages_s=tuple(args.outage))
    specs: list[tuple[str, str, str]] = []
    if args.offboard_uri != "none":
        specs.append((args.offboard_uri, "offboard", "onboard"))
    if args.gcs_uri != "none":
        specs.append((args.gcs_uri, "gcs", "normal"))
    for i, text in enumerate(args.link):
        uri, _, profile = text.partition(",")
        specs.append((uri, f"link{i + 2}", profile or "normal"))
    key = _signing_key(args)
    chosen = _signed_links(args, [name for _, name, _ in specs])
    links = []
    for idx, (uri, name, profile) in enumerate(specs):
        signing = None
        if key is not None and name in chosen:
            signing = SigningConfig.for_mode(key, args.signing, link_id=idx)
        links.append(LinkConfig(uri, name, profile, signing, impair, impair))
    home = HomeConfig(*_floats(args.home, 3, "--home")) if args.home else HomeConfig()
    return VehicleConfig(
        links=tuple(links), sysid=args.sysid, speed=args.speed, lockstep=args.lockstep,
        lockstep_dt_s=args.lockstep_dt, home=home, seed=args.seed,
    )


def build_simulation(args: argparse.Namespace) -> Any:
    """Return the ``Simulation`` of parsed ``run`` arguments: scenario, seed, estimator noise."""
    from sim_bridge.core.simulation import SensorNoise, Simulation

    noise = SensorNoise.preset(args.sensor_noise, delay_s=args.estimator_delay)
    simulation = Simulation(effects=Effects.named(args.plant), scenario=build_scenario(args),
                            seed=args.seed, sensor_noise=noise)
    if args.scenario_start:
        simulation.reset(None, scenario_start_s=args.scenario_start)
    return simulation


async def run_vehicle(
    config: VehicleConfig, simulation: Any, duration_s: float | None, status: bool
) -> None:
    """Run the vehicle until cancelled or ``duration_s`` of wall time; status line on stderr."""
    async with SimVehicle(config, simulation) as vehicle:
        for lc, (host, port) in zip(config.links, vehicle.addresses, strict=True):
            _LOG.warning("link %s %s bound to %s:%d", lc.name, lc.uri, host, port)
        loop = asyncio.get_running_loop()
        t_end = math.inf if duration_s is None else loop.time() + duration_s
        while loop.time() < t_end:
            await asyncio.sleep(min(1.0, max(0.0, t_end - loop.time())))
            if vehicle.failure is not None:
                raise vehicle.failure
            if status:
                sys.stderr.write("\r" + vehicle.status().line() + "\x1b[K")
                sys.stderr.flush()
        if status:
            sys.stderr.write("\n")


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point: return the process exit status."""
    raw = list(sys.argv[1:] if argv is None else argv)
    if raw[:1] == ["demo"]:
        try:
            demo = importlib.import_module("sim_bridge.demo")
        except ImportError:
            sys.stderr.write("sim-bridge demo: sim_bridge.demo is not available\n")
            return 2
        return int(demo.main_demo(raw[1:]) or 0)
    if not raw or (raw[0] not in ("run", "-h", "--help") and raw[0].startswith("-")):
        raw = ["run", *raw]  # no subcommand: run the vehicle
    args = build_parser().parse_args(raw)
    logging.basicConfig(level=str(args.log_level).upper(),
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        config = build_config(args)
        simulation = build_simulation(args)
    except ConfigError as exc:
        sys.stderr.write(f"sim-bridge: {exc}\n")
        return 2
    try:
        asyncio.run(run_vehicle(config, simulation, args.duration, not args.no_status))
    except LinkError as exc:
        sys.stderr.write(f"sim-bridge: {exc}\n")
        return 1
    except Exception as exc:  # the simulation failed: logged with its traceback by the vehicle
        sys.stderr.write(f"sim-bridge: simulation stopped: {exc!r}\n")
        return 1
    except KeyboardInterrupt:
        with contextlib.suppress(Exception):
            sys.stderr.write("\n")
    return 0
