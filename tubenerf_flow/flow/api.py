"""What a stage sees: the read-only upstream :class:`Artifact` and its :class:`Context`.

A stage module ``stages/<name>.py`` holds::

    VERSIONS = ("torch",)          # libraries whose version changes the result

    @dataclass(frozen=True)
    class Params:
        steps: int = 100
        \"\"\"Optimizer steps.\"\"\"

    def run(ctx: Context, params: Params, demo: Artifact) -> None:
        ...                         # write files under ctx.out, fill ctx.metrics

Parameter names other than ``ctx`` and ``params`` are the upstream stages it reads.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator


class StageError(Exception):
    """A stage failed for a reason the user can fix (bad input data, not a bug).

    The CLI prints the message, without a traceback, and exits 2.
    """


class QualityError(Exception):
    """A stage ran but its output is below a quality floor (a parameter): nothing is stored.

    The CLI prints the message (the figure, the floor, the parameter), without a traceback, and exits 1.
    """


@dataclass(frozen=True)
class Artifact:
    """A finished upstream output: a read-only folder plus its manifest."""

    stage: str
    path: Path
    digest: str
    params: dict = field(default_factory=dict)
    metrics: dict = field(default_factory=dict)

    def json(self, name: str) -> Any:
        return json.loads((self.path / name).read_text())


class Progress:
    """Inner-loop progress that the runner shows (epochs, frames, rollouts)."""

    def __init__(self, emit: Callable[[dict], None], stage: str):
        self._emit, self._stage = emit, stage

    def __call__(self, it: Iterable | None = None, total: int | None = None, desc: str = "") -> Iterator:
        if total is None and it is not None and hasattr(it, "__len__"):
            total = len(it)  # type: ignore[arg-type]
        self._emit({"event": "task", "stage": self._stage, "desc": desc, "total": total, "done": 0})
        done = 0
        for item in it if it is not None else range(total or 0):
            yield item
            done += 1
            self._emit({"event": "task", "stage": self._stage, "desc": desc, "total": total, "done": done})


@dataclass
class Context:
    """Handed to a stage: where to write, what to report, how to fan out."""

    stage: str
    out: Path
    device: str = "cpu"
    executor: Any = None
    metrics: dict = field(default_factory=dict)
    emit: Callable[[dict], None] = lambda event: None
    log: Any = None
    """A logging.Logger whose records go to the stage log."""

    def progress(self, it: Iterable | None = None, total: int | None = None, desc: str = "") -> Iterator:
        return Progress(self.emit, self.stage)(it, total, desc)

    def write_json(self, name: str, obj: Any) -> Path:
        path = self.out / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(obj, indent=1, sort_keys=True, default=_jsonable))
        return path


def _jsonable(o: Any) -> Any:
    try:
        import numpy as np

        if isinstance(o, np.ndarray):
            return o.tolist()
        if isinstance(o, np.generic):
            return o.item()
    except ImportError:  # pragma: no cover
        pass
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serializable: {type(o).__name__}")


class InputFile(str):
    """A Params field type naming an external input file (e.g. a user's MCAP).

    The engine hashes the file into the stage key, remembered by (inode, size, mtime);
    an empty string means "no file".
    """
