"""The sections of tools/soak.py (``reliability.suite``): what they emit and how they judge."""

from __future__ import annotations

import math

from pmpc_offboard.reliability.faults.cases import InProcessCase
from pmpc_offboard.reliability.faults.clock import FaultWindow
from pmpc_offboard.reliability.suite import fault_section


def test_fault_section_tables_each_case_against_its_clean_reference() -> None:
    # GIVEN a clean nominal run and a NaN QP solution for 0.1 s, each 0.6 s long
    cases = [InProcessCase("clean_nominal", duration_s=0.6),
             InProcessCase("qp_nan_short", "qp", "nan", (FaultWindow(0.2, 0.3),),
                           duration_s=0.6)]
    lines: list[str] = []
    # WHEN the section runs THEN it survived: no setpoint was ever non-finite
    assert fault_section(cases, emit=lines.append)
    assert lines[0].startswith("in-process faults (") and lines[-1] == ""
    table = lines[1].split("\n")
    assert table[0].split()[:3] == ["case", "injected", "worst"] and len(table) == 2 + 2
    clean_row, fault_row = table[2].split(), table[3].split()
    # the clean run has no reference of its own; the faulted one is compared with it
    assert clean_row[0] == "clean_nominal" and clean_row[1] == "0" and clean_row[5] == "nan"
    assert fault_row[0] == "qp_nan_short" and int(fault_row[1]) == 5
    assert float(fault_row[5]) == float(clean_row[4]) and math.isfinite(float(fault_row[5]))
    assert "fallback_previous=5" in table[3]
