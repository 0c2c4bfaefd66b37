"""``pmpc-offboard reproduce``: the paper's Sec. 4 experiment in process, PMPC against baselines."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from pmpc_offboard.algorithm.layout import Interface
from pmpc_offboard.commands.console_progress import names_from_arg, progress_bars

HELP = """\
Reproduce the experiment of Qi et al. 2023, Sec. 4, in process (no MAVLink): the simulator's plant
(1 kHz) and PX4-like autopilot with the controllers at 50 Hz on the same scenario and reference.
Writes DIR/summary.json (schema in docs/output-formats.md), DIR/results.md and the figures
fig3_tracks_3d.png, fig4_states.png, fig5_errors.png, model_error_and_step_time.png (cf. the
paper's Figs. 3-5).

exit codes: 0 every controller ran (a diverged run is reported, not fatal), 2 bad option or
config."""


def register(sub: Any) -> None:
    """Add the ``reproduce`` subcommand."""
    from pmpc_offboard.algorithm.learner_config import LEARNER_PRESETS
    from pmpc_offboard.algorithm.pmpc_config import ABLATIONS
    from pmpc_offboard.experiment.reproduce import CONTROLLERS

    p = sub.add_parser("reproduce", help="run the paper's experiment in process",
                       description=HELP, formatter_class=argparse.RawDescriptionHelpFormatter)
    # every default is None: a flag that is given wins, anything else comes from --config's
    # [experiment] table, then from ExperimentConfig's defaults (the paper's Sec. 4)
    p.add_argument("--scenario", default=None,
                   help="simulator scenario: paper, nominal, payload, wind, battery "
                   "(default paper)")
    p.add_argument("--trajectory", default=None,
                   help="reference: helix (eq. 27), circle, figure8, hover (default helix)")
    p.add_argument("--interface", choices=[i.value for i in Interface], default=None,
                   help="attitude (the product, default), rates, or torque (the paper's setting)")
    p.add_argument("--controllers", default=None,
                   help=f"comma-separated subset of {','.join(CONTROLLERS)} (default all)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="seconds per run (default 40, 16 with --quick)")
    p.add_argument("--horizon", type=int, default=None, metavar="N",
                   help="MPC horizon (default 20)")
    p.add_argument("--seed", type=int, default=None, help="seed of model errors and scenario "
                   "(default 0)")
    p.add_argument("--sensor-noise", choices=["off", "px4"], default=None,
                   help="state-estimate noise the controllers see: off (the true state, "
                   "default) or px4 (white noise, 1 sigma 2 cm position, 5 cm/s velocity, "
                   "0.5 deg attitude, 0.02 rad/s Euler rates; seeded by --seed). Metrics are "
                   "on the true state")
    p.add_argument("--estimator-delay", type=float, default=None, metavar="S",
                   help="[s] the state estimate lags the true state by this much (default 0)")
    p.add_argument("--trajectory-param", action="append", default=None, metavar="KEY=VALUE",
                   help="a parameter of the reference, e.g. speed_m_s=2 (circle) or "
                   "peak_speed_m_s=2 (figure8); VALUE is a TOML value (repeatable; replaces the "
                   "file's trajectory_params)")
    p.add_argument("--limits", choices=["paper", "airframe"], default=None,
                   help="velocity and Euler-rate limits of the MPC: paper (Sec. 4: 1 m/s, "
                   "pi/15 rad/s; default) or airframe (the simulated vehicle's PX4 limits: "
                   "3 m/s horizontal, 2 m/s up, 1.5 m/s down, 220/220/100 deg/s)")
    p.add_argument("--weights", choices=["product", "paper"], default=None,
                   help="MPC cost weights: product (default, tuned) or paper (eq. 26: Q = 10 I "
                   "on the input, R = I on the tracking error, no rate or terminal term)")
    p.add_argument("--plant", choices=["full", "paper"], default=None,
                   help="simulator plant: full (eq. 1 plus drag, flapping, hub force, motor lag; "
                   "default) or paper (eq. 1 only, rotors in [110, 860] rad/s)")
    p.add_argument("--learner", default=None, choices=list(LEARNER_PRESETS),
                   help="the learner of pmpc and frozen_nn_mpc (default product: closed-form "
                   "least squares on the nominal model's residual; paper: eq. 6 state target, "
                   "sigmoid features, gradient rule 10)")
    p.add_argument("--ablate", default=None, metavar="LAYER,...",
                   help=f"switch layers of pmpc off: {','.join(ABLATIONS)} ('none': all on, "
                   "the default)")
    p.add_argument("--config", type=Path, default=None,
                   help="TOML file with an [experiment] table of ExperimentConfig fields "
                   "(flags given on the command line win)")
    p.add_argument("--out", type=Path, default=Path("out/reproduce"), metavar="DIR",
                   help="output directory (default out/reproduce)")
    p.add_argument("--quick", action="store_true",
                   help="short run for CI: 16 s, pmpc and nominal_mpc unless --controllers given")
    p.set_defaults(func=run)


#: flag (argparse dest) -> ExperimentConfig field, for the flags that map one to one
_FLAG_FIELDS = {"scenario": "scenario", "trajectory": "trajectory", "interface": "interface",
                "horizon": "horizon", "seed": "seed", "duration": "duration_s",
                "sensor_noise": "sensor_noise", "estimator_delay": "estimator_delay_s",
                "limits": "limits", "weights": "weights", "plant": "plant"}


def config_from_args(args: argparse.Namespace) -> Any:
    """Return the ExperimentConfig of parsed arguments: given flags, then the TOML, then defaults.

    ``--quick`` sets 16 s (unless ``--duration``), pmpc and nominal_mpc (unless
    ``--controllers``) and a 10 s frozen-network training flight (unless the file sets one).
    """
    from pmpc_offboard.config import dataclass_from_dict, load_toml
    from pmpc_offboard.experiment.reproduce import ExperimentConfig, controllers_from_arg

    table: dict[str, Any] = {}
    if args.config is not None:
        table = dict(load_toml(args.config).get("experiment", {}))
    if args.quick:
        table.setdefault("frozen_training_s", 10.0)
        table["duration_s"] = 16.0
        table["controllers"] = ["pmpc", "nominal_mpc"]
    for flag, name in _FLAG_FIELDS.items():
        value = getattr(args, flag, None)
        if value is not None:
            table[name] = value
    if args.controllers is not None:
        table["controllers"] = list(controllers_from_arg(args.controllers))
    if args.trajectory_param is not None:
        table["trajectory_params"] = dict(param_from_arg(p) for p in args.trajectory_param)
    if args.learner is not None:
        table["learner"] = args.learner
    if args.ablate is not None:
        table["ablate"] = list(names_from_arg(args.ablate))
    return dataclass_from_dict(ExperimentConfig, table, "experiment")


def param_from_arg(text: str) -> tuple[str, Any]:
    """Return (key, value) of a ``KEY=VALUE`` flag; VALUE a TOML value (2, [0, 0, -1], "x")."""
    import tomllib

    from pmpc_offboard.errors import ConfigError

    key, sep, value = text.partition("=")
    if not sep or not key.strip():
        raise ConfigError(f"--trajectory-param {text!r}: expected KEY=VALUE")
    try:
        parsed = tomllib.loads(f"v = {value.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        parsed = value.strip()  # a bare word: a string
    return key.strip(), parsed


def run(args: argparse.Namespace) -> int:
    """Run the experiment with a rich progress bar; return 0."""
    from rich.console import Console

    from pmpc_offboard.experiment.reproduce import run_experiment

    cfg = config_from_args(args)
    console = Console(stderr=True)
    with progress_bars(console, complete_at_end=True) as progress:
        summary = run_experiment(cfg, args.out, progress)
    console.print((args.out / "results.md").read_text())
    n_fig = len(summary["figures"])
    console.print(f"wrote {args.out}/summary.json, results.md and {n_fig} figures")
    return 0
