"""Toy stage i."""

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
    """'bad' raises StageError, 'crash' raises RuntimeError."""
    mode: str = "single"
    """Preset selector: 'double' sets e.n = 2."""

    def __post_init__(self):
        if self.n < 0:
            raise ValueError(f"n must be >= 0, got {self.n}")


def run(ctx: Context, params: Params, h: Artifact) -> None:
    from helpers.util import combine  # a project helper, imported inside the function

    if params.fail == "bad":
        raise StageError("toy input is bad: fix it")
    if params.fail == "crash":
        raise RuntimeError("toy bug")
    ups = [open(os.path.join(a.path, "out.txt")).read() for a in [h] if a is not None]
    for _ in ctx.progress(range(5), desc="steps"):
        time.sleep(params.sleep_s / 5)
    (ctx.out / "out.txt").write_text(combine("i" * params.n, *ups))
    (ctx.out / "sub").mkdir()
    (ctx.out / "sub" / "pid.txt").write_text("")
    ctx.metrics["n"] = params.n
    ctx.metrics["runs_marker"] = str(time.time())


def sweep_report(variants: list) -> str:
    """A sweep's variants side by side (the engine writes it to <store>/reports/)."""
    return "".join(f"{label}: {(a.path / 'out.txt').read_text()[:3]} n={a.metrics['n']}\n" for label, a in variants)
