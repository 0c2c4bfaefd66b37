"""Running the controller's step off the event loop, within its wall-clock budget.

The step runs on one worker thread (``pmpc-step``), so neither the event loop nor the stream
stalls while it computes. A step that misses its budget, or is asked for while the previous one
still runs, raises :class:`StepLate` (an expected outcome: the loop flies a fallback within the
tick; the late result is dropped when it comes). While a step runs, the loop's last setpoint is
re-sent one period after it went out (``keepalive``), so the stream never goes silent for longer
than a period. The controller's deferred preparation of the next tick runs on the same thread,
queued before the next step. Without a thread (tests, ``step_in_thread=False``) everything runs
inline.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import logging
from collections.abc import Callable
from typing import Any

log = logging.getLogger(__name__)


class StepLate(Exception):
    """The control step missed its wall-clock budget (an expected outcome: a fallback follows)."""


def deferred_preparation(controller: Any) -> Callable[[], None] | None:
    """Return the controller's preparation of the next tick if it leaves it to the caller.

    Only for a controller that defers it (``ParallelMPC.defer_preparation``; the controller
    process runs its own): the linearisation and the learning of the transition then happen
    between ticks, after the setpoint is out.
    """
    prepare = getattr(controller, "prepare_next", None)
    if prepare is None or not getattr(controller, "defer_preparation", False):
        return None
    return prepare


def run_preparation(prepare: Callable[[], None]) -> None:
    """Run a controller's preparation phase; a failure is logged (the next step runs cold)."""
    try:
        prepare()
    except Exception:
        log.exception("preparation of the next tick failed; the next step prepares itself")


class StepRunner:
    """The step's worker thread (module docstring); ``clock`` is a monotonic wall clock in s."""

    def __init__(self, *, in_thread: bool, clock: Callable[[], float]) -> None:
        self.clock = clock
        self._executor = (
            concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="pmpc-step")
            if in_thread
            else None
        )
        self._inflight: asyncio.Future[Any] | None = None

    async def run(
        self,
        call: Callable[[], Any],
        *,
        budget_s: float | None,
        keepalive_at: Callable[[], float | None],
        keepalive: Callable[[], None],
    ) -> Any:
        """Return ``call()``'s result; raise :class:`StepLate` past ``budget_s`` [s wall].

        ``budget_s`` None: wait for the step however long it takes. ``keepalive_at()`` is the
        wall time [s] the stream needs a setpoint again (None: nothing to re-send yet);
        ``keepalive()`` re-sends it.
        """
        if self._executor is None:
            return call()
        if self._inflight is not None and not self._inflight.done():
            raise StepLate("the previous step is still running")
        loop = asyncio.get_running_loop()
        fut = loop.run_in_executor(self._executor, call)
        self._inflight = fut
        if budget_s is None:
            return await fut
        deadline = self.clock() + budget_s
        while True:
            now = self.clock()
            if now >= deadline:
                raise StepLate(f"step over its {1e3 * budget_s:.1f} ms budget")
            # wake when the stream needs a setpoint again, or at the deadline
            keep_at = keepalive_at()
            wake = keep_at if keep_at is not None and keep_at < deadline else deadline
            done, _ = await asyncio.wait({fut}, timeout=max(0.0, wake - now))
            if done:
                return fut.result()
            if wake < deadline:
                keepalive()

    def run_later(self, fn: Callable[[], None]) -> None:
        """Queue ``fn`` on the worker thread, before the next step (inline without a thread)."""
        if self._executor is None:
            fn()
            return
        self._executor.submit(fn)

    def close(self) -> None:
        """Shut the worker thread down (idempotent)."""
        if self._executor is not None:
            self._executor.shutdown(wait=True, cancel_futures=True)
            self._executor = None
