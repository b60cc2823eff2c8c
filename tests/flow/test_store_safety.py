"""Crash safety, concurrency and corruption, with real processes and real signals."""

from __future__ import annotations

import json
import os
import random
import signal
import time
from pathlib import Path

ALL = set("abcdefghi")


def test_sigkill_at_random_moments_leaves_a_consistent_store(toy):
    rng = random.Random(7)
    slow = ["-s", "d.sleep_s=0.3", "-s", "g.sleep_s=0.3"]
    for _ in range(20):
        p = toy.popen("run", "i", "--json", *slow)
        time.sleep(rng.uniform(0.05, 1.2))
        os.killpg(p.pid, signal.SIGKILL)  # the runner and its stage process, mid-flight
        p.wait()
        v = toy.cli("verify")
        before_any_write = not (toy.store / "tubenerf-store.json").exists()  # killed before the store was made
        assert v.rc == 0 or (before_any_write and v.rc == 2 and "there is no store there" in v.stderr), v.stdout + v.stderr
    r = toy.cli("run", "i", "--json", *slow)
    assert r.rc == 0, r.stderr
    assert toy.output("i", *slow).startswith("i+h+f+e+d+b+a")
    assert toy.cli("run", "i", "--json", *slow).ran() == set()


def test_two_concurrent_runs_build_each_artifact_once(toy):
    slow = ["-s", "b.sleep_s=0.5", "-s", "e.sleep_s=0.5"]
    p1 = toy.popen("run", "i", "--json", *slow)
    p2 = toy.popen("run", "i", "--json", *slow)
    outs = [p.communicate(timeout=120) for p in (p1, p2)]
    assert p1.returncode == 0 and p2.returncode == 0, outs
    ran = [json.loads(line)["stage"] for out, _ in outs for line in out.splitlines()
           if json.loads(line)["status"] == "ran"]
    assert sorted(ran) == sorted(ALL)  # each stage built exactly once across both runs


def test_a_dead_lock_holder_does_not_block(toy):
    p = toy.popen("run", "a", "--json", "-s", "a.sleep_s=5")
    time.sleep(1.0)
    os.killpg(p.pid, signal.SIGKILL)
    p.wait()
    t0 = time.time()
    r = toy.cli("run", "a", "--json", "-s", "a.sleep_s=5")
    assert r.rc == 0 and time.time() - t0 < 30


def test_corrupted_output_is_caught_by_verify_and_rebuilt_by_run(toy):
    toy.cli("run", "i", "--json")
    m = json.loads(toy.cli("show", "e", "--json").stdout)
    f = Path(m["output_path"]) / "out.txt"
    f.chmod(0o644)
    f.write_text("garbage")
    v = toy.cli("verify")
    assert v.rc == 1 and "corrupted: e" in v.stdout and "1 corrupted" in v.stdout
    st = toy.cli("status", "--json").events
    assert {e["stage"]: e["state"] for e in st}["e"] == "stale"
    r = toy.cli("run", "i", "--json")
    assert r.ran() == {"e"}  # same bytes again: early cutoff spares f..i
    assert toy.cli("verify").rc == 0
    assert toy.output("e").startswith("e+d")


def test_interrupt_leaves_store_consistent(toy):
    p = toy.popen("run", "i", "--json", "-s", "c.sleep_s=3")
    for line in p.stdout:  # interrupt while c sleeps: after b's event, however loaded the machine is
        if '"stage": "b"' in line:
            break
    time.sleep(0.5)
    os.killpg(p.pid, signal.SIGINT)
    _, err = p.communicate(timeout=30)
    assert p.returncode == 130, err
    assert "interrupted" in err and "Traceback" not in err
    assert toy.cli("verify").rc == 0
    assert toy.cli("run", "i", "--json").rc == 0


def test_a_stage_process_stops_when_its_runner_is_killed_alone(toy):
    """SIGKILL to the runner only (a supervisor killing one pid): its stage process, which nobody
    would commit, stops within seconds instead of running on; the next run builds the stage."""
    p = toy.popen("run", "a", "--json", "-s", "a.sleep_s=60")
    for _ in range(200):  # the runner starts stage processes from its threads
        stage_pids = [int(c) for t in Path(f"/proc/{p.pid}/task").iterdir() for c in (t / "children").read_text().split()]
        if stage_pids:
            break
        time.sleep(0.05)
    assert stage_pids, "the runner started no stage process"
    p.kill()
    p.wait()
    left = [(pid, Path(f"/proc/{pid}/cmdline").read_text()) for pid in stage_pids if not _gone(pid, within_s=15)]
    assert not left, left
    r = toy.cli("run", "a", "--json")
    assert r.rc == 0 and r.ran() == {"a"}, r.stderr


def _gone(pid: int, within_s: float) -> bool:
    """The process has exited (a zombie nobody reaped counts as exited)."""
    deadline = time.time() + within_s
    while time.time() < deadline:
        try:
            state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except (FileNotFoundError, ProcessLookupError):
            return True
        if state in ("Z", "X"):
            return True
        time.sleep(0.1)
    return False


def test_a_moved_store_reads_its_own_objects(complete, tmp_path):
    """A store moved (or copied) elsewhere serves its artifacts from where it is now, never from the
    folder it was built in: the manifests' paths are the store's, not the ones written at build time."""
    old = complete.store
    moved = complete.store.with_name("moved")
    old.rename(moved)
    complete.store = moved
    r = complete.cli("run", "i", "--json")
    assert r.rc == 0 and r.ran() == set(), r.stderr
    m = json.loads(complete.cli("show", "i", "--json").stdout)
    assert Path(m["output_path"]).parent == moved / "objects" and Path(m["output_path"]).is_dir()
    assert Path(m["log_path"]).parent == moved / "logs" / "i"
    assert not old.exists()
