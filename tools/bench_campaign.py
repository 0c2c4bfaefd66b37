"""Per-cell overhead of the campaign engines: the same cells on the local pool and on Ray.

For every cell: latency = from the driver's submit to the driver's receipt of the record, and
the cell's own wall time measured inside the worker; overhead = latency - cell wall. Also the
engine's start (process pool / ray.init) and whether both engines gave the same seeded results
(exit status 0 only then). Thin over ``pmpc_offboard.bench.campaign_overhead.engine_overhead``.

    python tools/bench_campaign.py --cells 6 --duration 20 --workers 2 \
        > docs/results/campaign/engine_overhead.txt
"""

from __future__ import annotations

import argparse
import os
import sys

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

from pmpc_offboard.bench.campaign_overhead import engine_overhead


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cells", type=int, default=6)
    ap.add_argument("--duration", type=float, default=20.0, help="seconds per flight")
    ap.add_argument("--controller", default="pmpc")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args(argv)
    same = engine_overhead(args.cells, args.duration, args.controller, args.workers, emit=print)
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
