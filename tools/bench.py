"""Run the benchmark suite: ``python tools/bench.py --out DIR [--quick] [--only ITEM,...]``.

Thin wrapper of ``pmpc-offboard bench`` (``pmpc_offboard.commands.bench``); writes
DIR/bench.json and DIR/bench.md.
"""

from __future__ import annotations

import argparse
import logging
import sys

from pmpc_offboard.commands import bench as cli


def main(argv: list[str] | None = None) -> int:
    """Parse the arguments, run the suite and return its exit code."""
    parser = argparse.ArgumentParser(prog="tools/bench.py", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    cli.register(sub)
    args = parser.parse_args(["bench", *(sys.argv[1:] if argv is None else argv)])
    logging.basicConfig(level=logging.WARNING)
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
