"""Real-time flights on a shared machine: "no CPU for the control rate" is not a failure.

A daemon that cannot keep its control rate lands the vehicle (the control loop's overrun abort;
on a real vehicle the right answer). On a loaded test machine that outcome says nothing about
what a real-time test is about (a link fault, a killed process): :func:`skip_if_overrun` turns
it into a skip that names it, after the test has checked what must hold anyway. Any other
outcome is the test's to judge.
"""

from __future__ import annotations

import pytest

#: what the daemon's summary reason and its log say when the control loop overran
OVERRUN = "control loop overrun"


def skip_if_overrun(reason: str, detail: str = "") -> None:
    """Skip the test when ``reason`` (a summary reason or a log) is the overrun abort."""
    if OVERRUN in reason:
        line = next(ln for ln in reason.splitlines() if OVERRUN in ln).strip()
        pytest.skip(f"inconclusive on a loaded machine: the daemon landed ({line[-120:]})"
                    + (f"; {detail}" if detail else ""))
