"""Executors: same results in the same order whatever the executor; setup once per worker."""

from __future__ import annotations

import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from tubenerf_flow.flow.executors import SOCKET_IN_TMPDIR, SOCKET_PATH_MAX, LocalExecutor, SerialExecutor, make_executor

REPO = Path(__file__).resolve().parents[2]


def _setup(base):
    return {"base": base, "pid": os.getpid()}


def _task(state, item):
    return state["base"] + item * item, state["pid"]


def _pool_matches_serial(start: str) -> None:
    items = list(range(40))
    serial = SerialExecutor().map(_task, items, setup=_setup, setup_args=(10,))
    pool = LocalExecutor(workers=2, start=start).map(_task, items, setup=_setup, setup_args=(10,))
    assert [r for r, _ in pool] == [r for r, _ in serial] == [10 + i * i for i in items]
    assert len({pid for _, pid in pool}) <= 2 and os.getpid() not in {pid for _, pid in pool}


@pytest.mark.parametrize("start", ["forkserver", "spawn"])
def test_local_pool_matches_serial_and_sets_up_once_per_worker(start):
    _fresh(f"t._pool_matches_serial({start!r})")


def _fresh(call: str, tmpdir: Path | None = None) -> str:
    """Run ``call`` (this module is ``t`` there) in a new interpreter, as a stage process runs its maps: a fork
    server preloads what its process imported, and this one (pytest's) has imported torch and the rest."""
    code = f"import os\nfrom tests.flow import test_executors as t\n{call}"
    env = dict(os.environ, PYTHONPATH=str(REPO), **({"TMPDIR": str(tmpdir)} if tmpdir else {}))
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=REPO, env=env)
    assert r.returncode == 0, r.stderr[-2000:]
    return r.stdout


def test_make_executor_kinds():
    assert make_executor({"kind": "serial"}).kind == "serial"
    assert make_executor({"kind": "local", "workers": 3}).workers == 3
    assert make_executor({"kind": "local"}).start == "forkserver"
    assert make_executor({"kind": "local", "start": "spawn"}).start == "spawn"


def _imports(state, item):
    return item, "json.decoder" in sys.modules, "tubenerf_flow.flow.api" in sys.modules


def _spin(state, seconds):
    end = time.process_time() + seconds
    while time.process_time() < end:
        pass
    return os.getpid()


def test_fork_server_workers_start_with_the_stage_processs_imports_and_their_cpu_is_counted():
    """A fork server's workers begin with what their process imported (no import repeated), and once
    the map returns, the server and its workers are gone and their CPU time is that process's
    (children's) time, as a spawned pool's is: a stage's ``cpu_seconds`` holds its pool's work."""
    _fresh("t._fork_server_checks()")


def _fork_server_checks() -> None:
    import json.decoder  # noqa: F401 - imported here, so the server preloads it
    import multiprocessing.forkserver as fs

    import tubenerf_flow.flow.api  # noqa: F401

    assert LocalExecutor(workers=2).map(_imports, [1, 2]) == [(1, True, True), (2, True, True)]
    before = _children_cpu_s()
    pids = LocalExecutor(workers=2).map(_spin, [0.5, 0.5])
    assert len(set(pids)) == 2 and fs._forkserver._forkserver_pid is None  # the server was stopped and reaped
    assert _children_cpu_s() - before >= 0.9  # both workers' CPU


def _children_cpu_s() -> float:
    """User and system CPU seconds of this process's reaped children (the spin's clock reads are system time)."""
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


@pytest.mark.parametrize("name, forked", [("d", True), ("d" * 80, False)])
def test_the_fork_server_runs_where_its_socket_fits_in_tmpdir(name, forked):
    """Under a TMPDIR too long for the server's socket (107 bytes on Linux: 'AF_UNIX path too long'),
    the workers are spawned (their parent is the mapping process) instead of forked from a server
    whose socket would go outside TMPDIR; either way nothing is left in TMPDIR."""
    with tempfile.TemporaryDirectory() as base:  # the system's, short (pytest's tmp_path is up to 70 bytes)
        tmpdir = Path(base) / name
        tmpdir.mkdir()
        assert (len(str(tmpdir)) + len(SOCKET_IN_TMPDIR) <= SOCKET_PATH_MAX) is forked  # the test's own premise
        _parents_under(tmpdir, forked)


def _parents_under(tmpdir: Path, forked: bool) -> None:
    me, *parents = map(int, _fresh("print(os.getpid(), *t.LocalExecutor(workers=2).map(t._parent, [1, 2]))", tmpdir).split())
    assert len(parents) == 2 and (me not in parents) is forked
    assert not list(tmpdir.iterdir())


def _parent(state, item):
    return os.getppid()
