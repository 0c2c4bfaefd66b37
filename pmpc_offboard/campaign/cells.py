"""One campaign cell: its id, its run inside a worker (time limit, errors) and its JSON file.

A cell is one in-process run of the ``reproduce`` harness, one controller and one seed
(``run_controller``); its record is what ``DIR/cells/<id>.json`` holds (schema in
docs/output-formats.md). The id is a stable hash of the resolved ``ExperimentConfig``, so the
same configuration always names the same file, on any machine and engine.
"""

from __future__ import annotations

import dataclasses
import datetime
import enum
import hashlib
import json
import logging
import math
import os
import signal
import socket
import time
import traceback
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import Any, Final

from pmpc_offboard.experiment.reproduce import ExperimentConfig

log = logging.getLogger(__name__)

CELL_SCHEMA: Final = "pmpc-offboard.campaign-cell/1"

#: The figures a campaign aggregates: (dotted key into a cell's summary, label, unit).
METRICS: Final[tuple[tuple[str, str, str], ...]] = (
    ("rmse_m.full", "RMSE full", "m"),
    ("rmse_m.pre_change", "RMSE pre-change", "m"),
    ("rmse_m.change_transient", "RMSE change transient", "m"),
    ("rmse_m.post_change", "RMSE post-change", "m"),
    ("rmse_m.disturbance_transient", "RMSE disturbance transient", "m"),
    ("rmse_m.post_disturbance", "RMSE post-disturbance", "m"),
    ("max_err_m", "max error", "m"),
    ("convergence_time_s", "convergence time", "s"),
    ("recovery_time_s.change", "recovery after the change", "s"),
    ("recovery_time_s.disturbance", "recovery after the disturbance", "s"),
)
#: Metrics where None means "never" (did not converge / recover) rather than "no such window".
TIME_METRICS: Final = ("convergence_time_s", "recovery_time_s.change",
                       "recovery_time_s.disturbance")
#: Summary keys measured with the wall clock (differ run to run; everything else is seeded).
TIMING_KEYS: Final = ("step_time_ms", "controller_time_ms")

CellFn = Callable[[ExperimentConfig], dict[str, Any]]


def jsonable(o: Any) -> Any:
    """Return ``o`` as plain JSON data (enums by value, tuples as lists, NaN as None)."""
    if dataclasses.is_dataclass(o) and not isinstance(o, type):
        return jsonable(dataclasses.asdict(o))
    if isinstance(o, enum.Enum):
        return jsonable(o.value)
    if isinstance(o, Mapping):
        return {str(k): jsonable(v) for k, v in o.items()}
    if isinstance(o, list | tuple):
        return [jsonable(v) for v in o]
    if isinstance(o, Path):
        return str(o)
    if isinstance(o, float) and not math.isfinite(o):
        return None
    if hasattr(o, "item") and callable(o.item):  # numpy scalars
        return jsonable(o.item())
    return o


def canonical(o: Any) -> str:
    """Return the canonical JSON text of ``o`` (sorted keys, no spaces) for hashing."""
    return json.dumps(jsonable(o), sort_keys=True, separators=(",", ":"), allow_nan=False)


def cell_id(cfg: ExperimentConfig) -> str:
    """Return the cell's id: 16 hex digits of the SHA-256 of its resolved configuration."""
    text = canonical({"schema": CELL_SCHEMA, "config": cfg})
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def condition_id(cfg: ExperimentConfig) -> str:
    """Return the id of the condition: the configuration without its controller and seed."""
    d = jsonable(cfg)
    d.pop("controllers")
    d.pop("seed")
    return hashlib.sha256(canonical(d).encode()).hexdigest()[:12]


def metric_value(summary: Mapping[str, Any] | None, key: str) -> float | None:
    """Return the figure at dotted ``key`` of a cell summary (None: absent or not a number)."""
    v: Any = summary
    for part in key.split("."):
        if not isinstance(v, Mapping):
            return None
        v = v.get(part)
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        return None
    return float(v)


def events_of(cfg: ExperimentConfig) -> dict[str, float | None]:
    """Return the run's length and event times [s] (which metric windows the run can have)."""
    from pmpc_offboard.experiment.reproduce import phase_schedule

    sched = phase_schedule(cfg)
    return {"duration_s": cfg.duration_s, "change_t_s": sched.change_t_s,
            "disturbance_t_s": sched.disturbance_t_s}


def run_cell(cfg: ExperimentConfig) -> dict[str, Any]:
    """Run the one controller of ``cfg`` with the reproduce harness; return its summary entry."""
    from pmpc_offboard.experiment.reproduce import run_controller

    if len(cfg.controllers) != 1:
        raise ValueError(f"a cell runs one controller, got {cfg.controllers!r}")
    return run_controller(cfg, cfg.controllers[0]).metrics


