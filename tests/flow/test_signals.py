"""Signals to the runner's pid alone (what timeout, systemd, Docker and CI cancels send), and pool
workers whose parent dies: nothing of the run stays behind, in the process table or the temp dir."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

HERE = Path(__file__).parent
REPO = HERE.parents[1]


def _descendants_when(pid: int, ready, timeout_s: float = 60.0) -> list[psutil.Process]:
    """The process tree below ``pid`` once ``ready(tree)`` holds."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        tree = psutil.Process(pid).children(recursive=True)
        if ready(tree):
            return tree
        time.sleep(0.05)
    raise AssertionError(f"process {pid} never reached the state the test waits for")


def _cmdline(proc: psutil.Process) -> str:
    try:
        return " ".join(proc.cmdline())
    except psutil.Error:  # it exited meanwhile
        return ""


def _has_worker(tree: list[psutil.Process]) -> bool:
    return any("tubenerf_flow.flow.worker" in _cmdline(c) for c in tree)


def _alive(procs: list[psutil.Process], within_s: float) -> list[str]:
    """Those of ``procs`` still running after ``within_s`` (zombies count as gone)."""
    _, alive = psutil.wait_procs(procs, timeout=within_s)
    out = []
    for p in alive:
        try:
            if p.status() != psutil.STATUS_ZOMBIE:
                out.append(f"{p.pid} {' '.join(p.cmdline())}")
        except psutil.NoSuchProcess:
            pass
    return out


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_signal_to_the_runner_alone_stops_the_run_within_5_s(toy, sig, code):
    p = toy.popen("run", "i", "--json", "-s", "a.sleep_s=60")
    tree = _descendants_when(p.pid, _has_worker)
    t0 = time.monotonic()
    os.kill(p.pid, sig)  # the pid alone, not its group: the stage process gets no signal from outside
    _, err = p.communicate(timeout=30)
    assert time.monotonic() - t0 < 5.0
    assert p.returncode == code, err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("interrupted"), err
    assert not _alive(tree, within_s=1.0)
    assert not list((toy.store / "staging").glob("*")), "the interrupted stage's staging folder stayed"
    assert toy.cli("verify").rc == 0
    r = toy.cli("run", "i", "--json")
    assert r.rc == 0 and "a" in r.ran(), r.stderr  # nothing of the interrupted stage was committed


def test_a_killed_run_leaves_nothing_in_the_temp_dir(toy, tmp_path):
    """The runner's spec folder and the stage's TMPDIR live in the store: a SIGKILL to the whole
    group (nobody can clean up) leaves the system temp directory as it was."""
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    env = dict(os.environ, PYTHONPATH=str(REPO), TMPDIR=str(tmp))
    p = subprocess.Popen(toy.cmd("run", "a", "--json", "-s", "a.sleep_s=60"), env=env, start_new_session=True,
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    tree = _descendants_when(p.pid, _has_worker)
    worker = next(c for c in tree if "tubenerf_flow.flow.worker" in _cmdline(c))
    assert worker.environ()["TMPDIR"].startswith(str(toy.store / "staging"))
    os.killpg(p.pid, signal.SIGKILL)
    p.wait()
    assert not _alive(tree, within_s=5.0)
    assert list(tmp.iterdir()) == []


def test_what_a_crashed_stage_leaves_running_is_stopped_and_its_folders_removed(toy):
    """A stage that fails while a process it started still works in its TMPDIR (a pool worker the
    fork server was still starting when the pool was stopped): the stage stops it before its TMPDIR
    goes, so nothing keeps running and nothing stays in staging/."""
    r = toy.cli("run", "c", "-s", "c.fail=orphan", "--json")
    assert r.rc == 1, r.stderr
    log = Path(r.stderr.split("log: ", 1)[1].split()[0]).read_text()
    child = int(log.split("orphan ", 1)[1].split()[0])
    assert not _alive([psutil.Process(child)] if psutil.pid_exists(child) else [], within_s=1.0)
    assert not list((toy.store / "staging").glob("*"))


def _pool(seconds: float) -> tuple[subprocess.Popen, list[psutil.Process]]:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    p = subprocess.Popen([sys.executable, str(HERE / "pool_script.py"), str(seconds)], env=env,
                         stdout=subprocess.PIPE, text=True, start_new_session=True)
    started = set()
    for line in p.stdout:  # both pool workers run a task
        started.add(line.strip())
        if len(started) == 2:
            break
    return p, psutil.Process(p.pid).children(recursive=True)


def test_sigterm_to_a_fanning_out_stage_stops_its_pool_at_once():
    p, tree = _pool(60.0)
    assert len(tree) >= 2  # the pool's workers (and multiprocessing's resource tracker)
    t0 = time.monotonic()
    p.terminate()
    out, _ = p.communicate(timeout=20)
    assert "interrupted" in out and p.returncode == 130
    assert time.monotonic() - t0 < 5.0  # the tasks had 60 s left: the pool was not waited for
    assert not _alive(tree, within_s=2.0)


def test_pool_workers_die_with_their_parent():
    """SIGKILL to the process that owns the pool (a stage killed outright): nobody shuts the pool
    down, and its workers and the resource tracker still go."""
    p, tree = _pool(60.0)
    p.kill()
    p.wait()
    assert not _alive(tree, within_s=5.0)
