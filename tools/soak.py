#!/usr/bin/env python3
"""Long reliability runs: fault table, link faults, restart soak and a fuzzed-frame loopback soak.

    python tools/soak.py                       # everything (about 15-17 min on a laptop)
    python tools/soak.py --frames 100000 --rate 2000 --signed
    python tools/soak.py --skip-soak           # only the solver / learner fault table
    python tools/soak.py --link-faults         # + daemon flights through an impaired link
    python tools/soak.py --skip-faults --skip-soak --restarts 20 --restart-kinds sigkill
                                               # only the SIGKILL restart soak (~1 min)
    python tools/soak.py --skip-faults --skip-soak --restarts 20 --restart-kinds resume
                                               # only the resume soak (~5 min)
    python tools/soak.py --restarts 0          # no restart soak

The restart soak (``pmpc_offboard.reliability.restarts``): K daemons started one after the
other against the same simulated vehicle; ``sigkill`` kills each (the vehicle stays in PX4's
offboard-loss hold, restarted daemons must refuse to arm it again), ``graceful`` sends SIGTERM
while tracking (the daemon lands; the next one flies a new flight, ~18 s per daemon),
``resume`` SIGKILLs each daemon while tracking and restarts it with ``--resume-airborne``: it
must take the holding vehicle back (OFFBOARD, track again) without a second arm; the last one
lands (~13 s per daemon).

Exit status 0 only if every run survived (no crash, no non-finite setpoint, no data lost).
Thin over ``pmpc_offboard.reliability.suite``.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from pmpc_offboard.errors import ConfigError
from pmpc_offboard.reliability.faults.cases import standard_cases
from pmpc_offboard.reliability.soak import SoakConfig
from pmpc_offboard.reliability.suite import (
    fault_section,
    fuzz_section,
    link_fault_section,
    restart_section,
)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--frames", type=int, default=100_000, help="bad datagrams in the soak")
    p.add_argument("--rate", type=float, default=2000.0, help="fuzz datagrams per second")
    p.add_argument("--signed", action="store_true", help="MAVLink 2 signing on both ends")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--duration", type=float, default=4.0, help="in-process run length [s]")
    p.add_argument("--skip-soak", action="store_true")
    p.add_argument("--skip-faults", action="store_true")
    p.add_argument("--link-faults", action="store_true",
                   help="also fly the daemon through each link impairment (~20 s each)")
    p.add_argument("--restarts", type=int, default=20, metavar="K",
                   help="daemon restarts per kind against one vehicle (0: skip; default 20)")
    p.add_argument("--restart-kinds", default="sigkill,graceful,resume",
                   help="comma-separated: sigkill, graceful, resume (default all three)")
    p.add_argument("--restart-scenario", default="nominal",
                   help="simulator scenario of the restart soak (e.g. wind)")
    p.add_argument("--restart-out", metavar="DIR",
                   help="keep every daemon's flight directory under DIR (default: temporary)")
    p.add_argument("-v", "--verbose", action="store_true")
    a = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO if a.verbose else logging.CRITICAL,
                        format="%(levelname)s %(name)s: %(message)s")
    ok = True
    if not a.skip_faults:
        ok &= fault_section(standard_cases(a.duration), emit=print)
    if a.link_faults:
        ok &= link_fault_section(3.0, emit=print)
    if a.restarts > 0:
        try:
            ok &= restart_section(a.restarts, a.restart_kinds.split(","), seed=a.seed,
                                  scenario=a.restart_scenario,
                                  out_dir=Path(a.restart_out) if a.restart_out else None,
                                  emit=print)
        except ConfigError as exc:
            p.error(str(exc))
    if not a.skip_soak:
        ok &= fuzz_section(SoakConfig(frames=a.frames, rate_hz=a.rate, signed=a.signed,
                                      seed=a.seed), emit=print)
    print("\nRESULT:", "all survived" if ok else "FAILURES")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
