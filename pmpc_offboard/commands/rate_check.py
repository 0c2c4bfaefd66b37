"""``pmpc-offboard bench --check-rate``: the rate check with a live table, its files, its code."""

from __future__ import annotations

import argparse
import shlex
import sys
import time
from pathlib import Path
from typing import Any

from pmpc_offboard.commands.exit_codes import EXIT_FAILURE, EXIT_OK
from pmpc_offboard.errors import ConfigError

HELP = """\
check-rate: find the highest control rate this computer flies with fewer than 0.5 % of its tick
deadlines missed, with the learner training. It flies the real-time loopback (the built-in
simulator in its own process, paper scenario; the daemon over UDP with the parallel MPC in its
controller process) at the rates of --rates, climbing from the lowest until one fails, then
flies the highest passing rate once more (--no-confirm: not). Each flight takes about 16 s of
take-off plus --duration of tracking and a landing. --load busy-core / --one-core hold a load
condition for every flight. Writes DIR/rate_check.json and DIR/rate_check.md (per flight:
misses, tick latency and MPC step p50/p99, the daemon's start-up margin; the machine and its
load average). Fly at most the rate it reports, lower on a computer that also runs other work.

exit codes with --check-rate: 0 a rate passed (and is >= --require-rate if given), 1 no rate
passed (even the lowest missed too many deadlines) or the passing rate is below
--require-rate, 2 bad usage, 3 the simulator could not be reached."""


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Add the ``--check-rate`` options to ``bench``'s parser."""
    from pmpc_offboard.bench.rate_check import DEFAULT_DURATION_S, DEFAULT_LADDER_HZ

    g = p.add_argument_group("rate check (--check-rate)")
    g.add_argument("--check-rate", action="store_true",
                   help="run the rate check instead of the suite (see above)")
    g.add_argument("--rates", default=",".join(f"{r:g}" for r in DEFAULT_LADDER_HZ),
                   metavar="HZ,...", help="the candidate rates (default %(default)s)")
    g.add_argument("--duration", type=float, default=DEFAULT_DURATION_S, metavar="S",
                   help="tracking time per flight (default %(default)g s)")
    g.add_argument("--max-misses", type=float, default=0.5, metavar="PCT",
                   help="a flight passes below this percentage of missed ticks (default 0.5)")
    g.add_argument("--no-confirm", action="store_true",
                   help="do not fly the highest passing rate a second time")
    g.add_argument("--require-rate", type=float, default=None, metavar="HZ",
                   help="exit 1 unless the rate found is at least HZ (e.g. the rate you fly)")
    g.add_argument("--keep", type=Path, default=None, metavar="DIR",
                   help="keep every flight's directory (summary.json, controller.csv) under DIR")


def parse_rates(text: str) -> tuple[float, ...]:
    """Return the rates of a comma-separated ``--rates`` value; ConfigError if malformed."""
    try:
        rates = tuple(float(s) for s in text.split(",") if s.strip())
    except ValueError as exc:
        raise ConfigError(f"--rates must be numbers like 25,50,100, got {text!r}") from exc
    if not rates:
        raise ConfigError("--rates: give at least one rate")
    return rates


def config_from_args(args: argparse.Namespace, load: str) -> Any:
    """Return the ``RateCheckConfig`` of parsed arguments (ConfigError on a bad value)."""
    from pmpc_offboard.bench.rate_check import RateCheckConfig

    return RateCheckConfig(ladder_hz=parse_rates(args.rates), duration_s=args.duration,
                           miss_limit=args.max_misses / 100.0, confirm=not args.no_confirm,
                           load=load)


class _Status:
    """The live view: one row per flight flown, and the flight in progress with its time."""

    def __init__(self) -> None:
        self.rows: list[dict[str, Any]] = []
        self.flying: dict[str, Any] | None = None
        self.t_start = time.monotonic()

    def update(self, event: str, data: dict[str, Any]) -> None:
        if event == "flying":
            self.flying, self.t_start = data, time.monotonic()
        else:
            self.flying = None
            self.rows.append(data)

    def __rich__(self) -> Any:
        from rich.console import Group
        from rich.table import Table

        t = Table(title="rate check")
        for c in ("rate (Hz)", "run", "misses", "latency p50/p99 ms", "step p50/p99 ms",
                  "verdict"):
            t.add_column(c, justify="right")
        for r in self.rows:
            lat, st = r.get("tick_latency_ms") or {}, r.get("step_time_ms") or {}
            frac = r.get("deadline_miss_fraction")

            def ms(d: dict[str, Any], k: str) -> str:
                return "—" if d.get(k) is None else f"{d[k]:.1f}"

            t.add_row(f"{r['rate_hz']:g}", str(r["run"]),
                      "—" if frac is None else f"{r.get('deadline_misses')} ({100 * frac:.2f} %)",
                      f"{ms(lat, 'p50')} / {ms(lat, 'p99')}", f"{ms(st, 'p50')} / {ms(st, 'p99')}",
                      "[green]pass" if r["passed"] else "[red]fail")
        if self.flying is None:
            return t
        f = self.flying
        return Group(t, f"flying {f['rate_hz']:g} Hz (run {f['run']}) … "
                        f"{time.monotonic() - self.t_start:.0f} s")


def run(args: argparse.Namespace, load: str, fly_rate: Any = None) -> int:
    """Run the rate check, write its files, print the verdict; return the exit code.

    ``fly_rate``: the flight of one rate (tests pass a fake; None: the real loopback flight).
    """
    from rich.console import Console
    from rich.live import Live

    from pmpc_offboard.bench.rate_check import run_rate_check, write_outputs

    cfg = config_from_args(args, load)
    if args.require_rate is not None and args.require_rate <= 0:
        raise ConfigError(f"--require-rate must be > 0 Hz, got {args.require_rate}")
    console = Console(stderr=True)
    status = _Status()
    with Live(status, console=console, refresh_per_second=2, transient=False):
        result = run_rate_check(cfg, fly_rate=fly_rate, observer=status.update,
                                keep_dir=args.keep)
    result["command"] = shlex.join(["pmpc-offboard", *sys.argv[1:]])
    out = Path(args.out)
    write_outputs(result, out)
    verdict = result["verdict"]
    best = verdict["max_rate_hz"]
    console.print(f"[bold]{verdict['text']}[/bold]  (wrote {out / 'rate_check.json'} and "
                  f"{out / 'rate_check.md'})")
    if best is None:
        return EXIT_FAILURE
    if args.require_rate is not None and best < args.require_rate:
        console.print(f"[red]below the required {args.require_rate:g} Hz")
        return EXIT_FAILURE
    return EXIT_OK

