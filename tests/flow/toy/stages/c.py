"""Toy stage c."""

from __future__ import annotations

import os
import time
from dataclasses import dataclass

from tubenerf_flow.flow import Artifact, Context, StageError


@dataclass(frozen=True)
class Params:
    n: int = 1
    """A number that changes the output."""
    sleep_s: float = 0.0
    """Seconds to sleep while running (for kill and concurrency tests)."""
    fail: str = ""
    """'bad' raises StageError, 'crash' raises RuntimeError, 'orphan' crashes leaving a child that
    keeps writing into the stage's TMPDIR (a pool worker that stopping the pool missed)."""

    def __post_init__(self):
        if self.n < 0:
            raise ValueError(f"n must be >= 0, got {self.n}")


def run(ctx: Context, params: Params, a: Artifact) -> None:
    from helpers.special import TAG
    from helpers.util import combine  # a project helper, imported inside the function

    if params.fail == "bad":
        raise StageError("toy input is bad: fix it")
    if params.fail == "crash":
        raise RuntimeError("toy bug")
    if params.fail == "orphan":
        _orphan()
        raise RuntimeError("toy bug, a child left behind")
    ups = [open(os.path.join(a.path, "out.txt")).read() for a in [a] if a is not None]
    for _ in ctx.progress(range(5), desc="steps"):
        time.sleep(params.sleep_s / 5)
    (ctx.out / "out.txt").write_text(combine(TAG * params.n, *ups))
    (ctx.out / "sub").mkdir()
    (ctx.out / "sub" / "pid.txt").write_text("")
    ctx.metrics["n"] = params.n
    ctx.metrics["runs_marker"] = str(time.time())


def _orphan() -> None:
    pid = os.fork()
    if pid == 0:  # the child (a pool worker's part): files in TMPDIR for up to 30 s, whatever removes them
        os.closerange(3, 1024)  # not the progress pipe: the runner sees the stage's end as it is
        try:
            folder = os.path.join(os.environ["TMPDIR"], "orphan")
            for i in range(30_000):
                try:
                    os.makedirs(folder, exist_ok=True)
                    with open(os.path.join(folder, str(i % 10)), "w"):
                        pass
                except OSError:
                    pass
                time.sleep(0.001)
        finally:
            os._exit(0)
    print(f"orphan {pid}", flush=True)  # into the stage log
    time.sleep(0.2)
