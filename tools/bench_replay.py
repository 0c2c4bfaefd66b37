"""Replay throughput benchmark: read + resample speed of logs against their flight duration.

Usage: python tools/bench_replay.py [LOG ...] [--rate 50] [--repeats 3] [--json OUT]
(default: the real fixtures in tests/fixtures/flightlogs/).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

from pmpc_offboard.replay.bench import measure_read

FIXTURES = Path(__file__).resolve().parents[1] / "tests" / "fixtures" / "flightlogs"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("logs", nargs="*", type=Path)
    ap.add_argument("--rate", type=float, default=50.0, help="uniform rate in Hz")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", type=Path, default=None, help="write the results here")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    logs = args.logs or sorted(p for p in FIXTURES.iterdir() if p.suffix in (".ulg", ".tlog"))
    rows = [measure_read(p, args.rate, args.repeats) for p in logs]
    print(f"{'log':34s} {'fmt':5s} {'flight s':>9s} {'air s':>7s} {'wall s':>7s} {'x real':>8s}")
    for r in rows:
        name = Path(r.path).name[:34]
        print(
            f"{name:34s} {r.format:5s} {r.flight_s:9.1f} {r.airborne_s:7.1f} {r.wall_s:7.3f}"
            f" {r.speedup:8.0f}"
        )
    if args.json:
        args.json.write_text(json.dumps([r.as_dict() for r in rows], indent=2))
    return 0 if all(r.speedup >= 20.0 for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
