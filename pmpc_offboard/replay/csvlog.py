"""CSV readers: the project's controller log, generic state CSVs and PX4 per-topic exports.

Two CSV shapes are read:

1. **One table of state (and input) per row** — the project's controller log and any CSV export
   with a header line. Column names are matched case-insensitively, with an optional ``state_``,
   ``s_``, ``u_`` or ``cmd_`` prefix (see ``docs/INTERFACES.md``, replay):

   - time: ``t_s`` / ``time_s`` / ``time`` [s], ``time_boot_ms`` [ms], ``timestamp_us`` /
     ``time_usec`` / ``timestamp`` [µs];
   - position ``x_n_m, y_e_m, z_d_m`` (or ``x, y, z``), velocity ``vx_n_m_s, vy_e_m_s, vz_d_m_s``
     (or ``vx, vy, vz``), attitude ``roll_rad, pitch_rad, yaw_rad`` (or ``roll, pitch, yaw``) or
     ``qw, qx, qy, qz``; Euler-angle rates ``roll_rate_rad_s, pitch_rate_rad_s, yaw_rate_rad_s``
     (the layout's state) or FRD body rates ``p_rad_s, q_rad_s, r_rad_s`` (or ``p, q, r``);
   - input ``thrust_norm`` with ``roll_sp_rad, pitch_sp_rad, yaw_sp_rad`` (attitude interface)
     and/or ``p_sp_rad_s, q_sp_rad_s, r_sp_rad_s`` (rates interface);
   - reference ``ref_x_n_m, ref_y_e_m, ref_z_d_m, ref_yaw_rad`` (or ``sp_`` prefix);
   - flags ``airborne`` / ``in_air`` (1 = in the air) or ``landed``, and ``armed``.

   Rows that do not parse (a line cut by a crash, wrong number of fields) are skipped and counted.
   The project's controller log (``u_sent_0..3`` columns) is not resampled when its ticks are
   one control period apart: its recorded tick times are the time base and its rows the
   state as recorded (``ticks.tick_grid``), so a replay sees exactly the transitions the
   live experience pool stored; its ``input_delay_s`` column (real-time flights: when each
   row's input took effect) makes them the delayed transitions the pool stored
   (``ticks.tick_transitions``).

2. **PX4 per-topic CSVs** as written by ``ulog2csv`` (pyulog) and Flight Review:
   ``<log>_<topic>_<instance>.csv`` with ``timestamp`` [µs] and the topic's field names; they go
   through the same topic mapping as a ULog (``ulog.topics_to_raw``).
"""

from __future__ import annotations

import csv
import logging
import re
from pathlib import Path

import numpy as np

from pmpc_offboard.errors import LogFormatError
from pmpc_offboard.replay.build import build_series
from pmpc_offboard.replay.timeseries import (
    Channel,
    FlightSeries,
    RawLog,
    SeriesConfig,
)
from pmpc_offboard.replay.ulog import topics_to_raw

_LOG = logging.getLogger(__name__)

_PREFIXES = ("", "state_", "s_", "u_", "cmd_")
_TIME = (
    ("t_s", 1.0),
    ("t_vehicle_s", 1.0),
    ("time_s", 1.0),
    ("time", 1.0),
    ("time_boot_ms", 1e-3),
    ("timestamp_us", 1e-6),
    ("time_usec", 1e-6),
    ("time_us", 1e-6),
    ("timestamp", 1e-6),
)
_GROUPS: dict[str, tuple[tuple[str, ...], ...]] = {
    "pos": (("x_n_m", "y_e_m", "z_d_m"), ("x", "y", "z")),
    "vel": (("vx_n_m_s", "vy_e_m_s", "vz_d_m_s"), ("vx", "vy", "vz")),
    "euler": (("roll_rad", "pitch_rad", "yaw_rad"), ("roll", "pitch", "yaw")),
    "q": (("qw", "qx", "qy", "qz"), ("q_w", "q_x", "q_y", "q_z")),
    "eul_rates": (("roll_rate_rad_s", "pitch_rate_rad_s", "yaw_rate_rad_s"),),
    "rates": (("p_rad_s", "q_rad_s", "r_rad_s"), ("p", "q", "r")),
    "thrust": (("thrust_norm",), ("thrust",)),
    "att_sp": (("roll_sp_rad", "pitch_sp_rad", "yaw_sp_rad"),),
    "rates_sp": (("p_sp_rad_s", "q_sp_rad_s", "r_sp_rad_s"),),
    # The service's controller log (service/recorder.py): the input as sent, in its interface.
    "u_sent": (("u_sent_0", "u_sent_1", "u_sent_2", "u_sent_3"),),
    "pos_sp": (("ref_x_n_m", "ref_y_e_m", "ref_z_d_m"), ("sp_x_n_m", "sp_y_e_m", "sp_z_d_m")),
    "yaw_sp": (("ref_yaw_rad",), ("sp_yaw_rad",)),
    "airborne": (("airborne",), ("in_air",)),
    "landed": (("landed",),),
    "armed": (("armed",),),
    "offboard": (("offboard",),),
}
_TOPIC_CSV = re.compile(r"^.+_\d+\.csv$")
_PX4_TOPIC_HINT = "vehicle_local_position"


