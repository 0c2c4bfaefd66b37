"""A daemon's flight directory read back: controller.csv followed and checked, the tlog scanned."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np

from pmpc_offboard.reliability.restarts.records import LogCheck


class CsvTail:
    """Follow a growing controller.csv: the first ``track`` row's vehicle time."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._offset = 0
        self._rest = b""
        self._cols: list[str] | None = None
        self.first_track_t_s: float | None = None
        self.track_rows = 0

    def poll(self) -> None:
        """Read what was appended since the last poll."""
        try:
            with self.path.open("rb") as fh:
                fh.seek(self._offset)
                data = fh.read()
        except OSError:
            return
        self._offset += len(data)
        lines = (self._rest + data).split(b"\n")
        self._rest = lines.pop()
        for raw in lines:
            row = next(csv.reader([raw.decode("utf-8", errors="replace")]), [])
            if self._cols is None:
                self._cols = row
                continue
            if len(row) != len(self._cols):
                continue
            rec = dict(zip(self._cols, row, strict=True))
            if rec.get("phase") == "track":
                self.track_rows += 1
                if self.first_track_t_s is None:
                    self.first_track_t_s = float(rec["t_vehicle_s"])


def check_flight_dir(out_dir: Path, *, killed: bool) -> LogCheck:
    """Return whether ``out_dir``'s controller.csv and flight.tlog are readable.

    The csv must carry the recorder's header and every row must parse (numbers as floats);
    only a killed daemon may leave its last line cut short. The tlog is scanned with the replay
    scanner (``link.tlog_io.scan_tlog``): frames, no bad CRC or garbage; a cut last record is
    allowed for a killed daemon. summary.json is read when present.
    """
    from pmpc_offboard.link.tlog_io import last_record_unix_s, scan_tlog
    from pmpc_offboard.service.recorder import COLUMNS

    chk = LogCheck()
    text_cols = {"phase", "mode", "kind", "status", "model_source"}
    p = out_dir / "controller.csv"
    try:
        raw = p.read_text(encoding="utf-8")
        complete = raw.endswith("\n")
        lines = raw.split("\n")
        if complete:
            lines = lines[:-1]
        rows = list(csv.reader(lines))
        if not rows or tuple(rows[0]) != COLUMNS:
            raise ValueError("missing or wrong header")
        body = rows[1:]
        if not complete and body:
            chk.csv_cut = True
            if not killed:
                raise ValueError("last line cut short but the daemon was not killed")
            body = body[:-1]
        for i, row in enumerate(body):
            if len(row) != len(COLUMNS):
                raise ValueError(f"row {i + 1}: {len(row)} fields, expected {len(COLUMNS)}")
            for name, v in zip(COLUMNS, row, strict=True):
                if name not in text_cols:
                    float(v)
        chk.csv_rows = len(body)
        if body:
            chk.csv_last_t_s = float(body[-1][0])
    except (OSError, ValueError, csv.Error) as exc:
        chk.csv_error = f"{type(exc).__name__}: {exc}"
    tp = out_dir / "flight.tlog"
    try:
        scan = scan_tlog(tp.read_bytes())
        chk.tlog_frames = scan.frames_total
        chk.tlog_bad = scan.frames_skipped
        if scan.truncated_tail and not killed:
            chk.tlog_error = f"last record cut short ({scan.truncated_tail} bytes)"
        if scan.frames_total == 0:
            chk.tlog_error = "no MAVLink frame"
        data = tp.read_bytes()
        chk.tlog_last_unix_s = math.nan if scan.frames_total == 0 else last_record_unix_s(data)
    except OSError as exc:
        chk.tlog_error = f"{type(exc).__name__}: {exc}"
    sp = out_dir / "summary.json"
    if sp.exists():
        try:
            chk.summary = json.loads(sp.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            chk.csv_error = chk.csv_error or f"summary.json: {exc}"
    return chk


def first_phase_t_s(path: Path, phases: tuple[str, ...]) -> float:
    """Return the vehicle time [s] of a controller log's first row in ``phases`` (NaN: none)."""
    try:
        lines = path.read_text(encoding="utf-8").split("\n")[:-1]
    except OSError:
        return math.nan
    rows = list(csv.reader(lines))
    if not rows or "phase" not in rows[0] or "t_vehicle_s" not in rows[0]:
        return math.nan
    i_ph, i_t = rows[0].index("phase"), rows[0].index("t_vehicle_s")
    for r in rows[1:]:
        if len(r) == len(rows[0]) and r[i_ph] in phases:
            return float(r[i_t])
    return math.nan


def track_errors(path: Path) -> np.ndarray:
    """Return |pos - ref| [m] of every complete ``track`` row of a controller log."""
    try:
        lines = path.read_text(encoding="utf-8").split("\n")[:-1]
    except OSError:
        return np.zeros(0)
    rows = list(csv.reader(lines))
    if not rows:
        return np.zeros(0)
    cols = {c: i for i, c in enumerate(rows[0])}
    keys = ("x_n_m", "y_e_m", "z_d_m", "ref_x_n_m", "ref_y_e_m", "ref_z_d_m")
    if "phase" not in cols or not all(k in cols for k in keys):
        return np.zeros(0)
    out = []
    for r in rows[1:]:
        if len(r) != len(rows[0]) or r[cols["phase"]] != "track":
            continue
        v = [float(r[cols[k]]) for k in keys]
        out.append(math.dist(v[:3], v[3:]))
    return np.asarray(out)
