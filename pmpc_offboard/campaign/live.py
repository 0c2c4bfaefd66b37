"""The live view of a running campaign (rich): counts, ETA, cells running, the headline metric."""

from __future__ import annotations

import statistics
import time
from typing import Any

from rich.console import Console, Group
from rich.live import Live
from rich.table import Table
from rich.text import Text

from pmpc_offboard.campaign.cells import METRICS, metric_value
from pmpc_offboard.campaign.spec import Cell, Plan


def _duration(s: float) -> str:
    s = max(0.0, s)
    return f"{int(s // 3600)}:{int(s % 3600 // 60):02d}:{int(s % 60):02d}"


class LiveView:
    """A ``runner.Observer`` drawing a rich Live panel on ``console``."""

    def __init__(self, console: Console) -> None:
        """Draw on ``console`` (stderr in the CLI)."""
        self._console = console
        self._live: Live | None = None
        self._plan: Plan | None = None
        self._running: dict[str, tuple[Cell, float]] = {}
        self._values: dict[str, list[float]] = {}
        self._failed: dict[str, int] = {}
        self._skipped = 0
        self._done_now = 0
        self._failed_now = 0
        self._todo = 0
        self._workers = 1
        self._t0 = time.monotonic()

    # -- runner.Observer ----------------------------------------------------------------------
    def begin(self, plan: Plan, finished: dict[str, dict[str, Any]], todo: int,
              workers: int) -> None:
        """Start drawing; ``finished`` are the cells already on disk."""
        self._plan = plan
        self._values = {c: [] for c in plan.settings.controllers}
        self._failed = dict.fromkeys(plan.settings.controllers, 0)
        for rec in finished.values():
            self._count(rec)
        self._skipped = len(finished)
        self._todo = todo
        self._workers = workers
        self._t0 = time.monotonic()
        self._live = Live(self._render(), console=self._console, refresh_per_second=2,
                          transient=False)
        self._live.start()

    def started(self, cell: Cell) -> None:
        """Show ``cell`` as running."""
        self._running[cell.id] = (cell, time.monotonic())

    def finished(self, cell: Cell, record: dict[str, Any]) -> None:
        """Count ``record``."""
        self._running.pop(cell.id, None)
        self._done_now += 1
        self._failed_now += record.get("status") != "ok"
        self._count(record)

    def tick(self) -> None:
        """Redraw."""
        if self._live is not None:
            self._live.update(self._render())

    def close(self) -> None:
        """Draw the last state and stop."""
        if self._live is not None:
            self._live.update(self._render())
            self._live.stop()
            self._live = None

    # -- drawing ------------------------------------------------------------------------------
    def _count(self, rec: dict[str, Any]) -> None:
        assert self._plan is not None
        name = rec.get("controller", "?")
        if rec.get("status") != "ok":
            self._failed[name] = self._failed.get(name, 0) + 1
            return
        v = metric_value(rec.get("summary"), self._plan.settings.headline)
        if v is not None:
            self._values.setdefault(name, []).append(v)

    def _render(self) -> Group:
        plan = self._plan
        assert plan is not None
        elapsed = time.monotonic() - self._t0
        left = self._todo - self._done_now
        eta = "—"
        if self._done_now:
            eta = _duration(elapsed / self._done_now * left)
        head = Text.assemble(
            (f"campaign {plan.settings.name}", "bold"),
            f"  done {self._done_now}/{self._todo}",
            (f"  failed {self._failed_now}", "red" if self._failed_now else ""),
            f"  running {len(self._running)}  (skipped, already on disk: {self._skipped})",
            f"  elapsed {_duration(elapsed)}  ETA {eta}",
        )
        label = dict((m[0], f"{m[1]} ({m[2]})") for m in METRICS)[plan.settings.headline]
        table = Table(title=f"{label}, all conditions so far", title_justify="left")
        for col in ("controller", "n", "mean", "median", "worst", "failed"):
            table.add_column(col, justify="left" if col == "controller" else "right")
        for name in plan.settings.controllers:
            vals = self._values.get(name, [])
            row = [f"{statistics.fmean(vals):.4g}", f"{statistics.median(vals):.4g}",
                   f"{max(vals):.4g}"] if vals else ["—", "—", "—"]
            table.add_row(name, str(len(vals)), *row, str(self._failed.get(name, 0)))
        run = Table(title="running", title_justify="left", show_header=False, box=None)
        conds = {c.id: c.label for c in plan.conditions}
        now = time.monotonic()
        for cell, t0 in self._running.values():
            run.add_row(cell.id, cell.controller, f"seed {cell.seed}",
                        conds.get(cell.condition, ""), _duration(now - t0))
        return Group(head, table, run)
