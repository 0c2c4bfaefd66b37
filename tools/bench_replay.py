"""Replay throughput benchmark: read + resample speed of logs against their flight duration.

Usage: python tools/bench_replay.py [LOG ...] [--rate 50] [--repeats 3] [--fit] [--json OUT]
(default: the real fixtures in tests/fixtures/flightlogs/). ``--fit`` also times the replay fit
(Alg. 3 pool + learner) on the logs that allow it. Exit status 0 when every log is read at least
20x faster than its flight. OpenBLAS threads are limited to 1 (the learner's small least-squares
solves are ~10x slower with thread oversubscription on 2 cores). Thin over
``pmpc_offboard.bench.replay_speed.replay_bench``.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy is imported

import argparse
import json
import logging
import sys
from pathlib import Path

from pmpc_offboard.bench.replay_speed import replay_bench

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
    rows, fits, ok = replay_bench(logs, args.rate, args.repeats, args.fit, emit=print)
    if args.json:
        out = {"read": [r.as_dict() for r in rows], "fit": [f.as_dict() for f in fits]}
        args.json.write_text(json.dumps(out, indent=2))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
