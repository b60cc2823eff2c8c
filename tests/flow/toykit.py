"""The engine tests' helpers (a copy of the 9-stage toy project and a CLI runner), importable as
``toykit`` from the tests of this folder; the fixtures that use them are in conftest.py."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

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


def refused(r: Result, *words: str) -> str:
    """Exit 2, one line on stderr, no traceback; the line holds ``words``."""
    lines = [line for line in r.stderr.splitlines() if line.strip()]
    assert r.rc == 2 and len(lines) == 1 and "Traceback" not in r.stderr, (r.rc, r.stderr)
    for w in words:
        assert w in lines[0], (w, lines[0])
    return lines[0]


def copy_toy(src: Toy, dest: Path) -> Toy:
    """A copy of a built toy project and store (times kept, so the copy is fresh as it is)."""
    shutil.copytree(src.root, dest / "proj", symlinks=True)
    shutil.copytree(src.store, dest / "store", symlinks=True)
    return Toy(dest / "proj", dest / "store")


def listing(path: Path) -> list:
    """Everything under ``path`` with size, mtime and mode: equal before and after = untouched."""
    if not (path.exists() or path.is_symlink()):
        return ["absent"]
    out = []
    for p in [path, *sorted(path.rglob("*"))] if path.is_dir() else [path]:
        st = p.lstat()
        out.append((p.relative_to(path).as_posix() if p != path else ".", st.st_size if p.is_file() else 0,
                    st.st_mtime_ns, st.st_mode))
    return out
