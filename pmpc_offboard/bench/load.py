"""Repeatable load conditions for the real-time loop benchmarks: idle, a busy core, one core.

- ``idle``: nothing added (the machine as it is; report its load average alongside);
- ``busy-core``: one busy process (``while True: pass``) pinned to another CPU than the
  benchmark's first, started before the flight and stopped after it;
- ``one-core``: the benchmark process pinned to one CPU, so everything it starts after (the
  simulator process, the daemon's controller process) inherits the pin and shares that core.

Linux only for the pinning (``os.sched_setaffinity``); elsewhere a condition that needs it is a
``ConfigError``.
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
from collections.abc import Iterator
from typing import Final

from pmpc_offboard.errors import ConfigError

LOAD_CONDITIONS: Final = ("idle", "busy-core", "one-core")
_BUSY_LOOP: Final = "while True: pass"


def _affinity() -> set[int]:
    if not hasattr(os, "sched_getaffinity"):
        raise ConfigError("load conditions busy-core / one-core need CPU pinning (Linux)")
    return set(os.sched_getaffinity(0))


@contextlib.contextmanager
def load_condition(name: str) -> Iterator[dict[str, object]]:
    """Hold the load condition ``name`` for the ``with`` body; yield what was set up.

    The yielded dict names the condition and the CPUs involved (for the result file).
    """
    if name not in LOAD_CONDITIONS:
        raise ConfigError(f"load condition must be one of {', '.join(LOAD_CONDITIONS)}, "
                          f"got {name!r}")
    info: dict[str, object] = {"condition": name}
    if name == "idle":
        yield info
        return
    cpus = sorted(_affinity())
    if name == "one-core":
        before = set(cpus)
        os.sched_setaffinity(0, {cpus[0]})
        info["cpus"] = [cpus[0]]
        try:
            yield info
        finally:
            os.sched_setaffinity(0, before)
        return
    if len(cpus) < 2:
        raise ConfigError("load condition busy-core needs at least 2 CPUs")
    busy_cpu = cpus[-1]
    proc = subprocess.Popen(  # stopped in ``finally``
        [sys.executable, "-c", _BUSY_LOOP], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )
    try:
        os.sched_setaffinity(proc.pid, {busy_cpu})
    except OSError:  # it exited already: nothing to stop, nothing loaded
        proc.wait()
        raise
    info["busy_cpu"] = busy_cpu
    info["busy_pid"] = proc.pid
    try:
        yield info
    finally:
        stop_process(proc)


def stop_process(proc: subprocess.Popen[bytes], timeout_s: float = 10.0) -> None:
    """Terminate a child process this benchmark started, kill it if it does not exit, reap it."""
    proc.terminate()
    try:
        proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
