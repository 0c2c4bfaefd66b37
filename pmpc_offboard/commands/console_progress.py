"""Progress bars of the long commands (``reproduce``, ``bench``) and their list-valued flags."""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from typing import Any


@contextlib.contextmanager
def progress_bars(
    console: Any, key: Callable[[str], str] = str, complete_at_end: bool = False
) -> Iterator[Callable[[str, float], None]]:
    """Yield ``progress(label, fraction)``: one rich bar per ``key(label)``, fraction 0..1.

    A later label of the same key replaces the bar's description; ``complete_at_end`` fills
    every bar when the block ends (runs whose last report fell short of 1).
    """
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    with Progress(TextColumn("[bold]{task.description}"), BarColumn(),
                  TextColumn("{task.percentage:>3.0f}%"), TimeElapsedColumn(),
                  console=console, transient=False) as prog:
        tasks: dict[str, Any] = {}

        def progress(label: str, frac: float) -> None:
            k = key(label)
            if k not in tasks:
                tasks[k] = prog.add_task(label, total=1.0)
            prog.update(tasks[k], completed=min(max(frac, 0.0), 1.0), description=label)

        yield progress
        if complete_at_end:
            for t in tasks.values():
                prog.update(t, completed=1.0)


def names_from_arg(text: str) -> tuple[str, ...]:
    """Return the names of a comma-separated flag value ('none' or '' for none)."""
    if text.strip().lower() in ("", "none"):
        return ()
    return tuple(n.strip() for n in text.split(",") if n.strip())
