"""Replay throughput benchmark: read + resample speed of logs against their flight duration.

Usage: python tools/bench_replay.py [LOG ...] [--rate 50] [--repeats 3] [--fit] [--json OUT]
(default: the real fixtures in tests/fixtures/flightlogs/). ``--fit`` also times the replay fit
(Alg. 3 pool + learner) on the logs that allow it. OpenBLAS threads are limited to 1 (the
learner's small least-squares solves are ~10x slower with thread oversubscription on 2 cores).
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy is imported

import argparse
import json
import logging
import sys
from pathlib import Path

from pmpc_offboard.replay.bench import measure_fit, measure_read

FIXTURES = Path(__file__).resolve().parents[1] / "tests" / "fixtures" / "flightlogs"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("logs", nargs="*", type=Path)
    ap.add_argument("--rate", type=float, default=50.0, help="uniform rate in Hz")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--fit", action="store_true", help="also time the replay fit")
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
    fits = []
    if args.fit:
        from pmpc_offboard.errors import LogFormatError

        print(f"\n{'fit':34s} {'flight s':>9s} {'wall s':>7s} {'x real':>7s} {'learned m':>10s}"
              f" {'nominal m':>10s}")
        for p in logs:
            try:
                f = measure_fit(p, rate_hz=args.rate)
            except LogFormatError as exc:
                print(f"{Path(p).name[:34]:34s} skipped: {str(exc)[-60:]}")
                continue
            fits.append(f)
            print(f"{Path(p).name[:34]:34s} {f.flight_s:9.1f} {f.wall_s:7.2f} {f.speedup:7.1f}"
                  f" {f.learned_nstep_error:10.4f} {f.nominal_nstep_error:10.4f}")
    if args.json:
        out = {"read": [r.as_dict() for r in rows], "fit": [f.as_dict() for f in fits]}
        args.json.write_text(json.dumps(out, indent=2))
    return 0 if all(r.speedup >= 20.0 for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
