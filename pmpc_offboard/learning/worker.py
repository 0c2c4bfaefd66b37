"""The learner's worker thread: ``ParallelMPC``'s fits in a ``threading.Thread``.

A :class:`~pmpc_offboard.algorithm.fit_runner.FitRunner` for ``PMPCConfig(mode='worker')``: the
control thread submits pool snapshots (the newest wins if the worker is busy) and collects the
results on its ticks, so a fit never blocks a tick and every model hand-over happens on the
control thread.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from typing import Generic, TypeVar

from pmpc_offboard.algorithm.experience_pool import PoolSnapshot

R = TypeVar("R")

_LOG = logging.getLogger(__name__)


class ThreadedFitRunner(Generic[R]):
    """Fits in one daemon thread named ``pmpc-learner``, started on the first submit."""

    def __init__(self, name: str = "pmpc-learner") -> None:
        self._name = name
        self._lock = threading.Lock()
        self._wake = threading.Condition(self._lock)
        self._pending: tuple[PoolSnapshot, Callable[[PoolSnapshot], R | None]] | None = None
        self._busy = False
        self._finished = False
        self._result: R | None = None
        self._stop = False
        self._thread: threading.Thread | None = None

    @property
    def thread(self) -> threading.Thread | None:
        """Return the worker thread (None before the first submit and after close)."""
        return self._thread

    def submit(self, snapshot: PoolSnapshot, fit: Callable[[PoolSnapshot], R | None]) -> None:
        """Hand over a snapshot; a newer one replaces one the worker has not started."""
        with self._lock:
            if self._stop:
                return
            self._pending = (snapshot, fit)
            self._wake.notify_all()
            if self._thread is None:
                self._thread = threading.Thread(target=self._loop, name=self._name, daemon=True)
                self._thread.start()

    def collect(self, wait: bool) -> tuple[bool, R | None]:
        """Return (a fit finished since the last collect, its result); ``wait`` blocks."""
        with self._lock:
            if wait:
                while ((self._busy or self._pending is not None) and self._thread is not None
                       and self._thread.is_alive()):
                    self._wake.wait(1.0)
            done, result = self._finished, self._result
            self._finished, self._result = False, None
            return done, result

    def close(self, timeout_s: float | None = 30.0) -> None:
        """Stop and join the worker thread."""
        with self._lock:
            self._stop = True
            self._wake.notify_all()
        if self._thread is not None:
            self._thread.join(timeout_s)
            if self._thread.is_alive():
                _LOG.warning("learner worker did not stop within %s s", timeout_s)
            self._thread = None

    def _loop(self) -> None:
        while True:
            with self._lock:
                while self._pending is None and not self._stop:
                    self._wake.wait()
                if self._stop:
                    return
                assert self._pending is not None
                (snap, fit), self._pending = self._pending, None
                self._busy = True
            result: R | None = None
            try:
                result = fit(snap)
            except Exception:  # the control loop keeps flying on the last published model
                _LOG.exception("learner fit failed in the worker thread")
            with self._lock:
                self._busy = False
                self._finished, self._result = True, result
                self._wake.notify_all()
