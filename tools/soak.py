#!/usr/bin/env python3
"""Long reliability runs of issue #7: in-process fault suite, >= 100,000-frame loopback soak,
repeated daemon restarts against one flying vehicle.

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
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import math
import sys
import time

from pmpc_offboard.reliability.faults.cases import run_inprocess_case, standard_cases
from pmpc_offboard.reliability.faults.outcome import format_fault_table
from pmpc_offboard.reliability.soak import SoakConfig, format_soak, run_soak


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
        t0 = time.perf_counter()
        outcomes = []
        clean: dict[bool, float] = {}
        for case in standard_cases(a.duration):
            res = run_inprocess_case(case, clean.get(case.learning, math.nan))
            if case.target == "none" and case.name.startswith("clean"):
                clean[case.learning] = res.outcome.rmse_m
            outcomes.append(res.outcome)
            ok &= res.outcome.non_finite_setpoints == 0
        print(f"in-process faults ({time.perf_counter() - t0:.0f} s):")
        print("\n".join(format_fault_table(outcomes)))
        print()
    if a.link_faults:
        import tempfile
        from pathlib import Path

        from pmpc_offboard.reliability.daemon_faults import (
            format_link_table,
            run_link_fault,
            standard_link_cases,
        )

        link_out = []
        with tempfile.TemporaryDirectory() as tmp:
            for i, lcase in enumerate(standard_link_cases(3.0)):
                link_out.append(asyncio.run(run_link_fault(lcase, Path(tmp) / str(i))))
        print("daemon link faults (3 s hover track; RMSE against the clean run):")
        print("\n".join(format_link_table(link_out)))
        print()
        ok &= all(o.arm_events == 1 and o.offboard_entries == 1 and o.landed_disarmed
                  for o in link_out)
    if a.restarts > 0:
        from pathlib import Path

        from pmpc_offboard.errors import ConfigError
        from pmpc_offboard.reliability.restarts.report import (
            format_restart_row,
            format_restart_table,
        )
        from pmpc_offboard.reliability.restarts.runner import run_restart_soak
        from pmpc_offboard.reliability.restarts.scenario import RestartSoakConfig

        try:
            rcfgs = [RestartSoakConfig(restarts=a.restarts, kind=kind.strip(), seed=a.seed,
                                       scenario=a.restart_scenario)
                     for kind in a.restart_kinds.split(",") if kind.strip()]
        except ConfigError as exc:
            p.error(str(exc))
        rows = []
        for rcfg in rcfgs:
            kind = str(rcfg.kind)
            rdir = Path(a.restart_out) / kind if a.restart_out else None
            rrep = asyncio.run(run_restart_soak(rcfg, rdir))
            print("\n".join(format_restart_table(rrep)))
            print()
            rows.append(format_restart_row(rrep))
            ok &= rrep.ok
        print("daemon restart soak:")
        print("\n".join(rows))
        print()
    if not a.skip_soak:
        rep = asyncio.run(run_soak(SoakConfig(frames=a.frames, rate_hz=a.rate, signed=a.signed,
                                              seed=a.seed)))
        print("\n".join(format_soak(rep)))
        ok &= rep.survived
    print("\nRESULT:", "all survived" if ok else "FAILURES")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
