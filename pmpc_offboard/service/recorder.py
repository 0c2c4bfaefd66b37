"""The per-tick controller log: one CSV row per control tick, flushed per row (crash-safe).

The flight's other recorder, the raw MAVLink ``.tlog`` (``TlogRecorder``), sits beside it. Columns
are stable and named with units (``pandas.read_csv`` reads the file as is); ``nan`` marks an absent
value.
"""

from __future__ import annotations

import contextlib
import csv
import logging
import math
import struct
from dataclasses import dataclass, fields
from pathlib import Path
from typing import IO, Any

import numpy as np

from pmpc_offboard.algorithm.layout import STATE_NAMES

log = logging.getLogger(__name__)

#: .tlog frame prefix: 8-byte big-endian µs since the Unix epoch.
_TLOG_STAMP = struct.Struct(">Q")

@dataclass(frozen=True)
class TickRecord:
    """What one control tick did (SI units; NED; vehicle time)."""

    #: [s] vehicle time of the state used.
    t_vehicle_s: float
    #: [s] trajectory time (nan outside tracking).
    t_traj_s: float
    #: supervisor phase and vehicle flight mode at the tick.
    phase: str
    mode: str
    #: vehicle armed / in air (HEARTBEAT, EXTENDED_SYS_STATE) at the tick.
    armed: bool
    in_air: bool
    #: the vehicle was in OFFBOARD, so ``u_sent`` is what flew it (else PX4 ignored it)
    offboard: bool
    #: loop mode: ``track`` (MPC), ``hover`` (pre-stream / hold), ``stale_hold``.
    kind: str
    #: state S (12) used.
    state: tuple[float, ...]
    #: [m] reference position (NED) at the tick.
    ref_pos_ned_m: tuple[float, float, float]
    #: controller output before and after the safety filter.
    u_raw: tuple[float, float, float, float]
    u_sent: tuple[float, float, float, float]
    #: safety flags (``SafetyFlag`` bits).
    safety_flags: int
    #: MPC status name, model source/version, one-step prediction error [m], pool size.
    status: str
    model_source: str
    model_version: int
    pred_err_m: float
    pool_size: int
    #: [ms] MPC step time (wall) and tick latency (telemetry received -> setpoint sent).
    step_ms: float
    latency_ms: float
    #: [s] vehicle-time ages of the position and attitude parts of the state.
    pos_age_s: float
    att_age_s: float
    #: True if the tick's latency exceeded the control period.
    deadline_miss: bool
    #: [s, vehicle time] sample -> in-effect delay d_k of ``u_sent``: the delay with which the
    #: experience pool takes this input to have acted (``ParallelMPC.step``'s next
    #: ``applied_delay_s``; ``input_delay.InputDelay.note``). 0.0 without delay compensation
    #: (lockstep); nan where nothing was sent by a step or hover tick (``stale_hold``,
    #: ``not_sent``). A replay rebuilds the pool's delayed transitions from it.
    input_delay_s: float = math.nan


def _columns() -> list[str]:
    cols: list[str] = []
    for f in fields(TickRecord):
        if f.name == "state":
            cols += list(STATE_NAMES)
        elif f.name == "ref_pos_ned_m":
            cols += ["ref_x_n_m", "ref_y_e_m", "ref_z_d_m"]
        elif f.name in ("u_raw", "u_sent"):
            cols += [f"{f.name}_{i}" for i in range(4)]
        else:
            cols.append(f.name)
    return cols


#: CSV header of the controller log.
COLUMNS: tuple[str, ...] = tuple(_columns())


def _fmt(v: Any) -> str:
    if isinstance(v, bool):
        return "1" if v else "0"
    if isinstance(v, float | np.floating):
        return "nan" if not math.isfinite(float(v)) else repr(float(v))
    return str(v)


