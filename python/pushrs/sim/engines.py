"""Where trials run: this process, a pool of worker processes, or a Ray cluster.

An engine takes tasks (`submit(i, seed)`: run ``fn(seed=seed, **kwargs)`` for collection index
i) and yields events as they finish, in any order:

- ``("done", i, result)``: the task returned `result`;
- ``("died", i, reason)``: the process running it died (a segfault, the OOM killer, a kill); the
  caller decides whether to submit it again.

Tasks may be submitted while the events are being read. `close(fast=True)` kills every worker at
once (Ctrl-C, SIGTERM); `close()` lets them finish. The pool's workers ignore SIGINT (the parent
decides what a Ctrl-C means) and, on Linux, are killed by the kernel when the process that
started them dies, so no worker outlives a killed collection.
"""

from __future__ import annotations

import contextlib
import ctypes
import multiprocessing
import multiprocessing.connection
import os
import signal
import sys
from collections import deque
from collections.abc import Callable, Iterator
from typing import Any

__all__ = [
    "BACKENDS",
    "MIN_PARALLEL_TASKS",
    "Engine",
    "auto_workers",
    "context",
    "import_ray",
    "make_engine",
    "worker_setup",
]

#: The backends `pushrs.sim.collect` accepts.
BACKENDS = ("local", "ray")
#: Fewer tasks than this run in this process when the caller leaves the number of workers to the
#: library: starting worker processes (each imports pushrs and MuJoCo) costs about as much as
#: that many trials on two cores (docs/small-scale.md).
MIN_PARALLEL_TASKS = 16
#: Seconds the pool waits for an event before looking at its queue again.
_POLL_S = 0.2
#: Seconds `close()` waits for a worker to exit before killing it.
_JOIN_S = 2.0
_PR_SET_PDEATHSIG = 1

Event = tuple[str, int, Any]


class Engine:
    """Interface of the engines (see the module's docstring)."""

    def submit(self, i: int, seed: int) -> None:
        raise NotImplementedError

    def events(self) -> Iterator[Event]:
        raise NotImplementedError

    def close(self, fast: bool = False) -> None:
        """Stop the workers (kill them at once when `fast`)."""

    def kill_now(self) -> None:
        """Kill every worker immediately (safe to call from a signal handler)."""


class SerialEngine(Engine):
    """Runs each task in this process, in submission order."""

    def __init__(self, fn: Callable[..., Any], kwargs: dict[str, Any]) -> None:
        self._fn, self._kwargs = fn, kwargs
        self._queue: deque[tuple[int, int]] = deque()

    def submit(self, i: int, seed: int) -> None:
        self._queue.append((i, seed))

    def events(self) -> Iterator[Event]:
        while self._queue:
            i, seed = self._queue.popleft()
            yield "done", i, self._fn(seed=seed, **self._kwargs)


def _die_with_parent() -> None:
    """Ask Linux to SIGKILL this process when its parent dies (no orphans after a kill)."""
    if not sys.platform.startswith("linux"):
        return
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
    except (OSError, AttributeError):
        return
    if os.getppid() == 1:  # the parent died before prctl took effect
        os._exit(1)


