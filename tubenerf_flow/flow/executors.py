"""Fan-out of a stage's inner work (render shards, evaluation rollouts).

Executors only submit work and report results; caching stays in the runner. The
interface is one call::

    results = executor.map(task, items, setup=load_model, setup_args=(path,))

``setup(*setup_args)`` runs once per worker (a NeRF or a policy loaded once per process
or Ray actor) and its return value is passed to every ``task(state, item)``. Results come
back in item order, so output is identical whatever the executor and the chunking.

No pool worker outlives the map that started it: an exception or an interrupt (KeyboardInterrupt,
which the stage worker raises on SIGTERM) in ``map`` terminates the workers instead of waiting for
their tasks, and a worker whose stage process dies (SIGKILL, nobody to shut the pool down) exits too.

The pool's workers start as forks of a fork server (multiprocessing's ``forkserver``) that has
imported what the stage process had imported when its first map began (torch, the world, the NeRF's
modules): a worker then begins with its imports done instead of repeating them (2.6 s of CPU for
torch alone on a 2-core machine), once per worker and map. The server is a fresh interpreter that
has only imported, never run, those modules (no threads, no OpenMP state to fork), and it exits with
the stage process. Where the platform has no fork server, or ``[executor] start = "spawn"`` says so,
or TMPDIR (a stage's is in the store) is too long a folder for the server's socket, the workers are
spawned (each a new interpreter that imports what its task needs).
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


def _init(setup, setup_args, stage: int) -> None:
    global _STATE
    _die_with_parent(os.getppid(), stage)
    _STATE = setup(*setup_args) if setup else None


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass
    return True


def _die_with_parent(parent: int, stage: int, poll_s: float = 0.5) -> None:
    """Exit once ``parent`` (the stage process, or the fork server it started) or the ``stage``
    process is gone: SIGKILL from the kernel on Linux when the parent goes (prctl PR_SET_PDEATHSIG), and,
    portably, a thread that polls both (an orphan is adopted by another process)."""
    import signal

    if sys.platform.startswith("linux"):
        try:
            import ctypes

            ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
        except (OSError, AttributeError):
            pass

    def watch() -> None:
        while os.getppid() == parent and _alive(stage):
            time.sleep(poll_s)
        os._exit(1)

    if os.getppid() != parent or not _alive(stage):  # gone before the watch began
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

    def __init__(self, workers: int | None = None, start: str = "forkserver"):
        self.workers = workers or os.cpu_count() or 1
        self.start = start

    def map(self, task: Callable, items: Iterable, setup: Callable | None = None, setup_args: tuple = ()) -> list:
        items = list(items)
        if self.workers <= 1 or len(items) <= 1:
            return SerialExecutor().map(task, items, setup, setup_args)
        pool = ProcessPoolExecutor(max_workers=min(self.workers, len(items)), mp_context=_context(self.start),
                                   initializer=_init, initargs=(setup, setup_args, os.getpid()))
        try:
            results = list(pool.map(_call, [task] * len(items), items))
            pool.shutdown(wait=True)  # the workers joined: the fork server has reaped them
        except BaseException:
            _kill_fork_server()  # the server and every worker it forked, at once
            _terminate(pool)  # spawned workers are this process's own
            raise
        finally:
            _stop_fork_server()
        return results

    def close(self) -> None:
        pass


def _context(start: str):
    """The fork server's context, told to import what this process has imported (effective when the
    server starts: at each map), or spawn's where that is asked for or there is no fork server."""
    import multiprocessing as mp

    if start == "spawn" or "forkserver" not in mp.get_all_start_methods() or not _socket_fits():
        return mp.get_context("spawn")
    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload(_imported())
    return ctx


SOCKET_PATH_MAX = 107
"""Bytes an AF_UNIX socket path may have on Linux (``sun_path``, less its NUL)."""
SOCKET_IN_TMPDIR = "/pymp-xxxxxxxx/listener-xxxxxxxx"
"""What multiprocessing adds to TMPDIR for the fork server's socket (its folder, the socket's name)."""


def _socket_fits() -> bool:
    """Whether the fork server's socket (``listener-XXXXXXXX`` in multiprocessing's folder, made under
    TMPDIR) fits a socket path. A stage's TMPDIR is in the store (the runner keeps its names short), so
    a store path over about 50 characters gets spawned workers: the socket stays out of /tmp, where a
    killed stage would leave it (Python 3.13 falls back to /tmp by itself)."""
    import tempfile

    return len(tempfile.gettempdir()) + len(SOCKET_IN_TMPDIR) <= SOCKET_PATH_MAX


def _stop_fork_server() -> None:
    """End this process's fork server once its workers are gone, and reap it: its CPU time, and its
    workers', then counts as this process's (the stage's ``cpu_seconds``); the next map starts another,
    preloaded with what is imported by then. ``_stop`` is multiprocessing's own (private, since 3.4)."""
    import multiprocessing.forkserver as fs

    stop = getattr(getattr(fs, "_forkserver", None), "_stop", None)
    if stop is not None:
        stop()


def _kill_fork_server() -> None:
    """On an interrupt or a failure: this process's fork server stopped (SIGSTOP: it forks no worker
    more), every process it forked killed, then the server. Asked politely instead, a server that is
    still importing its preload list (a stage interrupted as a map begins) reads the request only once
    its imports are done, seconds later: by then the runner has killed the stage, the server outlives
    it, and so does what it forks meanwhile."""
    import contextlib
    import multiprocessing.forkserver as fs

    import psutil

    pid = getattr(getattr(fs, "_forkserver", None), "_forkserver_pid", None)
    if pid is None:
        return
    with contextlib.suppress(psutil.Error):
        server = psutil.Process(pid)
        server.suspend()
        for proc in server.children(recursive=True):
            with contextlib.suppress(psutil.Error):
                proc.kill()
        server.kill()


def _imported() -> list[str]:
    """The public modules and packages this process has imported, two levels deep (the server's
    ``import a.b`` imports what ``a.b`` imports): a few hundred names for a stage with torch."""
    return sorted(name for name, mod in list(sys.modules.items())
                  if name != "__main__" and name.count(".") <= 1 and getattr(mod, "__file__", None)
                  and not any(part.startswith("_") for part in name.split(".")))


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
        return LocalExecutor(spec.get("workers"), spec.get("start", "forkserver"))
    if kind == "ray":
        from tubenerf_flow.flow.ray_executor import RayExecutor

        return RayExecutor(spec.get("address"), spec.get("workers"))
    raise ValueError(f"executor kind {kind!r}: use local, serial or ray")