def _column_floats(col: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """Return (values, parsed-ok mask) of one CSV column of strings."""
    vals = np.full(len(col), np.nan)
    ok = np.ones(len(col), dtype=bool)
    for i, x in enumerate(col):
        t = x.strip().lower()
        if t in ("true", "yes"):
            vals[i] = 1.0
        elif t in ("false", "no"):
            vals[i] = 0.0
        elif t in ("", "nan", "none", "null"):
            pass
        else:
            try:
                vals[i] = float(t)
            except ValueError:
                ok[i] = False
    return vals, ok


def read_table(path: Path) -> tuple[list[str], np.ndarray, int]:
    """Return (header, values (n, k), rows skipped) of a CSV with a header line.

    Text columns (e.g. a flight phase name) become NaN. A row is skipped if it has the wrong
    number of fields or a non-number in a numeric column (a line cut by a crash). Raises
    ``LogFormatError`` if the file is empty or has no header.
    """
    header, vals, _, skipped = read_table_text(path)
    return header, vals, skipped


def read_table_text(path: Path) -> tuple[list[str], np.ndarray, dict[str, list[str]], int]:
    """Return ``read_table``'s (header, values, rows skipped) and the text columns.

    The text columns: {lower-case column name: its cells of the rows kept}, e.g. our
    controller log's ``kind``.
    """
    text = path.read_text(encoding="utf-8", errors="replace")
    if not text.strip():
        raise LogFormatError(f"{path}: the file is empty")
    reader = csv.reader(text.splitlines())
    header = [h.strip() for h in next(reader)]
    if not header or not any(re.search(r"[A-Za-z]", h) for h in header):
        raise LogFormatError(f"{path}: no CSV header line (expected column names)")
    k = len(header)
    rows: list[list[str]] = []
    skipped = 0
    for row in reader:
        if not row:
            continue
        if len(row) != k:
            skipped += 1
            continue
        rows.append(row)
    vals = np.full((len(rows), k), np.nan)
    row_ok = np.ones(len(rows), dtype=bool)
    text_cols: list[int] = []
    for j in range(k):
        col = [r[j] for r in rows]
        v, ok = _column_floats(col)
        # a text column (not used numerically) when at least half of its non-empty cells are no
        # number: empty cells say nothing (our log's ``status`` is empty on every hover row)
        n_text = int((~ok).sum())
        n_filled = sum(1 for x in col if x.strip().lower() not in ("", "nan", "none", "null"))
        if rows and n_text > 0 and n_text >= 0.5 * n_filled:
            text_cols.append(j)
            continue
        vals[:, j] = v
        row_ok &= ok
    skipped += int((~row_ok).sum())
    kept = [r for r, ok_r in zip(rows, row_ok.tolist(), strict=True) if ok_r]
    texts = {header[j].lower(): [r[j].strip() for r in kept] for j in text_cols}
    return header, vals[row_ok], texts, skipped


def _find(cols: dict[str, int], names: tuple[str, ...]) -> list[int] | None:
    for pre in _PREFIXES:
        idx = [cols.get(pre + n) for n in names]
        if all(i is not None for i in idx):
            return [int(i) for i in idx if i is not None]
    return None


def _group(cols: dict[str, int], key: str) -> tuple[list[int], str] | None:
    for names in _GROUPS[key]:
        idx = _find(cols, names)
        if idx is not None:
            return idx, "/".join(names)
    return None


def table_to_raw(
    header: list[str],
    vals: np.ndarray,
    source: str,
    fmt: str = "csv",
    interface: str = "attitude",
    kinds: list[str] | None = None,
) -> RawLog:
    """Return the ``RawLog`` of a state table (see the module docstring for the columns).

    ``interface`` says how the controller log's ``u_sent_0..3`` columns are read (``attitude``:
    thrust, roll, pitch, yaw setpoints; ``rates``: thrust, p, q, r). ``kinds``: the controller
    log's ``kind`` of each row (``stale_hold`` rows are no control ticks: they are left out of
    the tick time base).
    """
    cols = {h.strip().lower(): i for i, h in enumerate(header)}
    raw = RawLog(source=source, format=fmt)
    raw.missing_hint = {
        "position": "columns x_n_m,y_e_m,z_d_m or x,y,z",
        "attitude": "columns roll_rad,pitch_rad,yaw_rad / roll,pitch,yaw or qw,qx,qy,qz",
        "input": "columns thrust_norm with roll_sp_rad,pitch_sp_rad,yaw_sp_rad or p_sp_rad_s,...",
    }
    t_col = None
    for name, scale in _TIME:
        if name in cols:
            t_col = (cols[name], scale, name)
            break
    if t_col is None:
        raise LogFormatError(
            f"{source}: CSV has no time column (looked for {', '.join(n for n, _ in _TIME)});"
            " no replay mode is possible"
        )
    t = vals[:, t_col[0]] * t_col[1]

    def ch(key: str) -> Channel | None:
        g = _group(cols, key)
        if g is None:
            return None
        return Channel(t, vals[:, g[0]], f"{Path(source).name}:{g[1]}")

    raw.pos_ned_m = ch("pos")
    raw.vel_ned_m_s = ch("vel")
    raw.q_wxyz = ch("q")
    raw.euler_rad = ch("euler")
    raw.rates_frd_rad_s = ch("rates")
    raw.euler_rates_rad_s = ch("eul_rates")
    raw.thrust_norm = ch("thrust")
    raw.att_sp_euler_rad = ch("att_sp")
    raw.rates_sp_frd_rad_s = ch("rates_sp")
    u_sent = ch("u_sent")
    if u_sent is not None:
        # our controller log: one row per control tick; on the control grid its tick times
        # are the time base as recorded (ticks.tick_grid), so replayed transitions are
        # the rows the live experience pool stored, bit for bit
        raw.tick_t_s = t
        if kinds is not None and len(kinds) == t.shape[0]:
            # a stale hold re-sends at the newest sample's time: the controller is not stepped
            raw.tick_t_s = t[np.array([k != "stale_hold" for k in kinds], dtype=bool)]
        d_col = cols.get("input_delay_s")
        if d_col is not None:
            # the delay with which each row's u_sent acted (real-time flights): the replay
            # rebuilds the pool's delayed transitions from it (ticks.tick_transitions)
            raw.input_delay_s = Channel(t, vals[:, d_col], f"{Path(source).name}:input_delay_s")
    offb = _group(cols, "offboard")
    if u_sent is not None and offb is not None:
        # our controller log: outside OFFBOARD the autopilot ignored what was sent (take-off,
        # landing, a pilot's takeover), so those rows carry no input that flew the vehicle
        # (masked on the rows, before Channel drops a repeated time stamp)
        g = _group(cols, "u_sent")
        assert g is not None
        flew = vals[:, offb[0][0]] == 1.0
        u_sent = Channel(t, np.where(flew[:, None], vals[:, g[0]], np.nan), u_sent.source)
    if u_sent is not None and raw.thrust_norm is None:
        raw.thrust_norm = Channel(u_sent.t_s, u_sent.values[:, :1], u_sent.source + "[0]")
        sp = Channel(u_sent.t_s, u_sent.values[:, 1:], u_sent.source + "[1:4]")
        if interface == "rates":
            raw.rates_sp_frd_rad_s = sp
        else:
            raw.att_sp_euler_rad = sp
    raw.pos_sp_ned_m = ch("pos_sp")
    raw.yaw_sp_rad = ch("yaw_sp")
    air = ch("airborne")
    landed = ch("landed")
    if air is not None:
        raw.airborne = air
    elif landed is not None:
        raw.airborne = Channel(landed.t_s, 1.0 - landed.values, landed.source)
    raw.armed = ch("armed")
    raw.offboard = ch("offboard")
    for name in ("pos", "q", "euler"):
        c = getattr(raw, {"pos": "pos_ned_m", "q": "q_wxyz", "euler": "euler_rad"}[name])
        if c is not None and not np.isfinite(c.values).any():
            setattr(raw, {"pos": "pos_ned_m", "q": "q_wxyz", "euler": "euler_rad"}[name], None)
    return raw


def read_csv(
    path: str | Path, cfg: SeriesConfig | None = None, interface: str = "attitude"
) -> FlightSeries:
    """Return the ``FlightSeries`` of a CSV file (a state table, or one PX4 per-topic export)."""
    p = Path(path)
    m = _TOPIC_CSV.match(p.name)
    if m and _topic_csvs(p.parent):
        # One file of a per-topic export: read the whole export it belongs to.
        for f in p.parent.glob(f"*_{_PX4_TOPIC_HINT}_0.csv"):
            if p.name.startswith(f.name[: -len(f"_{_PX4_TOPIC_HINT}_0.csv")] + "_"):
                return read_topic_csv_dir(
                    p.parent, cfg, log_prefix=f.name[: -len(f"_{_PX4_TOPIC_HINT}_0.csv")]
                )
    header, vals, texts, skipped = read_table_text(p)
    raw = table_to_raw(header, vals, str(p), interface=interface, kinds=texts.get("kind"))
    raw.frames_skipped += skipped
    if skipped:
        raw.warnings.append(f"{skipped} CSV row(s) unreadable (cut or malformed) and skipped")
    return build_series(raw, cfg)


# --------------------------------------------------------------------------------------------
# PX4 per-topic CSV export (ulog2csv)


def _topic_csvs(directory: Path, log_prefix: str | None = None) -> dict[str, Path]:
    """Return {topic: file} of the instance-0 per-topic CSVs in ``directory``.

    The log name is found from the ``<log>_vehicle_local_position_0.csv`` file (log names and
    topic names both contain underscores, so the key topic fixes the split).
    """
    key_suffix = f"_{_PX4_TOPIC_HINT}_0.csv"
    keys = sorted(f for f in directory.glob("*" + key_suffix) if f.is_file())
    if log_prefix is not None:
        keys = [f for f in keys if f.name == log_prefix + key_suffix]
    if not keys:
        return {}
    prefix = keys[0].name[: -len(key_suffix)] + "_"
    found: dict[str, Path] = {}
    for f in sorted(directory.glob(prefix + "*.csv")):
        m = re.match(r"^(?P<topic>[a-z0-9_]+)_(?P<inst>\d+)\.csv$", f.name[len(prefix) :])
        if m and m.group("inst") == "0":
            found[m.group("topic")] = f
    return found


class _CsvTopics:
    """``TopicSource`` over per-topic CSV files."""

    def __init__(self, files: dict[str, Path]) -> None:
        self._files = files
        self._cache: dict[str, tuple[dict[str, int], np.ndarray]] = {}
        self.skipped = 0

    def _resolve(self, topic: str) -> Path | None:
        return self._files.get(topic)

    def _load(self, topic: str) -> tuple[dict[str, int], np.ndarray] | None:
        if topic not in self._cache:
            f = self._resolve(topic)
            if f is None:
                return None
            header, vals, skipped = read_table(f)
            self.skipped += skipped
            self._cache[topic] = ({h: i for i, h in enumerate(header)}, vals)
        return self._cache[topic]

    def has(self, topic: str, *fields: str) -> bool:
        d = self._load(topic)
        return (
            d is not None
            and d[1].shape[0] > 0
            and "timestamp" in d[0]
            and all(f in d[0] for f in fields)
        )

    def get(self, topic: str, *fields: str) -> tuple[np.ndarray, np.ndarray]:
        d = self._load(topic)
        assert d is not None
        cols, vals = d
        ts = vals[:, cols["timestamp"]]
        keep = ts > 0
        return ts[keep] * 1e-6, vals[keep][:, [cols[f] for f in fields]]


def read_topic_csv_dir(
    directory: str | Path, cfg: SeriesConfig | None = None, log_prefix: str | None = None
) -> FlightSeries:
    """Return the ``FlightSeries`` of a directory of PX4 per-topic CSVs (``ulog2csv`` output)."""
    d = Path(directory)
    files = _topic_csvs(d, log_prefix)
    if not files:
        raise LogFormatError(f"{d}: no PX4 per-topic CSV (*_vehicle_local_position_0.csv) found")
    tp = _CsvTopics(files)
    raw = topics_to_raw(tp, str(d), "px4-csv")
    raw.frames_skipped += tp.skipped
    if tp.skipped:
        raw.warnings.append(f"{tp.skipped} CSV row(s) unreadable and skipped")
    return build_series(raw, cfg)
