"""Fixtures for the engine tests: a copy of the 9-stage toy project and a CLI runner."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

TOY = Path(__file__).parent / "toy"
REPO = Path(__file__).resolve().parents[2]


@dataclass
class Result:
    rc: int
    stdout: str
    stderr: str

    @property
    def events(self) -> list[dict]:
        return [json.loads(line) for line in self.stdout.splitlines() if line.startswith("{")]

    def statuses(self) -> dict[str, str]:
        return {e["stage"]: e.get("status", e.get("state")) for e in self.events}

    def ran(self) -> set[str]:
        return {s for s, st in self.statuses().items() if st == "ran"}


@dataclass
class Toy:
    root: Path
    store: Path

    def cmd(self, *args: str) -> list[str]:
        return [sys.executable, "-m", "tubenerf_flow.cli", *args, "--project", str(self.root), "--store", str(self.store)]

    def cli(self, *args: str, timeout: float = 120) -> Result:
        env = dict(os.environ, PYTHONPATH=str(REPO))
        p = subprocess.run(self.cmd(*args), capture_output=True, text=True, timeout=timeout, env=env)
        return Result(p.returncode, p.stdout, p.stderr)

    def popen(self, *args: str) -> subprocess.Popen:
        """Start the CLI in its own process group, with SIGINT at its default: a shell's
        background job (``cmd &``) inherits SIGINT ignored, and Python then never raises
        KeyboardInterrupt, which the interrupt tests send."""
        env = dict(os.environ, PYTHONPATH=str(REPO))
        return subprocess.Popen(self.cmd(*args), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                env=env, start_new_session=True,
                                preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))

    def output(self, stage: str, *sel: str) -> str:
        m = json.loads(self.cli("show", stage, "--json", *sel).stdout)
        return (Path(m["output_path"]) / "out.txt").read_text()


@pytest.fixture
def toy(tmp_path: Path) -> Toy:
    root = tmp_path / "proj"
    shutil.copytree(TOY, root, ignore=shutil.ignore_patterns("__pycache__"))
    return Toy(root, tmp_path / "store")
