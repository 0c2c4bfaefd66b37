"""The test helpers themselves: the virtual-time event loop and the waits with a timeout."""

from __future__ import annotations

import asyncio
import socket

import pytest

from tests.virtual_time import VirtualTimeLoop, spend, virtual_time
from tests.waiting import until


@pytest.mark.timeout(30)  # a real hour of sleep would end here
@virtual_time
async def test_sleeps_and_timeouts_take_virtual_time_only():
    loop = asyncio.get_running_loop()
    assert isinstance(loop, VirtualTimeLoop)
    t0 = loop.time()
    # an hour of sleep and a timeout of a minute: exact on the loop's clock, instant on the wall
    await asyncio.sleep(3600.0)
    assert loop.time() - t0 == 3600.0
    with pytest.raises(TimeoutError):
        async with asyncio.timeout(60.0):
            await asyncio.Event().wait()
    assert loop.time() - t0 == pytest.approx(3660.0)


@virtual_time
async def test_executor_work_takes_the_compute_time_it_declares():
    loop = asyncio.get_running_loop()
    t0 = loop.time()

    def step(cost_s: float) -> str:
        spend(cost_s)
        return "done"

    fut = loop.run_in_executor(None, step, 0.25)
    # the loop goes on meanwhile: a timer due before the result fires first
    done, _ = await asyncio.wait({fut}, timeout=0.1)
    assert not done and loop.time() - t0 == pytest.approx(0.1)
    assert await fut == "done" and loop.time() - t0 == pytest.approx(0.25)

    def broken() -> None:
        spend(0.5)
        raise ValueError("boom")

    with pytest.raises(ValueError, match="boom"):
        await loop.run_in_executor(None, broken)
    assert loop.time() - t0 == pytest.approx(0.75)
    # on the loop itself, blocking code holds the clock's hands: time passes at once
    spend(1.0)
    assert loop.time() - t0 == pytest.approx(1.75)


@virtual_time
async def test_a_busy_wait_on_the_clock_still_ends():
    loop = asyncio.get_running_loop()
    deadline = loop.time() + 0.05
    spins = 0
    while loop.time() < deadline:  # polls with zero timeouts: time moves 1 ms per 100 polls
        await asyncio.sleep(0)
        spins += 1
    assert 4_000 <= spins <= 6_000


@virtual_time
async def test_sockets_work_and_do_not_move_the_clock():
    loop = asyncio.get_running_loop()
    got: asyncio.Queue[bytes] = asyncio.Queue()

    class Echo(asyncio.DatagramProtocol):
        def datagram_received(self, data: bytes, addr: object) -> None:
            got.put_nowait(data)

    transport, _ = await loop.create_datagram_endpoint(Echo, local_addr=("127.0.0.1", 0))
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.sendto(b"ping", transport.get_extra_info("sockname"))
        t0 = loop.time()
        assert await asyncio.wait_for(got.get(), 10.0) == b"ping"
        assert loop.time() - t0 < 10.0
    finally:
        transport.close()


def test_virtual_time_refuses_a_plain_function():
    with pytest.raises(TypeError, match="async def"):
        virtual_time(lambda: None)  # type: ignore[arg-type]


async def test_until_returns_at_the_event_and_names_what_never_came():
    loop = asyncio.get_running_loop()
    flag = {"set": False}
    loop.call_later(0.05, flag.update, {"set": True})
    await until(lambda: flag["set"], 10.0)
    with pytest.raises(AssertionError, match=r"after 0\.05 s waiting for the state: 7"):
        await until(lambda: False, 0.05, lambda: f"the state: {3 + 4}")