def versions() -> dict[str, Any]:
    """Return the package versions and machine a cell ran with."""
    import scipy

    from pmpc_offboard import __version__
    from pmpc_offboard.experiment.reproduce import machine_info

    return {"pmpc_offboard": __version__, "scipy": scipy.__version__, **machine_info()}


@dataclass(frozen=True)
class CellTask:
    """What a worker needs to run one cell."""

    id: str
    config: ExperimentConfig
    #: [s] wall-clock limit of the cell (None: no limit)
    timeout_s: float | None
    #: engine name recorded in the cell ("local" or "ray")
    engine: str


class CellTimeout(BaseException):
    """Raised in a worker when its cell exceeds the campaign's time limit.

    A BaseException so that no ``except Exception`` inside the harness swallows it.
    """


def _on_alarm(signum: int, frame: FrameType | None) -> None:
    raise CellTimeout


def execute_cell(task: CellTask, cell_fn: CellFn = run_cell) -> dict[str, Any]:
    """Run ``task`` in this process and return its record; never raises for a failing cell.

    The time limit is an interval timer (SIGALRM) in the worker's main thread: it interrupts
    Python code at once and a native call when it returns.
    """
    started = time.perf_counter()
    cpu0 = time.process_time()
    summary: dict[str, Any] | None = None
    error: dict[str, Any] | None = None
    previous: Any = None
    timer = False
    if task.timeout_s is not None:
        try:
            previous = signal.signal(signal.SIGALRM, _on_alarm)
            signal.setitimer(signal.ITIMER_REAL, task.timeout_s)
            timer = True
        except ValueError:  # not the main thread: the driver's deadline still applies
            log.warning("cell %s: no time limit in this worker (not the main thread)", task.id)
    try:
        summary = cell_fn(task.config)
    except CellTimeout:
        error = {"type": "CellTimeout", "timed_out": True, "traceback": None,
                 "message": f"exceeded the cell time limit of {task.timeout_s:g} s"}
    except Exception as exc:
        error = {"type": type(exc).__name__, "message": str(exc), "timed_out": False,
                 "traceback": traceback.format_exc()}
    finally:
        if timer:
            signal.setitimer(signal.ITIMER_REAL, 0.0)
            signal.signal(signal.SIGALRM, previous)
    cfg = task.config
    return {
        "schema": CELL_SCHEMA,
        "id": task.id,
        "status": "ok" if error is None else "failed",
        "controller": cfg.controllers[0],
        "seed": cfg.seed,
        "condition": condition_id(cfg),
        "config": jsonable(cfg),
        "events": events_of(cfg),
        "summary": jsonable(summary) if summary is not None else None,
        "error": error,
        "wall_s": time.perf_counter() - started,
        "cpu_s": time.process_time() - cpu0,
        "host": socket.gethostname(),
        "pid": os.getpid(),
        "engine": task.engine,
        "versions": versions(),
        "finished_utc": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
    }


def failed_record(task: CellTask, error_type: str, message: str, wall_s: float) -> dict[str, Any]:
    """Return the record of a cell that failed outside its worker (worker lost, no answer)."""
    cfg = task.config
    return {
        "schema": CELL_SCHEMA, "id": task.id, "status": "failed",
        "controller": cfg.controllers[0], "seed": cfg.seed, "condition": condition_id(cfg),
        "config": jsonable(cfg), "events": events_of(cfg), "summary": None,
        "error": {"type": error_type, "message": message, "timed_out": False, "traceback": None},
        "wall_s": wall_s, "cpu_s": None, "host": None, "pid": None, "engine": task.engine,
        "versions": None,
        "finished_utc": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
    }


def write_atomic(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` so a reader sees the old file or the new one, never a part.

    Written to a temporary file in the same directory, flushed to disk, then renamed over.
    """
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with tmp.open("w") as fh:
        fh.write(text)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def write_cell(cells_dir: Path, record: Mapping[str, Any]) -> Path:
    """Write a cell record to ``cells_dir/<id>.json`` atomically and return its path."""
    path = cells_dir / f"{record['id']}.json"
    write_atomic(path, json.dumps(jsonable(record), indent=1, sort_keys=True) + "\n")
    return path


def read_cells(cells_dir: Path) -> dict[str, dict[str, Any]]:
    """Return every readable cell record under ``cells_dir`` by id (unreadable ones logged)."""
    out: dict[str, dict[str, Any]] = {}
    if not cells_dir.is_dir():
        return out
    for path in sorted(cells_dir.glob("*.json")):
        try:
            rec = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as err:
            log.warning("cell file %s unreadable (%s): treated as not run", path, err)
            continue
        if not isinstance(rec, dict) or rec.get("schema") != CELL_SCHEMA or "id" not in rec:
            log.warning("cell file %s is not a campaign cell: treated as not run", path)
            continue
        out[str(rec["id"])] = rec
    return out