def worker_setup() -> None:
    """What every worker process does first: ignore SIGINT (the parent decides what a Ctrl-C
    means) and die with its parent."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _die_with_parent()


def _worker_main(conn: multiprocessing.connection.Connection, fn: Callable[..., Any],
                 kwargs: dict[str, Any]) -> None:
    worker_setup()
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return
        if msg is None:
            return
        i, seed = msg
        conn.send((i, fn(seed=seed, **kwargs)))


def context() -> multiprocessing.context.BaseContext:
    """The multiprocessing context of worker processes: forkserver where the platform has it,
    else spawn."""
    methods = multiprocessing.get_all_start_methods()
    return multiprocessing.get_context("forkserver" if "forkserver" in methods else "spawn")


def _exit_reason(code: int | None) -> str:
    if code is None:
        return "worker process vanished"
    if code < 0:
        try:
            name = signal.Signals(-code).name
        except ValueError:
            name = f"signal {-code}"
        return f"worker process killed by {name}"
    return f"worker process exited with status {code}"


class _Worker:
    def __init__(self, ctx: multiprocessing.context.BaseContext, fn: Callable[..., Any],
                 kwargs: dict[str, Any]) -> None:
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_worker_main, args=(child, fn, kwargs), daemon=True)
        self.proc.start()
        child.close()
        self.task: int | None = None


class PoolEngine(Engine):
    """A pool of `workers` processes, each fed one task at a time over its own pipe.

    A worker that dies is reported with its task (``"died"``) and replaced by a fresh one.
    """

    def __init__(self, fn: Callable[..., Any], kwargs: dict[str, Any], workers: int) -> None:
        self._fn, self._kwargs = fn, kwargs
        self._ctx = context()
        self._queue: deque[tuple[int, int]] = deque()
        self._seeds: dict[int, int] = {}
        self._workers = [_Worker(self._ctx, fn, kwargs) for _ in range(workers)]

    @property
    def pids(self) -> list[int]:
        """Process ids of the live workers."""
        return [w.proc.pid for w in self._workers if w.proc.pid is not None]

    def submit(self, i: int, seed: int) -> None:
        self._queue.append((i, seed))

    def _feed(self) -> None:
        for w in self._workers:
            if w.task is None and self._queue:
                i, seed = self._queue.popleft()
                try:
                    w.conn.send((i, seed))
                except (BrokenPipeError, OSError):
                    self._queue.appendleft((i, seed))  # found dead below
                    continue
                w.task = i

    def events(self) -> Iterator[Event]:
        while self._queue or any(w.task is not None for w in self._workers):
            self._feed()
            handles: list[Any] = [w.conn for w in self._workers]
            handles += [w.proc.sentinel for w in self._workers]
            ready = set(multiprocessing.connection.wait(handles, timeout=_POLL_S))
            for k, w in enumerate(list(self._workers)):
                dead = w.proc.sentinel in ready
                if w.conn in ready or (dead and w.conn.poll()):
                    try:
                        i, result = w.conn.recv()
                    except (EOFError, OSError):
                        dead = True
                    else:
                        w.task = None
                        yield "done", i, result
                if dead or not w.proc.is_alive():
                    w.proc.join(_JOIN_S)
                    task, reason = w.task, _exit_reason(w.proc.exitcode)
                    w.conn.close()
                    self._workers[k] = _Worker(self._ctx, self._fn, self._kwargs)
                    if task is not None:
                        yield "died", task, reason

    def kill_now(self) -> None:
        for w in self._workers:
            try:
                w.proc.kill()
            except (OSError, ValueError, AttributeError):
                pass

    def close(self, fast: bool = False) -> None:
        if fast:
            self.kill_now()
        else:
            for w in self._workers:
                try:
                    w.conn.send(None)
                except OSError:
                    pass
        for w in self._workers:
            w.proc.join(_JOIN_S)
            if w.proc.is_alive():
                w.proc.kill()
                w.proc.join(_JOIN_S)
            w.conn.close()
        self._workers = []


def import_ray() -> Any:
    """The `ray` module, else a ValueError saying how to install it."""
    try:
        import ray
    except ImportError:
        raise ValueError("backend: 'ray' needs Ray; install it with `pip install pushrs[ray]`") \
            from None
    return ray


class RayEngine(Engine):
    """Tasks as Ray remote functions (one CPU each), on a local Ray or a cluster.

    Uses the Ray already initialised in this process if there is one; otherwise starts a local
    Ray with `workers` CPUs (`address` None) or joins the cluster at `address` ("HOST:PORT" or
    "auto"), and shuts it down again in `close`. Ray's own task retries are off: a task whose
    worker dies is reported as ``"died"`` and the caller retries it.
    """

    def __init__(self, fn: Callable[..., Any], kwargs: dict[str, Any], workers: int | None,
                 address: str | None) -> None:
        ray = self._ray = import_ray()
        self._started = False
        if not ray.is_initialized():
            opts: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False,
                                    "configure_logging": False}
            if address is None:
                ray.init(num_cpus=workers or os.cpu_count() or 1, **opts)
            else:
                ray.init(address=address, **opts)
            self._started = True
        self._remote = ray.remote(num_cpus=1, max_retries=0)(fn)
        self._kwargs = kwargs
        self._refs: dict[Any, int] = {}

    def submit(self, i: int, seed: int) -> None:
        self._refs[self._remote.remote(seed=seed, **self._kwargs)] = i

    def events(self) -> Iterator[Event]:
        ray = self._ray
        died = (ray.exceptions.WorkerCrashedError, ray.exceptions.NodeDiedError,
                ray.exceptions.ObjectLostError, ray.exceptions.LocalRayletDiedError)
        while self._refs:
            ready, _ = ray.wait(list(self._refs), num_returns=len(self._refs), timeout=_POLL_S)
            for ref in ready:
                i = self._refs.pop(ref)
                try:
                    result = ray.get(ref)
                except died as exc:
                    yield "died", i, f"Ray worker died ({exc.__class__.__name__})"
                else:
                    yield "done", i, result

    def kill_now(self) -> None:
        self.close(fast=True)

    def close(self, fast: bool = False) -> None:
        for ref in list(self._refs):
            with contextlib.suppress(Exception):  # already finished or gone
                self._ray.cancel(ref, force=True)
        self._refs.clear()
        if self._started:
            self._ray.shutdown()
            self._started = False


def auto_workers(workers: int | None, n_tasks: int) -> int:
    """The worker processes to run `n_tasks` local tasks in: `workers` when given, else one per
    CPU, or 1 (this process) for fewer than `MIN_PARALLEL_TASKS` tasks; never more than the
    tasks (at least 1)."""
    if workers is None:
        workers = 1 if n_tasks < MIN_PARALLEL_TASKS else os.cpu_count() or 1
    return max(1, min(workers, n_tasks))


def make_engine(backend: str, fn: Callable[..., Any], kwargs: dict[str, Any], *,
                workers: int, address: str | None) -> Engine:
    """The engine for `backend` ("local": this process when `workers` is 1, else a pool)."""
    if backend == "ray":
        return RayEngine(fn, kwargs, workers, address)
    if workers == 1:
        return SerialEngine(fn, kwargs)
    return PoolEngine(fn, kwargs, workers)

