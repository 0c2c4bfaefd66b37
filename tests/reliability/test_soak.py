"""Fuzzed-frame soak, short CI versions: a flying pair under a 10x flood of bad frames.

The long version (>= 100,000 bad frames) is ``tools/soak.py``.
"""

from __future__ import annotations

import pytest

from pmpc_offboard.reliability.fuzz import FrameKind
from pmpc_offboard.reliability.soak import SoakConfig, format_soak, run_soak

pytestmark = [pytest.mark.integration, pytest.mark.timeout(90)]

#: vehicle-side kinds that are valid frames the vehicle may accept (replays of our setpoints)
REPLAYS = (FrameKind.DUPLICATE.value, FrameKind.REORDERED.value)


def _kernel_kept_up(report) -> None:
    """Skip a run in which the kernel dropped datagrams before anyone could count them.

    Counts of dropped frames can then not match the fuzzer's (a loaded machine); the
    survival checks before this call hold anyway.
    """
    if report.kernel_rcvbuf_errors:
        pytest.skip(f"kernel dropped {report.kernel_rcvbuf_errors} datagrams: machine overloaded")


def _accounting(report) -> None:
    """Every bad datagram that reached a receiver is counted by reason (one datagram >= 1)."""
    to_drop_v = sum(v for k, v in report.fuzzed_vehicle.items() if k not in REPLAYS)
    assert sum(report.vehicle_drops.values()) >= to_drop_v, format_soak(report)
    ctl = sum(v for k, v in report.controller_drops.items() if k != "not_connected")
    assert ctl >= sum(report.fuzzed_controller.values()), format_soak(report)


async def test_short_soak_unsigned_flies_through_and_counts_every_drop():
    # GIVEN a pair holding position in OFFBOARD, WHEN 6,000 bad datagrams arrive at 2,000/s
    # (20x the 2 x 50 Hz of legitimate traffic)
    r = await run_soak(SoakConfig(frames=6000, rate_hz=2000.0, settle_s=0.5, seed=1))
    # THEN no crash, no failsafe, still OFFBOARD, holding within 0.5 m, no bad setpoint sent
    assert r.survived, "\n".join(format_soak(r))
    assert r.frames_fuzzed == 6000
    assert r.non_finite_sent == 0 and r.out_of_limit_sent == 0
    _kernel_kept_up(r)
    # AND every kind was counted under its reason
    d = r.vehicle_drops
    for reason in ("bad_crc", "truncated", "non_finite", "rejected_setpoint", "wrong_target",
                   "unknown_message"):
        assert d[reason] > 0, (reason, d)
    _accounting(r)
    # AND each well-formed bad setpoint is counted exactly once under its own reason
    assert d["non_finite"] == r.fuzzed_vehicle[FrameKind.NON_FINITE.value], d
    assert d["wrong_target"] == r.fuzzed_vehicle[FrameKind.WRONG_TARGET.value], d
    assert d["rejected_setpoint"] == r.fuzzed_vehicle[FrameKind.OUT_OF_RANGE.value], d


async def test_short_soak_signed_drops_every_unsigned_frame():
    # GIVEN both ends signing (the fuzzer has no key)
    r = await run_soak(SoakConfig(frames=4000, rate_hz=2000.0, settle_s=0.5, signed=True,
                                  seed=2))
    assert r.vehicle_failure is None and r.mode_end == "OFFBOARD" and r.failsafe is None
    assert r.non_finite_sent == 0 and r.out_of_limit_sent == 0
    _kernel_kept_up(r)
    # THEN every well-formed unsigned frame is dropped as 'unsigned', none as a setpoint
    valid_unsigned = sum(r.fuzzed_vehicle[k.value] for k in
                         (FrameKind.NON_FINITE, FrameKind.OUT_OF_RANGE, FrameKind.WRONG_TARGET))
    assert r.vehicle_drops["unsigned"] >= valid_unsigned
    assert r.vehicle_drops["non_finite"] == 0 and r.vehicle_drops["wrong_target"] == 0
    # AND none of our own setpoints was lost
    assert r.setpoints_lost == 0
    assert r.max_error_m < 0.5
    _accounting(r)


async def test_signed_vehicle_accepts_no_replayed_setpoint():
    r = await run_soak(SoakConfig(frames=2000, rate_hz=1000.0, settle_s=0.3, signed=True,
                                  seed=3))
    assert r.fuzzed_vehicle[FrameKind.DUPLICATE.value] > 0
    assert r.replays_accepted == 0
