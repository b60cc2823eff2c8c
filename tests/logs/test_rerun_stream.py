"""``run --rerun``: each stage that runs is streamed, through its ``view``, to a listening Rerun
viewer (here the real ``rerun`` binary saving what it receives); no viewer costs a warning only."""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
TOY = REPO / "tests" / "flow" / "toy"
VIEW = '''

def view(rec, artifact):
    import rerun as rr

    rec.log(f"{artifact.stage}/out", rr.TextDocument((artifact.path / "out.txt").read_text()))
    return []
'''


def _toy(tmp_path: Path) -> Path:
    root = tmp_path / "proj"
    shutil.copytree(TOY, root, ignore=shutil.ignore_patterns("__pycache__"))
    for stage in ("a", "c"):
        with open(root / "stages" / f"{stage}.py", "a") as f:
            f.write(VIEW)
    return root


def _run(root: Path, store: Path, *args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.run([sys.executable, "-m", "tubenerf_flow.cli", "run", *args, "--json", "--project", str(root),
                           "--store", str(store)], capture_output=True, text=True, env=env, timeout=300)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_listening(port: int, proc: subprocess.Popen, timeout_s: float = 60) -> None:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
            return
        except OSError:
            time.sleep(0.2)
    raise AssertionError(f"the rerun viewer did not listen on {port}")


@pytest.mark.filterwarnings("ignore:RRD file has no footer")  # what `rerun --save` writes
def test_run_rerun_streams_each_stage_that_runs_to_the_viewer(tmp_path):
    from rerun.chunk import RrdReader

    root, port, rrd = _toy(tmp_path), _free_port(), tmp_path / "received.rrd"
    viewer = shutil.which("rerun") or str(Path(sys.executable).parent / "rerun")
    proc = subprocess.Popen([viewer, "--port", str(port), "--save", str(rrd)], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True, start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))  # a background job ignores SIGINT
    try:
        _wait_listening(port, proc)
        r = _run(root, tmp_path / "store", "c", "--rerun", f"rerun+http://127.0.0.1:{port}/proxy")
        assert r.returncode == 0, r.stderr
        assert {json.loads(line)["stage"] for line in r.stdout.splitlines()} == {"a", "c"}
    finally:
        os.killpg(proc.pid, signal.SIGINT)
        proc.wait(timeout=30)
    texts: dict[str, int] = {}
    for chunk in RrdReader(rrd).stream():
        texts[str(chunk.entity_path)] = texts.get(str(chunk.entity_path), 0) + chunk.num_rows
    assert texts.get("/a/out") == 1 and texts.get("/c/out") == 1, texts


def test_run_rerun_without_a_viewer_warns_and_stores_the_stage(tmp_path):
    root, store = _toy(tmp_path), tmp_path / "store"
    t0 = time.monotonic()
    r = _run(root, store, "a", "--rerun", f"rerun+http://127.0.0.1:{_free_port()}/proxy")
    assert r.returncode == 0, r.stderr
    assert time.monotonic() - t0 < 60
    logs = list((store / "logs" / "a").glob("*.log"))
    assert len(logs) == 1 and "no Rerun viewer listening at rerun+http://127.0.0.1:" in logs[0].read_text()
