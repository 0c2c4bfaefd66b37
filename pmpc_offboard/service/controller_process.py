"""The parallel MPC in its own process: the daemon's event loop and the step stop sharing a GIL.

In one process the control step (≈ 6–8 ms of CPU per tick: linearisation, QP, predictions) runs
in a worker thread and competes for the interpreter lock with the event loop (telemetry
parsing, recording, the console) and the learner's thread (measured with the simulator in the
same process: a step's wall time was 1.4x its CPU time at p50 and 3x at p90). On an idle 2-core
machine with the simulator in its own process the two placements measured alike
(docs/performance.md). Here ``ParallelMPC`` (its
pool and learner thread included) lives in a child interpreter (``python -m`` this module,
connected by a socket pair); the daemon calls :meth:`ControllerProcess.step` from its step
thread, which blocks on the socket (the lock is released while it waits). The child replies
after the step's feedback phase and then runs the preparation phase of the next tick
(``ParallelMPC.prepare_next``) while the daemon sends the setpoint. The flight plan's
current segment travels with every step request, so the child's copy of the reference is
always the supervisor's.

The child's only I/O is its end of the socket pair and the checkpoint it writes on close.
"""

from __future__ import annotations

import contextlib
import logging
import signal
import socket
import subprocess
import sys
import threading
from collections.abc import Callable
from dataclasses import dataclass
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

from pmpc_offboard.algorithm.model_handover import ModelSource
from pmpc_offboard.algorithm.parallel_mpc import ControlStep, ParallelMPC
from pmpc_offboard.errors import PmpcError
from pmpc_offboard.service.plan import FlightPlan

log = logging.getLogger(__name__)

#: [s] how long the child may take to import and build the controller
START_TIMEOUT_S = 60.0


class ControllerProcessError(PmpcError):
    """The controller process died or did not start: the control loop fails, the daemon lands."""

    #: the control loop re-raises it instead of hovering on (no later step can succeed)
    fatal = True


@dataclass(frozen=True)
class _Reply:
    """What the child returns with every step: the step and the figures the daemon shows."""

    step: ControlStep
    fits: int
    model_source: ModelSource
    model_version: int
    worker_error: BaseException | None
    counters: dict[str, int]


def _child_main(conn: Connection, build: Callable[[], tuple[ParallelMPC, Any]]) -> None:
    """Child process: build the controller, then serve step / close requests until closed."""
    # Ctrl-C reaches the whole process group: the daemon lands and closes this process itself
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        pmpc, _ = build()
        plan = pmpc.reference
        # the preparation phase runs after each reply, while the daemon sends the setpoint
        pmpc.defer_preparation = True
    except BaseException as exc:  # reported to the parent, which fails the flight's start
        conn.send(("error", exc))
        return
    conn.send(("ready", None))
    try:
        _serve(conn, pmpc, plan)
    finally:
        pmpc.close()


def _serve(conn: Connection, pmpc: ParallelMPC, plan: Any) -> None:
    """Answer step requests until the daemon closes the controller (or goes away)."""
    while True:
        try:
            msg = conn.recv()
        except EOFError:  # the daemon is gone
            return
        kind = msg[0]
        if kind == "step":
            _, segment, args, kwargs = msg
            if isinstance(plan, FlightPlan):
                plan.set_segment(segment)
            try:
                cs = pmpc.step(*args, **kwargs)
            except Exception as exc:  # an InputError is the caller's: re-raised there
                conn.send(("error", exc))
                continue
            source, version, _ = pmpc.model_in_use
            conn.send(("ok", _Reply(cs, pmpc.fits, source, version, pmpc.worker_error,
                                    pmpc.counters())))
            _prepare(pmpc)
        elif kind == "close":
            _, checkpoint_path = msg
            pmpc.close()
            name = None
            if checkpoint_path is not None:
                from pmpc_offboard.checkpoint import save_flight_checkpoint

                name = save_flight_checkpoint(Path(checkpoint_path), pmpc,
                                              source=str(Path(checkpoint_path).parent))
            conn.send(("closed", name))
            return


def _prepare(pmpc: ParallelMPC) -> None:
    """Run the next tick's preparation phase; a failure leaves the next step to do it all."""
    try:
        pmpc.prepare_next()
    except Exception:  # the next step runs cold (and learns what this one could not)
        log.exception("preparation of the next tick failed")


