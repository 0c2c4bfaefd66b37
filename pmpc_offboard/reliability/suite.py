"""The long reliability runs of ``tools/soak.py``, section by section, each judged survived or not.

Sections: the in-process fault table (:func:`fault_section`), daemon flights through an
impaired link (:func:`link_fault_section`), repeated daemon restarts against one vehicle
(:func:`restart_section`) and the fuzzed-frame soak (:func:`fuzz_section`). Each emits its
table as text lines and returns True when every run survived (no crash, no non-finite
setpoint, no data lost, no second arm).
"""

from __future__ import annotations

import asyncio
import math
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path

from pmpc_offboard.reliability.faults.cases import InProcessCase, run_inprocess_case
from pmpc_offboard.reliability.faults.outcome import format_fault_table
from pmpc_offboard.reliability.soak import SoakConfig, format_soak, run_soak

Emit = Callable[[str], None]


def fault_section(cases: Sequence[InProcessCase], emit: Emit) -> bool:
    """Fly each in-process fault case and emit the table; True if no setpoint was non-finite.

    A clean case (target ``none``, name ``clean...``) is the RMSE reference of the cases with
    the same ``learning`` setting that follow it.
    """
    t0 = time.perf_counter()
    outcomes = []
    clean: dict[bool, float] = {}
    ok = True
    for case in cases:
        res = run_inprocess_case(case, clean.get(case.learning, math.nan))
        if case.target == "none" and case.name.startswith("clean"):
            clean[case.learning] = res.outcome.rmse_m
        outcomes.append(res.outcome)
        ok &= res.outcome.non_finite_setpoints == 0
    emit(f"in-process faults ({time.perf_counter() - t0:.0f} s):")
    emit("\n".join(format_fault_table(outcomes)))
    emit("")
    return ok


def link_fault_section(duration_s: float, emit: Emit) -> bool:
    """Fly the daemon through each standard link impairment; True if each landed cleanly.

    Clean: one arm, one OFFBOARD entry, landed and disarmed at the end.
    """
    from pmpc_offboard.reliability.daemon_faults import (
        format_link_table,
        run_link_fault,
        standard_link_cases,
    )

    link_out = []
    with tempfile.TemporaryDirectory() as tmp:
        for i, lcase in enumerate(standard_link_cases(duration_s)):
            link_out.append(asyncio.run(run_link_fault(lcase, Path(tmp) / str(i))))
    emit(f"daemon link faults ({duration_s:g} s hover track; RMSE against the clean run):")
    emit("\n".join(format_link_table(link_out)))
    emit("")
    return all(o.arm_events == 1 and o.offboard_entries == 1 and o.landed_disarmed
               for o in link_out)


def restart_section(restarts: int, kinds: Sequence[str], *, seed: int, scenario: str,
                    out_dir: Path | None, emit: Emit) -> bool:
    """Run the restart soak of each kind (K = ``restarts``); emit its tables; True if all ok.

    ``out_dir``: keep every daemon's flight directory under ``out_dir/<kind>`` (None:
    temporary). Raises ``ConfigError`` for a bad kind or scenario, before anything runs.
    """
    from pmpc_offboard.reliability.restarts.report import (
        format_restart_row,
        format_restart_table,
    )
    from pmpc_offboard.reliability.restarts.runner import run_restart_soak
    from pmpc_offboard.reliability.restarts.scenario import RestartSoakConfig, restart_kind

    rcfgs = [RestartSoakConfig(restarts=restarts, kind=restart_kind(kind.strip()), seed=seed,
                               scenario=scenario)
             for kind in kinds if kind.strip()]
    rows = []
    ok = True
    for rcfg in rcfgs:
        kind = str(rcfg.kind)
        rdir = Path(out_dir) / kind if out_dir else None
        rrep = asyncio.run(run_restart_soak(rcfg, rdir))
        emit("\n".join(format_restart_table(rrep)))
        emit("")
        rows.append(format_restart_row(rrep))
        ok &= rrep.ok
    emit("daemon restart soak:")
    emit("\n".join(rows))
    emit("")
    return ok


def fuzz_section(config: SoakConfig, emit: Emit) -> bool:
    """Run the fuzzed-frame soak and emit its table; True if the pair flew through it."""
    rep = asyncio.run(run_soak(config))
    emit("\n".join(format_soak(rep)))
    return rep.survived
