"""Where cells run: ``local`` (the standard library's process pool) or ``ray`` (a Ray cluster).

Both take cells one at a time (``submit``), hand back finished cell records as they arrive
(``results``) and kill what is in flight on ``stop``. The worker side is the same function,
``cells.execute_cell``, so a cell gives the same record on both engines (but for its wall-clock
fields). Every worker runs with one BLAS/OpenMP thread, as the CLI does.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import queue
import signal
from typing import Any, Final, Protocol

from pmpc_offboard.algorithm.optional_torch import torch_available
from pmpc_offboard.campaign.cells import CellFn, CellTask, execute_cell, failed_record, run_cell
from pmpc_offboard.errors import ConfigError

log = logging.getLogger(__name__)

#: Thread settings of every worker (set before numpy loads there).
THREAD_ENV: Final = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


class Engine(Protocol):
    """What the campaign runner needs from an engine."""

    name: str
    workers: int

    def start(self) -> None:
        """Start the workers."""
        ...

    def submit(self, task: CellTask) -> None:
        """Queue ``task`` on a worker."""
        ...

    def results(self, timeout_s: float) -> list[dict[str, Any]]:
        """Return the records finished since the last call, waiting up to ``timeout_s`` for one."""
        ...

    def abandon(self, task_id: str) -> None:
        """Give up on a cell that did not answer in time (cancelled where the engine can)."""
        ...

    def stop(self, kill: bool) -> None:
        """Release the workers; ``kill`` ends cells in flight at once instead of waiting."""
        ...


def _init_local_worker() -> None:
    # Ctrl-C reaches the whole process group: only the driver handles it (it ends the pool).
    signal.signal(signal.SIGINT, signal.SIG_IGN)


class LocalEngine:
    """A ``multiprocessing`` pool (forkserver) of ``workers`` processes on this machine."""

    name = "local"

    def __init__(self, workers: int | None = None, cell_fn: CellFn = run_cell) -> None:
        """Use ``workers`` processes (default: one per core) running ``cell_fn``."""
        self.workers = workers or os.cpu_count() or 1
        self._cell_fn = cell_fn
        self._pool: Any = None
        self._done: queue.Queue[dict[str, Any]] = queue.Queue()

    def start(self) -> None:
        """Spawn the worker processes."""
        for k, v in THREAD_ENV.items():
            os.environ.setdefault(k, v)
        # forkserver: workers fork from a server that has imported the harness (and torch, the
        # optional [mlp] extra, when installed) once, with no threads there, unlike this
        # process; a new worker then starts in milliseconds instead of importing them again
        ctx = multiprocessing.get_context("forkserver")
        preload = ["pmpc_offboard.campaign.cells"] + (["torch"] if torch_available() else [])
        ctx.set_forkserver_preload(preload)
        self._pool = ctx.Pool(self.workers, initializer=_init_local_worker)

    def submit(self, task: CellTask) -> None:
        """Queue ``task``; its record arrives through ``results``."""

        def on_error(exc: BaseException, t: CellTask = task) -> None:
            self._done.put(failed_record(t, type(exc).__name__, f"worker error: {exc}", 0.0))

        self._pool.apply_async(execute_cell, (task, self._cell_fn), callback=self._done.put,
                               error_callback=on_error)

    def results(self, timeout_s: float) -> list[dict[str, Any]]:
        """Return the records that arrived, waiting up to ``timeout_s`` for the first."""
        out: list[dict[str, Any]] = []
        try:
            out.append(self._done.get(timeout=timeout_s))
            while True:
                out.append(self._done.get_nowait())
        except queue.Empty:
            pass
        return out

    def abandon(self, task_id: str) -> None:
        """A pool task cannot be cancelled: its late answer, if any, is ignored by the runner."""

    def stop(self, kill: bool) -> None:
        """End the pool (``kill``: terminate the workers, losing the cells in flight)."""
        if self._pool is None:
            return
        if kill:
            self._pool.terminate()
        else:
            self._pool.close()
        self._pool.join()
        self._pool = None


class RayEngine:
    """Each cell a Ray task, on a local Ray (``num_cpus=workers``) or the cluster at ``address``."""

    name = "ray"

    def __init__(self, workers: int | None = None, address: str | None = None,
                 cell_fn: CellFn = run_cell) -> None:
        """Run ``cell_fn`` on ``workers`` CPUs (default: all of the cluster's / this machine's)."""
        self.workers = workers or (0 if address else os.cpu_count() or 1)
        self._address = address
        self._cell_fn = cell_fn
        self._ray: Any = None
        self._remote: Any = None
        self._refs: dict[Any, CellTask] = {}

    def start(self) -> None:
        """Connect to (or start) Ray; ConfigError when ray is not installed."""
        try:
            import ray
        except ImportError as err:
            raise ConfigError("--engine ray needs Ray: pip install 'pmpc-offboard[ray]'") from err
        self._ray = ray
        if self._address:
            # remote nodes do not inherit this process's environment: set it per worker
            ray.init(address=self._address, runtime_env={"env_vars": dict(THREAD_ENV)},
                     logging_level=logging.WARNING)
            if not self.workers:
                self.workers = max(1, int(ray.cluster_resources().get("CPU", 1)))
        else:
            # local workers inherit the environment of the Ray processes started here (a
            # runtime_env would cost each new worker ~4 s, measured)
            for k, v in THREAD_ENV.items():
                os.environ.setdefault(k, v)
            ray.init(num_cpus=self.workers, include_dashboard=False,
                     logging_level=logging.WARNING)
        self._remote = ray.remote(num_cpus=1, max_retries=0)(execute_cell)

    def submit(self, task: CellTask) -> None:
        """Start ``task`` as a Ray task."""
        self._refs[self._remote.remote(task, self._cell_fn)] = task

    def results(self, timeout_s: float) -> list[dict[str, Any]]:
        """Return the records of the tasks that finished, waiting up to ``timeout_s`` for one."""
        ray = self._ray
        if not self._refs:
            return []
        ready, rest = ray.wait(list(self._refs), num_returns=1, timeout=timeout_s)
        if ready and rest:
            more, _ = ray.wait(rest, num_returns=len(rest), timeout=0)
            ready += more
        out = []
        for ref in ready:
            task = self._refs.pop(ref)
            try:
                out.append(ray.get(ref))
            except ray.exceptions.RayError as err:
                out.append(failed_record(task, type(err).__name__, f"ray: {err}", 0.0))
        return out

    def abandon(self, task_id: str) -> None:
        """Cancel the task of ``task_id`` (force: its worker is killed)."""
        for ref, task in list(self._refs.items()):
            if task.id == task_id:
                self._ray.cancel(ref, force=True)
                del self._refs[ref]

    def stop(self, kill: bool) -> None:
        """Cancel what is in flight (``kill``) and disconnect from Ray."""
        if self._ray is None:
            return
        if kill:
            for ref in self._refs:
                self._ray.cancel(ref, force=True)
        self._refs.clear()
        self._ray.shutdown()
        self._ray = None


def make_engine(name: str, workers: int | None, address: str | None,
                cell_fn: CellFn = run_cell) -> Engine:
    """Return the engine called ``name`` ('local' or 'ray')."""
    if name == "local":
        if address:
            raise ConfigError("--address is for --engine ray")
        return LocalEngine(workers, cell_fn)
    if name == "ray":
        return RayEngine(workers, address, cell_fn)
    raise ConfigError(f"--engine {name!r} unknown; choose local or ray")
