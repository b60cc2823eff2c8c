"""The session's one build of the tiny profile's whole graph, shared read-only by the modules that
need built stages; a module that writes into a store takes a private copy (``tiny_build.copy``).

Built once per test run: under pytest-xdist the workers share it, the first to ask builds it under a
file lock and the others wait for it, so no test depends on which module or worker came first."""

from __future__ import annotations

import fcntl
import json
import os
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _keep_bytecode_outside_the_tree() -> None:
    """Where the environment says PYTHONDONTWRITEBYTECODE, every process of the run (this one, the
    CLI runs and stage workers the tests start, xdist's workers) compiles the project's modules anew:
    0.2 s a CLI call and more a stage worker, over a thousand of them. Compile them once instead, as a
    user's Python does, into one folder outside the tree (PYTHONPYCACHEPREFIX; a pyc is checked
    against its source's mtime and size, so the folder is safe to keep between runs), so nothing is
    written into the checkout and no project folder changes under the code index."""
    if not os.environ.get("PYTHONDONTWRITEBYTECODE") or os.environ.get("PYTHONPYCACHEPREFIX"):
        return
    prefix = Path(tempfile.gettempdir()) / f"tubenerf-tests-pycache-{os.getuid()}"
    os.environ.pop("PYTHONDONTWRITEBYTECODE")
    os.environ["PYTHONPYCACHEPREFIX"] = str(prefix)
    sys.dont_write_bytecode, sys.pycache_prefix = False, str(prefix)


_keep_bytecode_outside_the_tree()
# The user's cache of parsed sources (flow/codedeps.py), for every process of the run and kept between
# runs (an entry is keyed by its file's content): in the temporary folder, not in the user's home.
os.environ.setdefault("TUBENERF_CACHE_DIR", str(Path(tempfile.gettempdir()) / f"tubenerf-tests-cache-{os.getuid()}"))


@dataclass(frozen=True)
class TinyBuild:
    store: Path
    """The shared store: read it, never write into it (copy it for that)."""
    ran: list[str]
    """The stages that ``run evaluate --profile tiny --json`` ran, from an empty store."""

    def copy(self, dest: Path) -> Path:
        """A private copy of the store at ``dest`` (the store reads a manifest's paths as its own, so the
        copy serves its own objects and logs)."""
        shutil.copytree(self.store, dest, ignore=shutil.ignore_patterns("staging", "locks"))
        return dest


@pytest.fixture(scope="session")
def tiny_build(tmp_path_factory) -> TinyBuild:
    """``run evaluate --profile tiny`` into an empty store, once for the whole run: every xdist worker
    finds the same one; a failed build is retried by the next one to ask, and fails it the same way.
    Its stages fan out in their own process (``--executor serial``: no key depends on the executor):
    the other xdist worker has the second core, and a pool's workers would each import torch and
    open the world again (44 of the build's 275 CPU seconds). The process pool runs end to end in
    the variants built on copies of it (the user's flight, both cameras) and in
    tests/test_integrity_tiny.py; Ray's, in test_ray_executor_builds_identical_artifacts.
    ``TUBENERF_TEST_TINY_BUILD=DIR`` keeps it in DIR for the next runs (while the code is unchanged)."""
    if os.environ.get("TUBENERF_TEST_TINY_BUILD"):
        folder = Path(os.environ["TUBENERF_TEST_TINY_BUILD"]).resolve()
    else:
        base = tmp_path_factory.getbasetemp()
        folder = (base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base) / "tiny-session"  # the run's, above each worker's
    folder.mkdir(parents=True, exist_ok=True)
    store, done = folder / "store", folder / "ran.json"
    with open(folder / "lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not done.exists():
            shutil.rmtree(store, ignore_errors=True)
            env = dict(os.environ, PYTHONPATH=str(REPO), TUBENERF_STORE=str(store))
            r = subprocess.run([sys.executable, "-m", "tubenerf_flow.cli", "run", "evaluate", "--profile", "tiny", "--json",
                                "--executor", "serial"],
                               capture_output=True, text=True, timeout=3600, cwd=REPO, env=env)
            assert r.returncode == 0, r.stderr[-3000:]
            done.write_text(json.dumps([json.loads(line)["stage"] for line in r.stdout.splitlines() if '"ran"' in line]))
    return TinyBuild(store, json.loads(done.read_text()))


def _cost(item: pytest.Item) -> float:
    """A reader's CPU seconds as its ``long`` marker gives them (``@pytest.mark.long(cpu_s=…)``), else 0."""
    mark = item.get_closest_marker("long")
    return float(mark.kwargs.get("cpu_s", 60)) if mark else 0.0


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """The order and the units of work of ``make test`` (``-n 2 --dist loadgroup``), for a short wall time:
    the first test that reads the tiny build runs first, so that one worker builds it while the other runs
    the tests that need no build; the other readers run last, each a unit of its own (readers that share
    a costly selection say so with their own ``xdist_group``), the ``long`` ones (half a minute or more
    each) before the others, the costliest first, each followed by a short one (a worker holds the unit
    after the one it runs: two long ones in a row went to one worker and ended the run with the other
    idle for 18 s);
    every other file is one unit, its module fixtures built once."""
    readers = [i for i in items if "tiny_build" in i.fixturenames]
    ids = {id(i) for i in readers}
    ranked = sorted(readers[1:], key=_cost, reverse=True)  # stable: file order among the short ones
    long, short = [i for i in ranked if _cost(i) > 0], [i for i in ranked if _cost(i) == 0]
    tail = []
    for item in long:  # a short one after each long one: the worker that takes a long unit queues a short one
        tail += [item, *short[:1]]
        short = short[1:]
    items[:] = readers[:1] + [i for i in items if id(i) not in ids] + tail + short
    for item in items:
        if id(item) not in ids and item.get_closest_marker("xdist_group") is None:
            item.add_marker(pytest.mark.xdist_group(item.path.relative_to(REPO).as_posix()))
