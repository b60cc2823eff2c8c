"""Fan-out of a stage's inner work (render shards, evaluation rollouts).

Executors only submit work and report results; caching stays in the runner. The
interface is one call::

    results = executor.map(task, items, setup=load_model, setup_args=(path,))

``setup(*setup_args)`` runs once per worker (a NeRF or a policy loaded once per process
or Ray actor) and its return value is passed to every ``task(state, item)``. Results come
back in item order, so output is identical whatever the executor and the chunking.

No pool worker outlives the map that started it: an exception or an interrupt (KeyboardInterrupt,
which the stage worker raises on SIGTERM) in ``map`` terminates the workers instead of waiting for
their tasks, and a worker whose parent dies (SIGKILL, nobody to shut the pool down) exits too.
"""

from __future__ import annotations

import os
import sys
import threading
import time
from concurrent.futures import ProcessPoolExecutor
from typing import Any, Callable, Iterable

_STATE: Any = None
PR_SET_PDEATHSIG = 1
"""Linux prctl option: the kernel signals this process when the thread that started it exits."""


def _init(setup, setup_args, parent: int) -> None:
    global _STATE
    _die_with_parent(parent)
    _STATE = setup(*setup_args) if setup else None


def _die_with_parent(parent: int, poll_s: float = 0.5) -> None:
    """Exit once ``parent`` is gone: SIGKILL from the kernel on Linux (prctl PR_SET_PDEATHSIG), and,
    portably, a thread that polls the parent pid (the process is then adopted by another)."""
    import signal

    if sys.platform.startswith("linux"):
        try:
            import ctypes

            ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
        except (OSError, AttributeError):
            pass

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(poll_s)
        os._exit(1)

    if os.getppid() != parent:  # the parent died before the watch began
        os._exit(1)
    threading.Thread(target=watch, name="die-with-parent", daemon=True).start()


def _call(task, item):
    return task(_STATE, item)


class SerialExecutor:
    """Runs everything in the stage's own process (``workers = 1``)."""

    kind = "serial"

    def map(self, task: Callable, items: Iterable, setup: Callable | None = None, setup_args: tuple = ()) -> list:
        state = setup(*setup_args) if setup else None
        return [task(state, item) for item in items]

    def close(self) -> None:
        pass


class LocalExecutor:
    """A process pool on this machine, one setup per worker process."""

    kind = "local"

    def __init__(self, workers: int | None = None):
        self.workers = workers or os.cpu_count() or 1

    def map(self, task: Callable, items: Iterable, setup: Callable | None = None, setup_args: tuple = ()) -> list:
        items = list(items)
        if self.workers <= 1 or len(items) <= 1:
            return SerialExecutor().map(task, items, setup, setup_args)
        import multiprocessing as mp

        pool = ProcessPoolExecutor(max_workers=min(self.workers, len(items)), mp_context=mp.get_context("spawn"),
                                   initializer=_init, initargs=(setup, setup_args, os.getpid()))
        try:
            results = list(pool.map(_call, [task] * len(items), items))
        except BaseException:
            _terminate(pool)
            raise
        pool.shutdown(wait=True)
        return results

    def close(self) -> None:
        pass


def _terminate(pool: ProcessPoolExecutor, grace_s: float = 2.0) -> None:
    """Stop the pool's workers now (SIGTERM, then SIGKILL after ``grace_s``), dropping queued tasks."""
    procs = list((getattr(pool, "_processes", None) or {}).values())  # public only from Python 3.14 on
    for proc in procs:
        if proc.is_alive():
            proc.terminate()
    deadline = time.monotonic() + grace_s
    for proc in procs:
        proc.join(max(0.0, deadline - time.monotonic()))
        if proc.is_alive():
            proc.kill()
            proc.join(1.0)
    pool.shutdown(wait=False, cancel_futures=True)


def make_executor(spec: dict) -> Any:
    kind = spec.get("kind", "local")
    if kind == "serial":
        return SerialExecutor()
    if kind == "local":
        return LocalExecutor(spec.get("workers"))
    if kind == "ray":
        from tubenerf_flow.flow.ray_executor import RayExecutor

        return RayExecutor(spec.get("address"), spec.get("workers"))
    raise ValueError(f"executor kind {kind!r}: use local, serial or ray")