class ControllerLog:
    """Append-only CSV of :class:`TickRecord` rows; ``flush`` after every row.

    Opening happens in :meth:`open`, never in the constructor (STYLE: no I/O in constructors).
    """

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self._fh: IO[str] | None = None
        self._writer: Any = None
        #: rows written.
        self.rows = 0
        #: why recording stopped early (e.g. the disk is full), or None while it records.
        self.failed: str | None = None

    def open(self) -> None:
        """Create the file (and its directory) and write the header."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh = self.path.open("w", newline="", encoding="utf-8")
        self._writer = csv.writer(self._fh)
        self._writer.writerow(COLUMNS)
        self._fh.flush()

    def write(self, rec: TickRecord) -> None:
        """Append one row and flush it to the OS."""
        if self._fh is None:
            return
        row: list[str] = []
        for f in fields(TickRecord):
            v = getattr(rec, f.name)
            if isinstance(v, tuple):
                row += [_fmt(x) for x in v]
            else:
                row.append(_fmt(v))
        try:
            self._writer.writerow(row)
            self._fh.flush()
        except OSError as exc:
            # Disk full or gone: the flight matters more than its log. Stop recording, say so
            # once, keep what was written (every row up to here was flushed).
            self.failed = f"{type(exc).__name__}: {exc}"
            log.warning("controller log %s: recording stopped (%s); the flight goes on",
                        self.path, self.failed)
            self._abandon()
            return
        self.rows += 1

    def _abandon(self) -> None:
        fh, self._fh = self._fh, None
        if fh is not None:
            with contextlib.suppress(OSError):
                fh.close()

    def close(self) -> None:
        """Flush and close (idempotent; a full disk is logged, not raised)."""
        if self._fh is not None:
            try:
                self._fh.flush()
                self._fh.close()
            except OSError as exc:
                self.failed = self.failed or f"{type(exc).__name__}: {exc}"
                log.warning("controller log %s: final flush failed (%s)", self.path, exc)
            self._fh = None

    def __enter__(self) -> ControllerLog:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class TlogRecorder:
    """The raw MAVLink link, both directions, as a standard ``.tlog`` (docs/px4-protocol.md).

    Each frame is written as an 8-byte big-endian timestamp (µs since the Unix epoch) followed
    by the frame's bytes, the format pymavlink's ``mavlogfile``, MAVExplorer and QGroundControl
    read. Frames are buffered and flushed to the OS at least every ``flush_interval_s`` (and on
    close), so a flight killed with SIGKILL leaves a file readable up to its last flush. A full
    disk stops the recording with one warning; the flight goes on. Plug :meth:`hook` into the
    link's ``frame_hook``.
    """

    def __init__(self, path: Path, flush_interval_s: float = 0.5) -> None:
        self.path = Path(path)
        self.flush_interval_s = flush_interval_s
        self._fh: IO[bytes] | None = None
        self._last_flush_us = 0
        #: frames written, by direction.
        self.frames = {"in": 0, "out": 0}
        #: why recording stopped early, or None.
        self.failed: str | None = None

    def open(self) -> None:
        """Create the file (and its directory)."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh = self.path.open("wb")

    def hook(self, direction: str, frame: bytes, t_unix_us: int) -> None:
        """Append one frame (the link's ``frame_hook`` signature)."""
        fh = self._fh
        if fh is None:
            return
        try:
            fh.write(_TLOG_STAMP.pack(int(t_unix_us)) + frame)
            if t_unix_us - self._last_flush_us >= self.flush_interval_s * 1e6:
                fh.flush()
                self._last_flush_us = int(t_unix_us)
        except OSError as exc:
            self.failed = f"{type(exc).__name__}: {exc}"
            log.warning("tlog %s: recording stopped (%s); the flight goes on", self.path,
                        self.failed)
            self._fh = None
            with contextlib.suppress(OSError):
                fh.close()
            return
        self.frames[direction] = self.frames.get(direction, 0) + 1

    def close(self) -> None:
        """Flush and close (idempotent; a full disk is logged, not raised)."""
        fh, self._fh = self._fh, None
        if fh is None:
            return
        try:
            fh.flush()
            fh.close()
        except OSError as exc:
            self.failed = self.failed or f"{type(exc).__name__}: {exc}"
            log.warning("tlog %s: final flush failed (%s)", self.path, exc)
