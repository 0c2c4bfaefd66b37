"""An asyncio event loop on a virtual clock: wall-clock logic tested without the wall clock.

:class:`VirtualTimeLoop` is a selector event loop whose ``time()`` is virtual. Time stands still
while any callback runs and jumps straight to the next timer when every task waits (a sleep of
an hour returns at once, and exactly an hour later on the loop's clock), so a test of timeouts,
watchdogs and pacing gives the same result on an idle and on an overloaded machine. Sockets still
work (the selector is polled before the clock moves).

``run_in_executor`` runs the function inline, on the loop's thread, and completes its future
after the virtual compute time the function declared with :func:`spend` (0 if none): a "step
that takes 100 ms" is ``spend(0.1)``, not ``time.sleep(0.1)``. A busy wait (polling the clock
with zero timeouts) sees 1 ms pass per 100 loop iterations, so it ends as it would in real
time. Code under test must read the
loop's clock (``clock=loop.time``, ``asyncio.get_running_loop().time()``), never
``time.monotonic``.

Use :func:`virtual_time` on an ``async def`` test to run it on a fresh loop.
"""

from __future__ import annotations

import asyncio
import functools
import inspect
import selectors
from collections.abc import Callable, Coroutine
from typing import Any, TypeVar

T = TypeVar("T")


#: A busy wait (a task polling the clock with zero timeouts) would never see virtual time move:
#: after this many loop iterations in a row without a wait, the clock moves ``_BUSY_QUANTUM_S``.
_BUSY_ITERATIONS = 100
_BUSY_QUANTUM_S = 1e-3


class _FastForwardSelector(selectors.DefaultSelector):
    """Poll the real selector; when nothing is ready, move the loop's clock instead of blocking."""

    def __init__(self) -> None:
        super().__init__()
        self.loop: VirtualTimeLoop | None = None
        self._busy = 0

    def select(self, timeout: float | None = None) -> list[tuple[selectors.SelectorKey, int]]:
        ready = super().select(0)
        assert self.loop is not None
        if ready:
            self._busy = 0
            return ready
        if timeout is not None and timeout <= 0:
            self._busy += 1
            if self._busy >= _BUSY_ITERATIONS:
                self._busy = 0
                self.loop.advance(_BUSY_QUANTUM_S)
            return ready
        self._busy = 0
        if timeout is None:  # no timer pending: only I/O (or another thread) can wake the loop
            return super().select(None)
        self.loop.advance(timeout)
        return []


class VirtualTimeLoop(asyncio.SelectorEventLoop):
    """A selector event loop whose clock only moves when every task waits (module docstring)."""

    def __init__(self, start_s: float = 0.0) -> None:
        self._now = float(start_s)
        self._spent: float | None = None
        selector = _FastForwardSelector()
        super().__init__(selector)
        selector.loop = self

    def time(self) -> float:
        """Return the virtual time [s]."""
        return self._now

    def advance(self, seconds: float) -> None:
        """Move the clock forward by ``seconds`` [s] (as if the loop had blocked that long)."""
        if seconds < 0:
            raise ValueError(f"cannot go back in time ({seconds} s)")
        self._now += seconds

    def spend(self, seconds: float) -> None:
        """Declare ``seconds`` [s] of compute time for the code running now (see :func:`spend`)."""
        if self._spent is not None:  # inside run_in_executor: the future completes that late
            self._spent += seconds
        else:  # on the loop itself: blocking code holds the loop up, time passes
            self.advance(seconds)

    def run_in_executor(  # type: ignore[override]
        self, executor: Any, func: Callable[..., T], *args: Any
    ) -> asyncio.Future[T]:
        """Run ``func`` inline; its future completes after the compute time it declared."""
        fut: asyncio.Future[T] = self.create_future()
        outer = self._spent
        self._spent = 0.0
        try:
            result = func(*args)
        except BaseException as exc:  # delivered through the future, as an executor would
            cost = self._spent
            self._spent = outer
            self.call_later(cost, _settle, fut, None, exc)
        else:
            cost = self._spent
            self._spent = outer
            self.call_later(cost, _settle, fut, result, None)
        return fut


def _settle(fut: asyncio.Future[Any], result: Any, exc: BaseException | None) -> None:
    if fut.cancelled():
        return
    if exc is not None:
        fut.set_exception(exc)
    else:
        fut.set_result(result)


def spend(seconds: float) -> None:
    """Declare that the code running now takes ``seconds`` [s] (on a :class:`VirtualTimeLoop`).

    Called from a function run by ``run_in_executor`` it delays that function's result; called
    on the loop itself it advances the clock, as a blocking call would.
    """
    loop = asyncio.get_running_loop()
    if not isinstance(loop, VirtualTimeLoop):
        raise RuntimeError("spend() needs a VirtualTimeLoop (decorate the test with virtual_time)")
    loop.spend(seconds)


def virtual_time(
    test: Callable[..., Coroutine[Any, Any, T]],
) -> Callable[..., T]:
    """Run an ``async def`` test on a fresh :class:`VirtualTimeLoop` (fixtures still work)."""
    if not inspect.iscoroutinefunction(test):
        raise TypeError(f"virtual_time decorates an async def test, not {test!r}")

    @functools.wraps(test)
    def run(*args: Any, **kwargs: Any) -> T:
        loop = VirtualTimeLoop()
        try:
            return loop.run_until_complete(test(*args, **kwargs))
        finally:
            try:
                _cancel_leftovers(loop)
                loop.run_until_complete(loop.shutdown_asyncgens())
            finally:
                loop.close()

    return run


def _cancel_leftovers(loop: VirtualTimeLoop) -> None:
    tasks = [t for t in asyncio.all_tasks(loop) if not t.done()]
    for t in tasks:
        t.cancel()
    if tasks:
        loop.run_until_complete(asyncio.gather(*tasks, return_exceptions=True))
