"""A flight is judged before anything runs (issue 35): ``-s demo.source=`` naming what is not a flight
is refused before the first stage, with the line ``inspect`` gives; ``inspect`` and a run judge with
the same selection's limits, so a user who checks first is never told yes, then no."""

from __future__ import annotations

import json
import os
from dataclasses import replace
from pathlib import Path

import pytest

from .foreign import write_foreign
from .synthetic import make_log
from .test_demo_stage import REPO, cli


def _one_error(r) -> str:
    lines = [line for line in r.stderr.splitlines() if line.strip()]
    assert r.returncode == 2 and len(lines) == 1 and "Traceback" not in r.stderr, (r.returncode, r.stderr)
    return lines[0]


@pytest.mark.parametrize("kind, words", [
    ("a README", "is not an MCAP file (it starts with b'# tubene'"),
    ("an empty file", "is empty (0 bytes)"),
    ("a folder", "a folder, not a file"),
    ("a FIFO", "a FIFO, not a file"),
    ("a link to nothing", "a link to"),
])
def test_what_is_not_a_flight_is_refused_before_any_stage_runs(tmp_path: Path, kind, words) -> None:
    store, path = tmp_path / "store", tmp_path / "flight.mcap"
    if kind == "a README":
        path.write_bytes((REPO / "README.md").read_bytes())
    elif kind == "an empty file":
        path.write_bytes(b"")
    elif kind == "a folder":
        path.mkdir()
    elif kind == "a FIFO":
        os.mkfifo(path)  # opening it would block for ever
    else:
        path.symlink_to(tmp_path / "gone.mcap")
    line = _one_error(cli(store, "run", "demo", "--profile", "tiny", "-s", f"demo.source={path}", timeout=60))
    assert "demo.source" in line and words in line and str(path) in line, line
    assert not store.exists()  # not even the tube stage ran: no store, no log
    if kind == "a README":  # inspect says the same, in the same words
        r = cli(store, "inspect", str(path), "--json", timeout=60)
        assert r.returncode == 2 and json.loads(r.stdout)["problems"][0]["problem"] in line


def test_inspect_and_a_run_give_one_verdict_with_the_same_limits(tmp_path: Path) -> None:
    """Nine images: below the demo stage's min_images (10), so inspect refuses it as a run would, with
    the same words; with -s demo.min_images=9 both accept it."""
    store, log = tmp_path / "store", make_log()
    nine = write_foreign(tmp_path / "nine.mcap", replace(log, image_t_s=log.image_t_s[:9], images_jpeg=log.images_jpeg[:9]))
    ins = cli(store, "inspect", str(nine), "--profile", "tiny", "--json")
    assert ins.returncode == 2, ins.stdout + ins.stderr
    problem = json.loads(ins.stdout)["problems"][0]
    assert "9 images" in problem["problem"] and "min_images" in problem["fix"]
    line = _one_error(cli(store, "run", "demo", "--profile", "tiny", "-s", f"demo.source={nine}"))
    assert f"{problem['problem']}: {problem['fix']}" in line, line
    assert not store.exists()
    ok = cli(store, "inspect", str(nine), "--profile", "tiny", "-s", "demo.min_images=9", "--json")
    assert ok.returncode == 0 and json.loads(ok.stdout)["usable"], ok.stdout
    dry = cli(store, "run", "demo", "--profile", "tiny", "-s", f"demo.source={nine}", "--dry-run")
    assert _one_error(dry) == line  # a dry run judges it too
