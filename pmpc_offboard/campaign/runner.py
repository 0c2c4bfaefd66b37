"""Drive a campaign: skip finished cells, feed an engine, store each record as it arrives.

Layout of the output directory (docs/output-formats.md): ``plan.json`` (what runs),
``campaign.toml`` (the file it came from), ``cells/<id>.json`` (one per finished cell, written
atomically), ``journal.jsonl`` (one line per cell started or finished, per run and interruption).
Ctrl-C ends the workers at once: the cells in flight are lost (the journal names them), every
finished one is on disk, and ``--resume`` runs only what is missing.
"""

from __future__ import annotations

import datetime
import json
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final, Protocol

from pmpc_offboard.campaign.cells import (
    CellTask,
    failed_record,
    read_cells,
    write_atomic,
    write_cell,
)
from pmpc_offboard.campaign.engines import Engine
from pmpc_offboard.campaign.spec import Cell, Plan
from pmpc_offboard.errors import ConfigError

log = logging.getLogger(__name__)

#: [s] extra time past the cell limit before the driver gives up on a worker that never answers.
ANSWER_GRACE_S: Final = 120.0
_POLL_S: Final = 0.25


class Observer(Protocol):
    """What the runner reports to (the live view)."""

    def begin(self, plan: Plan, finished: dict[str, dict[str, Any]], todo: int,
              workers: int) -> None:
        """The run starts: ``finished`` cells are already on disk, ``todo`` will run."""
        ...

    def started(self, cell: Cell) -> None:
        """A cell was handed to a worker."""
        ...

    def finished(self, cell: Cell, record: dict[str, Any]) -> None:
        """A cell's record was written."""
        ...

    def tick(self) -> None:
        """Called a few times a second while the runner waits."""
        ...


@dataclass
class Outcome:
    """What one ``run_campaign`` call did."""

    planned: int = 0
    #: cells found finished on disk and not run again
    skipped: int = 0
    ok: int = 0
    failed: int = 0
    interrupted: bool = False
    #: ids of the cells in flight when the run was interrupted (to be run again on resume)
    lost: list[str] = field(default_factory=list)


class _Journal:
    def __init__(self, path: Path) -> None:
        self._fh = path.open("a")

    def write(self, event: str, **fields: Any) -> None:
        now = datetime.datetime.now(datetime.UTC).isoformat(timespec="milliseconds")
        self._fh.write(json.dumps({"event": event, "utc": now, **fields}) + "\n")
        self._fh.flush()

    def close(self) -> None:
        self._fh.close()


def in_flight_at_last_stop(journal: Path) -> list[str]:
    """Return the ids started but never finished in the journal's runs (lost cells)."""
    if not journal.exists():
        return []
    open_ids: dict[str, None] = {}
    for line in journal.read_text().splitlines():
        try:
            ev = json.loads(line)
        except json.JSONDecodeError:
            continue  # a line cut by a kill: the cell files are the truth
        if ev.get("event") == "start":
            open_ids[ev["id"]] = None
        elif ev.get("event") == "finish":
            open_ids.pop(ev["id"], None)
    return list(open_ids)


def prepare_dir(out_dir: Path, plan: Plan, source_text: str | None, resume: bool
                ) -> dict[str, dict[str, Any]]:
    """Create ``out_dir``, write ``plan.json`` and return the cells already finished there."""
    cells_dir = out_dir / "cells"
    cells_dir.mkdir(parents=True, exist_ok=True)
    for tmp in cells_dir.glob(".*.tmp"):  # a write cut by a kill: never a finished cell
        tmp.unlink()
    existing = read_cells(cells_dir)
    if existing and not resume:
        raise ConfigError(f"{out_dir} already holds {len(existing)} finished cell(s): pass "
                          "--resume to continue that campaign, or choose another --out")
    write_atomic(out_dir / "plan.json", json.dumps(plan.to_json(), indent=1) + "\n")
    if source_text is not None:
        write_atomic(out_dir / "campaign.toml", source_text)
    return existing


def run_campaign(
    plan: Plan,
    out_dir: Path,
    engine: Engine,
    *,
    resume: bool = False,
    retry_failed: bool = False,
    source_text: str | None = None,
    observer: Observer | None = None,
) -> Outcome:
    """Run the cells of ``plan`` that are not finished in ``out_dir`` on ``engine``.

    ``retry_failed`` also re-runs cells recorded as failed. A KeyboardInterrupt ends the
    engine's workers and returns with ``interrupted`` set (the finished cells are on disk).
    """
    existing = prepare_dir(out_dir, plan, source_text, resume)
    cells_dir = out_dir / "cells"
    journal_path = out_dir / "journal.jsonl"
    lost_before = in_flight_at_last_stop(journal_path)
    if lost_before:
        log.warning("%d cell(s) were in flight when the last run stopped: running them again",
                    len(lost_before))

    def needs_run(c: Cell) -> bool:
        rec = existing.get(c.id)
        return rec is None or (retry_failed and rec.get("status") != "ok")

    todo = [c for c in plan.cells if needs_run(c)]
    out = Outcome(planned=len(plan.cells), skipped=len(plan.cells) - len(todo))
    finished = {c.id: existing[c.id] for c in plan.cells if c.id in existing and not needs_run(c)}
    journal = _Journal(journal_path)
    journal.write("run", engine=engine.name, todo=len(todo), skipped=out.skipped)
    timeout = plan.settings.cell_timeout_s
    pending = list(reversed(todo))
    flying: dict[str, tuple[Cell, CellTask, float]] = {}
    try:
        engine.start()
        if observer is not None:
            observer.begin(plan, finished, len(todo), engine.workers)
        while pending or flying:
            while pending and len(flying) < engine.workers:
                cell = pending.pop()
                task = CellTask(cell.id, cell.config, timeout, engine.name)
                engine.submit(task)
                flying[cell.id] = (cell, task, time.monotonic())
                journal.write("start", id=cell.id)
                if observer is not None:
                    observer.started(cell)
            records = engine.results(_POLL_S)
            records += _overdue(engine, flying, timeout)
            for rec in records:
                if rec["id"] not in flying:
                    log.warning("cell %s answered after it was given up: ignored", rec["id"])
                    continue
                cell = flying.pop(rec["id"])[0]
                write_cell(cells_dir, rec)
                journal.write("finish", id=cell.id, status=rec["status"])
                if rec["status"] == "ok":
                    out.ok += 1
                else:
                    out.failed += 1
                    log.warning("cell %s (%s, seed %d) failed: %s", cell.id, cell.controller,
                                cell.seed, rec["error"]["message"])
                if observer is not None:
                    observer.finished(cell, rec)
            if observer is not None:
                observer.tick()
    except KeyboardInterrupt:
        out.interrupted = True
        out.lost = list(flying)
        journal.write("interrupted", in_flight=out.lost)
        engine.stop(kill=True)
    else:
        engine.stop(kill=False)
    finally:
        journal.close()
    return out


def _overdue(engine: Engine, flying: dict[str, tuple[Cell, CellTask, float]],
             timeout: float | None) -> list[dict[str, Any]]:
    """Return failed records for cells whose worker did not answer within limit + grace."""
    if timeout is None:
        return []
    now = time.monotonic()
    out = []
    for cid, (_, task, t0) in list(flying.items()):
        if now - t0 > timeout + ANSWER_GRACE_S:
            engine.abandon(cid)
            out.append(failed_record(task, "NoAnswer", f"the worker did not answer within the "
                                     f"cell limit + {ANSWER_GRACE_S:g} s (lost or stuck in a "
                                     "native call)", now - t0))
    return out

