"""Wait for a condition with a timeout, so a slow machine makes a test slower, never red.

``until`` polls ``predicate`` until it is true and raises ``AssertionError`` naming what was
awaited once ``timeout_s`` has passed (``what`` may be a function, called then, to describe the
state the wait ended in). Use it instead of "send, sleep, assert": the wait ends as soon as the
event happened, and the timeout is generous because only a broken product ever reaches it. The
deadline is on the running loop's clock, so it works unchanged under
:class:`tests.virtual_time.VirtualTimeLoop`.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from typing import Any

#: [s] default timeout: far beyond any healthy wait, short enough to fail a broken test quickly.
TIMEOUT_S = 20.0
#: [s] default polling period.
POLL_S = 0.005


Description = str | Callable[[], str] | None


def _message(what: Description, predicate: Callable[[], object], timeout_s: float) -> str:
    name = what() if callable(what) else what
    return f"timed out after {timeout_s:g} s waiting for {name or predicate.__name__}"


async def until(
    predicate: Callable[[], object],
    timeout_s: float = TIMEOUT_S,
    what: Description = None,
    poll_s: float = POLL_S,
) -> None:
    """Wait until ``predicate()`` is true; AssertionError after ``timeout_s`` [s] of loop time."""
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    while not predicate():
        if loop.time() > deadline:
            raise AssertionError(_message(what, predicate, timeout_s))
        await asyncio.sleep(poll_s)


async def sim_seconds(vehicle: Any, seconds: float, timeout_s: float = 60.0) -> None:
    """Wait until a simulated vehicle has flown ``seconds`` [s] more of its own (simulated) time.

    ``vehicle`` is a ``sim_bridge`` ``SimVehicle``; a loaded machine makes the wait longer in
    wall time, never shorter in vehicle time.
    """
    t_end = vehicle.simulation.t_s + seconds
    await until(lambda: vehicle.simulation.t_s >= t_end, timeout_s,
                lambda: f"{seconds} s of simulated time (at {vehicle.simulation.t_s:.3f} s, "
                        f"until {t_end:.3f} s)")
