"""Log replay: readers (ULog, tlog, CSV, flight directories) -> uniform ``FlightSeries``.

``read_log(path)`` detects the format from the content; ``FlightSeries.transitions(segment)``
gives the (S_{k-1}, U_{k-1}, S_k) pairs of eq. (7) as Alg. 3 would have stored them online.
"""

from pmpc_offboard.replay.build import build_series
from pmpc_offboard.replay.detect import detect_format, read_log
from pmpc_offboard.replay.timeseries import (
    MODES,
    Channel,
    FlightSeries,
    RawLog,
    Segment,
    SeriesConfig,
)

__all__ = [
    "MODES",
    "Channel",
    "FlightSeries",
    "RawLog",
    "Segment",
    "SeriesConfig",
    "build_series",
    "detect_format",
    "read_log",
]
