r"""Find a log's format from its content (not its name) and read it into a ``FlightSeries``.

- ULog: starts with the magic ``ULog\\x01\\x12\\x35``;
- tlog: an 8-byte time stamp followed by a MAVLink magic (0xFE v1 / 0xFD v2), and again at the
  next record;
- CSV: a text header line of column names;
- a directory: the project's flight directory (a controller CSV log, else its ``.tlog``, else a
  ``.ulg``) or a PX4 per-topic CSV export.
"""

from __future__ import annotations

import logging
import re
from pathlib import Path

from pmpc_offboard.errors import LogFormatError
from pmpc_offboard.link.tlog_io import record_pair_at
from pmpc_offboard.replay.csvlog import _topic_csvs, read_csv, read_topic_csv_dir
from pmpc_offboard.replay.timeseries import FlightSeries, SeriesConfig
from pmpc_offboard.replay.tlog import read_tlog
from pmpc_offboard.replay.ulog import ULOG_MAGIC, read_ulog

_LOG = logging.getLogger(__name__)

FORMAT_ULOG = "ulog"
FORMAT_TLOG = "tlog"
FORMAT_CSV = "csv"
FORMAT_FLIGHT_DIR = "flight-dir"
FORMAT_PX4_CSV = "px4-csv"

#: Controller-log names looked for first in a flight directory (the service's recorder).
CONTROLLER_LOG_NAMES = ("controller.csv", "controller_log.csv", "control.csv", "ticks.csv")


def _looks_like_tlog(head: bytes) -> bool:
    """Return True if two consecutive tlog records start within the first bytes.

    A record is an 8-byte time stamp and a MAVLink frame; a capture may start mid-record, so
    the first few hundred offsets are tried.
    """
    if len(head) < 9:
        return False
    return any(record_pair_at(head, j) for j in range(min(len(head) - 9, 512)))


def _looks_like_csv(head: bytes) -> bool:
    try:
        line = head.decode("utf-8").splitlines()[0] if head else ""
    except UnicodeDecodeError:
        return False
    return "," in line and re.search(r"[A-Za-z_]", line) is not None


def detect_format(path: str | Path) -> str:
    """Return the format of a log file or directory: ulog, tlog, csv, px4-csv or flight-dir.

    Raises ``LogFormatError`` for a missing path, an empty file or unknown content.
    """
    p = Path(path)
    if not p.exists():
        raise LogFormatError(f"{p}: no such file or directory")
    if p.is_dir():
        if _topic_csvs(p):
            return FORMAT_PX4_CSV
        return FORMAT_FLIGHT_DIR
    with p.open("rb") as f:
        head = f.read(4096)
    if not head:
        raise LogFormatError(f"{p}: the file is empty (0 bytes); nothing to replay")
    if head.startswith(ULOG_MAGIC):
        return FORMAT_ULOG
    if head.startswith(b"ULog"):
        raise LogFormatError(f"{p}: ULog magic with an unknown version byte; not readable")
    if _looks_like_tlog(head):
        return FORMAT_TLOG
    if _looks_like_csv(head):
        return FORMAT_CSV
    raise LogFormatError(
        f"{p}: unknown log format (not ULog, not a MAVLink .tlog, not CSV with a header line);"
        f" first bytes {head[:12].hex()}"
    )


def _flight_dir_member(d: Path) -> tuple[str, Path]:
    """Return (format, file) of the log a flight directory is replayed from."""
    for name in CONTROLLER_LOG_NAMES:
        if (d / name).is_file():
            return FORMAT_CSV, d / name
    for pattern, fmt in (("*.tlog", FORMAT_TLOG), ("*.ulg", FORMAT_ULOG), ("*.csv", FORMAT_CSV)):
        files = sorted(d.glob(pattern))
        if files:
            return fmt, files[0]
    raise LogFormatError(
        f"{d}: a directory without a flight log (looked for {', '.join(CONTROLLER_LOG_NAMES)},"
        " *.tlog, *.ulg, *.csv)"
    )


def _flight_dir_interface(d: Path) -> str:
    """Return the control interface a flight directory's summary/config names (default attitude)."""
    for name in ("summary.json", "config.toml", "flight.toml", "config.json"):
        f = d / name
        if f.is_file():
            m = re.search(
                r"""["']?interface["']?\s*[:=]\s*["'](attitude|rates)["']""",
                f.read_text(errors="replace"),
            )
            if m:
                return m.group(1)
    return "attitude"


def read_log(
    path: str | Path,
    rate_hz: float = 50.0,
    include_ground: bool = False,
    cfg: SeriesConfig | None = None,
) -> FlightSeries:
    """Return the ``FlightSeries`` of any supported log, its format detected from its content.

    ``rate_hz`` is the uniform output rate, ``include_ground`` keeps ground/bench segments; a
    full ``cfg`` overrides both. Raises ``LogFormatError`` with a clear message for empty,
    truncated, unknown or stateless logs.
    """
    cfg = cfg or SeriesConfig(rate_hz=rate_hz, include_ground=include_ground)
    p = Path(path)
    fmt = detect_format(p)
    interface = "attitude"
    if fmt == FORMAT_FLIGHT_DIR:
        interface = _flight_dir_interface(p)
        fmt, p = _flight_dir_member(p)
        if fmt == FORMAT_CSV:
            detect_format(p)  # empty / garbage members get the same clear message
    if fmt == FORMAT_PX4_CSV:
        return read_topic_csv_dir(p, cfg)
    if fmt == FORMAT_ULOG:
        return read_ulog(p, cfg)
    if fmt == FORMAT_TLOG:
        return read_tlog(p, cfg)
    return read_csv(p, cfg, interface=interface)
