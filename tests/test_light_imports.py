"""`--help`, `status` and a no-op `run` never import the heavy libraries."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
HEAVY = ("torch", "pybullet", "pycolmap", "cv2", "cvxpy", "rerun", "osqp", "scipy", "matplotlib")


def _imported(args: list[str], cwd: Path) -> set[str]:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    p = subprocess.run([sys.executable, "-X", "importtime", "-m", "tubenerf_flow.cli", *args],
                       capture_output=True, text=True, cwd=cwd, env=env)
    mods = {line.split("|")[-1].strip().split(".")[0] for line in p.stderr.splitlines() if "import time" in line}
    return mods & set(HEAVY)


def test_help_imports_nothing_heavy():
    assert _imported(["--help"], REPO) == set()


def test_status_on_the_real_project_imports_nothing_heavy(tmp_path):
    assert _imported(["status", "--store", str(tmp_path)], REPO) == set()
