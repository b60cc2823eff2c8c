"""Interrupts, kills and quality floors on the real stages (tiny profile, a temp store, a private
TMPDIR so other processes cannot interfere): a signal to the runner's pid alone stops the whole run
within 5 s; a SIGKILL leaves no process and nothing outside the store; a stage below its floor
fails with one line that names the figure, the floor and the parameter."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

REPO = Path(__file__).resolve().parents[1]
WORKER = "tubenerf_flow.flow.worker"
pytestmark = pytest.mark.slow


class Tiny:
    def __init__(self, store: Path, tmp: Path):
        self.store, self.tmp = store, tmp
        self.env = dict(os.environ, PYTHONPATH=str(REPO), TUBENERF_STORE=str(store), TMPDIR=str(tmp))

    def cmd(self, *args: str) -> list[str]:
        return [sys.executable, "-m", "tubenerf_flow.cli", *args, "--profile", "tiny"]

    def cli(self, *args: str, timeout: float = 1500) -> subprocess.CompletedProcess:
        return subprocess.run(self.cmd(*args), capture_output=True, text=True, timeout=timeout, cwd=REPO, env=self.env)

    def popen(self, *args: str) -> subprocess.Popen:
        """The runner in its own session (a signal to its pid reaches it alone), SIGINT at its default."""
        return subprocess.Popen(self.cmd(*args), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                                cwd=REPO, env=self.env, start_new_session=True,
                                preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))


@pytest.fixture(scope="module")
def tiny(tiny_build, tmp_path_factory) -> Tiny:
    """A copy of the session's tiny build (tests/conftest.py), what the tests change, fresh up to randomize."""
    t = Tiny(tiny_build.copy(tmp_path_factory.mktemp("tiny") / "store"), tmp_path_factory.mktemp("systmp"))
    r = t.cli("run", "randomize", "--json")
    assert r.returncode == 0 and '"ran"' not in r.stdout, r.stdout + r.stderr[-3000:]  # the copy is fresh as it is
    return t


def _mid_stage(p: subprocess.Popen, stage: str, timeout_s: float = 300) -> list[psutil.Process]:
    """Wait until ``stage`` is well under way below runner ``p``; return the process tree then:
    render once its pool's workers run, demo and nerf 3 s after their stage process started."""
    deadline = time.monotonic() + timeout_s
    started = None
    while time.monotonic() < deadline:
        assert p.poll() is None, p.stderr.read()
        tree = psutil.Process(p.pid).children(recursive=True)
        cmds = [_cmdline(c) for c in tree]
        if any(WORKER in c for c in cmds):
            started = started or time.monotonic()
            # spawned workers, or a fork server and its forks (whose preload list names resource_tracker too)
            pool = [c for c in cmds if "multiprocessing" in c and "resource_tracker import main" not in c]
            if (stage == "render" and len(pool) >= 2) or (stage != "render" and time.monotonic() - started > 3):
                return psutil.Process(p.pid).children(recursive=True)
        time.sleep(0.05)
    raise AssertionError(f"{stage} never got under way")


def _cmdline(proc: psutil.Process) -> str:
    try:
        return " ".join(proc.cmdline())
    except psutil.Error:  # it exited meanwhile
        return ""


def _staged(tiny: Tiny) -> list[str]:
    """What is in the store's staging area (a copied store has none until its first build)."""
    folder = tiny.store / "staging"
    return sorted(os.listdir(folder)) if folder.is_dir() else []


def _left(procs: list[psutil.Process], within_s: float) -> list[str]:
    _, alive = psutil.wait_procs(procs, timeout=within_s)
    out = []
    for q in alive:
        try:
            if q.status() != psutil.STATUS_ZOMBIE:
                out.append(f"{q.pid} {' '.join(q.cmdline())}")
        except psutil.NoSuchProcess:
            pass
    return out


@pytest.mark.parametrize("stage", ["demo", "nerf", "render"])
@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_signal_to_the_runner_pid_alone_stops_the_whole_run(tiny, stage, sig, code):
    before, staged = sorted(os.listdir(tiny.tmp)), _staged(tiny)  # a SIGKILL test before may have left its own
    p = tiny.popen("run", stage, "--force", stage, "--json")  # events on stdout: stderr holds only the message
    tree = _mid_stage(p, stage)
    t0 = time.monotonic()
    os.kill(p.pid, sig)
    _, err = p.communicate(timeout=60)
    assert time.monotonic() - t0 < 5.0, err
    assert p.returncode == code, err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("interrupted"), err
    assert not _left(tree, within_s=1.0)  # the stage process, its pool and the resource tracker
    assert sorted(os.listdir(tiny.tmp)) == before
    assert _staged(tiny) == staged  # this run dropped its staging and scratch folders
    assert tiny.cli("status", stage, "--json").returncode == 0


def test_a_sigkill_to_the_runner_alone_during_render_leaves_no_pool_worker(tiny):
    p = tiny.popen("run", "render", "--force", "render")
    tree = _mid_stage(p, "render")
    p.kill()
    p.wait()
    assert not _left(tree, within_s=15.0)  # orphaned: the stage stops itself, its pool dies with it


@pytest.mark.parametrize("stage", ["demo", "nerf", "render"])
def test_a_killed_stage_leaves_nothing_outside_the_store(tiny, stage):
    """SIGKILL to the whole run (nobody can clean up): the spec folder and any
    other temporary files were inside the store's staging area."""
    before = sorted(os.listdir(tiny.tmp))
    p = tiny.popen("run", stage, "--force", stage, "--json")  # events on stdout: stderr holds only the message
    tree = _mid_stage(p, stage)
    os.killpg(p.pid, signal.SIGKILL)
    p.wait()
    assert not _left(tree, within_s=5.0)
    assert sorted(os.listdir(tiny.tmp)) == before
    r = tiny.cli("run", stage, "--json")  # the store is consistent: the next run has the stage as it was
    assert r.returncode == 0 and json.loads(r.stdout.splitlines()[-1])["status"] == "cached", r.stderr


def test_nerf_reports_the_work_that_ran(tiny):
    m = json.loads(tiny.cli("show", "nerf", "--json").stdout)["metrics"]
    assert m["steps_per_level"] == [200] and m["steps"] == 200 and m["levels_reached"] == 1
    assert m["voxel_m_reached"] == 0.256 and m["load_dependent"] is False
    assert m["psnr_holdout_db"] >= 12.0  # the tiny profile's floor (nerf.min_psnr_db)


@pytest.mark.parametrize("overrides, names", [
    (["align.max_ate_m=0.00001"], ["align.max_ate_m = 1e-05", "from the estimator"]),
    (["train.max_val_loss_ratio=0.001", "train.max_epochs=1"], ["train.max_val_loss_ratio = 0.001", "validation loss"]),
])
def test_a_stage_below_its_quality_floor_fails_with_one_line(tiny, overrides, names):
    stage = overrides[0].split(".")[0]
    sel = [a for o in overrides for a in ("-s", o)]
    r = tiny.cli("run", stage, *sel)
    assert r.returncode == 1, r.stderr[-2000:]
    assert "Traceback" not in r.stderr
    errors = [line for line in r.stderr.splitlines() if line.startswith("error:")]  # beside the stage lines
    assert len(errors) == 1 and errors[0].startswith(f"error: stage {stage} failed: {stage}:"), r.stderr
    assert all(n in errors[0] for n in names), r.stderr
    status = json.loads(tiny.cli("status", stage, "--json", *sel).stdout.splitlines()[-1])
    assert status["state"] != "fresh"  # nothing was stored for the failing key