class ControllerProcess:
    """``ParallelMPC`` behind a pipe: the control loop's ``StepController``.

    Same ``step`` signature, and the figures the daemon reads (``fits``, ``model_in_use``,
    ``worker_error``) as of the last step.

    ``build``: a picklable callable returning ``(ParallelMPC, nominal model)`` — run in the
    child; ``plan``: the daemon's flight plan, whose segment is sent with each step.
    """

    def __init__(
        self,
        build: Callable[[], tuple[ParallelMPC, Any]],
        plan: FlightPlan,
        start_timeout_s: float = START_TIMEOUT_S,
    ) -> None:
        self._plan = plan
        # A plain interpreter (python -m this module) and a socket pair: unlike multiprocessing's
        # spawn it never re-imports the caller's __main__, and the child dies with the pipe.
        parent_sock, child_sock = socket.socketpair()
        self._proc = subprocess.Popen(
            [sys.executable, "-m", __name__, str(child_sock.fileno())],
            pass_fds=(child_sock.fileno(),),
            stdin=subprocess.DEVNULL,
        )
        child_sock.close()
        self._conn = Connection(parent_sock.detach())
        self._lock = threading.Lock()
        self.fits = 0
        self._model: tuple[ModelSource, int, Any] = (ModelSource.NOMINAL, 0, None)
        self.worker_error: BaseException | None = None
        self._counters: dict[str, int] = {}
        self._closed = False
        try:
            self._conn.send(("build", build))
        except (OSError, ValueError) as exc:
            self._kill()
            raise ControllerProcessError(f"the controller process did not start: {exc}") from exc
        if not self._conn.poll(start_timeout_s):
            self._kill()
            raise ControllerProcessError(
                f"the controller process did not start within {start_timeout_s:g} s")
        kind, payload = self._recv()
        if kind != "ready":
            self._kill()
            raise ControllerProcessError(f"the controller process failed to start: {payload!r}")

    @property
    def model_in_use(self) -> tuple[ModelSource, int, Any]:
        """Return (source, version, None) as of the last step (the model stays in the child)."""
        return self._model

    @property
    def pid(self) -> int:
        """Return the child's process id."""
        return self._proc.pid

    def _recv(self) -> tuple[str, Any]:
        try:
            msg = self._conn.recv()
        except (EOFError, OSError) as exc:
            raise ControllerProcessError(
                f"the controller process died (exit code {self._proc.poll()})") from exc
        return msg[0], msg[1]

    def step(self, state12: Any, t_s: float, u_applied: Any = None, input_delay_s: float = 0.0,
             applied_delay_s: float | None = None, ground_contact: bool = False) -> ControlStep:
        """Run ``ParallelMPC.step`` in the child (blocks this thread, not the interpreter)."""
        with self._lock:
            if self._closed:
                raise ControllerProcessError("the controller process is closed")
            try:
                self._conn.send(("step", self._plan.segment, (state12, t_s, u_applied),
                                 {"input_delay_s": input_delay_s,
                                  "applied_delay_s": applied_delay_s,
                                  "ground_contact": ground_contact}))
            except (OSError, ValueError) as exc:
                raise ControllerProcessError("the controller process died") from exc
            kind, payload = self._recv()
        if kind == "error":
            raise payload
        reply: _Reply = payload
        self.fits = reply.fits
        self._model = (reply.model_source, reply.model_version, None)
        self.worker_error = reply.worker_error
        self._counters = reply.counters
        return reply.step

    def counters(self) -> dict[str, int]:
        """Return ``ParallelMPC.counters()`` as of the last step."""
        return dict(self._counters)

    def close(self, checkpoint_path: Path | None = None, timeout_s: float = 30.0) -> str | None:
        """Stop the child (its learner first); return the checkpoint's name if one was written.

        ``checkpoint_path``: where the child writes the live pool (``replay.fit`` format).
        """
        name = None
        with self._lock:
            if self._closed:
                return None
            self._closed = True
            try:
                self._conn.send(("close", None if checkpoint_path is None
                                 else str(checkpoint_path)))
                if self._conn.poll(timeout_s):
                    kind, payload = self._recv()
                    name = payload if kind == "closed" else None
            except (OSError, ValueError, ControllerProcessError) as exc:
                log.warning("controller process: no orderly close (%s)", exc)
        with contextlib.suppress(subprocess.TimeoutExpired):
            self._proc.wait(5.0)
        self._kill()
        self._conn.close()
        return name

    def _kill(self) -> None:
        if self._proc.poll() is None:
            self._proc.terminate()
            try:
                self._proc.wait(5.0)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait(5.0)


def main(argv: list[str] | None = None) -> int:
    """Child entry point: ``python -m pmpc_offboard.service.controller_process FD``."""
    args = sys.argv[1:] if argv is None else argv
    conn = Connection(int(args[0]))
    try:
        kind, build = conn.recv()
    except EOFError:
        return 1
    if kind != "build":
        return 1
    # run the module's own copy (not __main__'s) so the replies pickle as their real classes
    from pmpc_offboard.service import controller_process

    controller_process._child_main(conn, build)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
