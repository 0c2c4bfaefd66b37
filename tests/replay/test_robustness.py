"""Any cut or damage of a real log gives a FlightSeries or a LogFormatError, never a traceback."""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from pmpc_offboard.errors import LogFormatError
from pmpc_offboard.replay import FlightSeries, read_log
from tests.replay.conftest import DRONEKIT_TLOG, MOTOR_FAILURE_ULG

_ULG = MOTOR_FAILURE_ULG.read_bytes()
# 400 kB from the middle of the flight log, starting mid-record (as a capture may)
_TLOG = DRONEKIT_TLOG.read_bytes()[1_000_000:1_400_000]


def _read_bytes(data: bytes, suffix: str) -> FlightSeries | LogFormatError:
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / f"log{suffix}"
        p.write_bytes(data)
        try:
            return read_log(p)
        except LogFormatError as exc:
            return exc


@settings(max_examples=12, deadline=None, derandomize=True)
@given(cut=st.integers(min_value=0, max_value=len(_ULG)), seed=st.integers(0, 2**16))
def test_cut_or_damaged_ulog(cut: int, seed: int) -> None:
    data = bytearray(_ULG[:cut])
    rng = np.random.default_rng(seed)
    if len(data) > 1000 and seed % 2:
        off = int(rng.integers(16, len(data) - 100))
        data[off : off + 64] = rng.integers(0, 255, 64, dtype=np.uint8).tobytes()
    out = _read_bytes(bytes(data), ".ulg")
    assert isinstance(out, FlightSeries | LogFormatError)
    if isinstance(out, LogFormatError):
        assert str(out)  # a message, naming the file
    else:
        assert np.isfinite(out.state[out.segment_id >= 0]).all()


@settings(max_examples=12, deadline=None, derandomize=True)
@given(cut=st.integers(min_value=0, max_value=len(_TLOG)), seed=st.integers(0, 2**16))
def test_cut_or_damaged_tlog(cut: int, seed: int) -> None:
    data = bytearray(_TLOG[:cut])
    rng = np.random.default_rng(seed)
    if len(data) > 1000 and seed % 2:
        off = int(rng.integers(0, len(data) - 100))
        data[off : off + 64] = rng.integers(0, 255, 64, dtype=np.uint8).tobytes()
    out = _read_bytes(bytes(data), ".tlog")
    assert isinstance(out, FlightSeries | LogFormatError)
    if isinstance(out, LogFormatError):
        assert str(out)


def test_a_tlog_that_starts_mid_record_is_read(tmp_path: Path) -> None:
    p = tmp_path / "capture.bin"
    p.write_bytes(_TLOG)
    s = read_log(p)
    assert s.format == "tlog" and s.segment_list
    assert s.frames_skipped >= 1  # the leading partial record
