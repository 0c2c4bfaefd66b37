"""Where Alg. 3's training step (step 13) runs: the seam between the pure core and a thread.

``ParallelMPC`` hands each pool snapshot to a :class:`FitRunner` together with the function
that fits and gates it, and collects the result on its own ticks. The core holds no thread:
without a runner it fits in line (``mode='sync'``, reproducible bit for bit); with
``mode='worker'`` the caller passes a runner that fits elsewhere, such as
``pmpc_offboard.learning.worker.ThreadedFitRunner`` (a ``threading.Thread``), so training never
blocks a tick.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol, TypeVar

from pmpc_offboard.algorithm.experience_pool import PoolSnapshot

R = TypeVar("R")


class FitRunner(Protocol[R]):
    """Runs fits of pool snapshots away from the control tick (module docstring)."""

    def submit(self, snapshot: PoolSnapshot, fit: Callable[[PoolSnapshot], R | None]) -> None:
        """Hand over a snapshot to fit with ``fit``; a newer one replaces one not yet started."""
        ...

    def collect(self, wait: bool) -> tuple[bool, R | None]:
        """Return (a fit finished since the last collect, its result or None).

        ``wait``: block until the fit handed over last has finished (virtual time only: the
        caller's ``adopt_after_ticks``); otherwise return at once.
        """
        ...

    def close(self, timeout_s: float | None = 30.0) -> None:
        """Stop the runner; a fit in progress is finished or abandoned within ``timeout_s``."""
        ...
