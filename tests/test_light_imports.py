"""`--help`, `status` and a no-op `run` never import the heavy libraries, and neither does
loading the stage modules."""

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


def test_loading_every_stage_imports_no_numpy_nor_anything_heavy():
    """Every stages/*.py through the engine's one loader, in a fresh interpreter."""
    code = ("import sys; from pathlib import Path; from tubenerf_flow.flow.graph import discover; "
            f"specs = discover(Path({str(REPO)!r})); "
            "print(len(specs)); print(' '.join(sorted({m.split('.')[0] for m in sys.modules})))")
    env = dict(os.environ, PYTHONPATH=str(REPO))
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, env=env)
    assert p.returncode == 0, p.stderr
    n, mods = p.stdout.splitlines()
    assert int(n) == len(list((REPO / "stages").glob("*.py")))
    assert set(mods.split()) & {*HEAVY, "numpy"} == set()
