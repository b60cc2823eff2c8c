"""Fan-out of a stage's inner work (render shards, evaluation rollouts).

Executors only submit work and report results; caching stays in the runner. The
interface is one call::

    results = executor.map(task, items, setup=load_model, setup_args=(path,))

``setup(*setup_args)`` runs once per worker (a NeRF or a policy loaded once per process
or Ray actor) and its return value is passed to every ``task(state, item)``. Results come
back in item order, so output is identical whatever the executor and the chunking.
"""

from __future__ import annotations

import os
from concurrent.futures import ProcessPoolExecutor
from typing import Any, Callable, Iterable

_STATE: Any = None


def _init(setup, setup_args) -> None:
    global _STATE
    _STATE = setup(*setup_args) if setup else None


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

        with ProcessPoolExecutor(max_workers=min(self.workers, len(items)), mp_context=mp.get_context("spawn"),
                                 initializer=_init, initargs=(setup, setup_args)) as pool:
            return list(pool.map(_call, [task] * len(items), items))

    def close(self) -> None:
        pass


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
