"""What the demonstration file's readers share: the contract's version, its error, its times and
its metadata record (``mcap_io`` reads the Foxglove JSON profile, ``ros2`` the ROS 2 one; both import
this module, and neither imports the other's)."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from tubenerf_flow.frames import INPUT_NAMES, STATE_NAMES
from tubenerf_flow.logs.demo_log import DemoLogValidationError

CONTRACT_VERSION = "1.1"
"""Major.minor of the file contract; a reader accepts any minor of its own major (1.0 files included)."""
CONTRACT_DOC = "README 'Bring your own flight'"
METADATA_NAME = "tubenerf"


class DemoLogError(Exception):
    """A demonstration MCAP that cannot be used: which file, which topic, what is wrong, what to do.

    ``topic`` is None where the problem is the whole file (truncated, corrupt, unreadable).
    """

    def __init__(self, path: str | os.PathLike, topic: str | None, problem: str, fix: str):
        self.path, self.topic, self.problem, self.fix = str(path), topic, problem, fix
        where = f"topic {topic}: " if topic else ""
        super().__init__(f"{self.path}: {where}{problem}: {fix}")


def time_ns(name: str, t_s: np.ndarray) -> np.ndarray:
    """Seconds (n,) -> integer nanoseconds (n,), refusing times that collide at 1 ns."""
    t_ns = np.rint(np.asarray(t_s, dtype=float) * 1e9).astype(np.int64)
    if np.any(np.diff(t_ns) <= 0):
        raise DemoLogValidationError(name, "has two times closer than 1 ns: MCAP stores integer nanoseconds")
    return t_ns


def time_s(t_ns: Iterable[int]) -> np.ndarray:
    """Integer nanoseconds (n,) -> seconds (n,) float64 (exact inverse of :func:`time_ns` on the ns grid)."""
    return np.asarray(list(t_ns), dtype=np.int64) / 1e9


def read_metadata(path: Path, metadata: dict[str, dict[str, str]]) -> dict[str, Any]:
    """``meta`` from the optional 'tubenerf' record of a file's ``metadata`` (record name -> its
    strings), after checking its version and layouts.

    Every key is optional; a record without ``contract_version`` is read as this reader's major.
    """
    md = metadata.get(METADATA_NAME)
    if md is None:
        return {}
    fix = f"write the '{METADATA_NAME}' metadata record as in {CONTRACT_DOC}, or leave it out"
    major = CONTRACT_VERSION.split(".")[0]
    version = md.get("contract_version", CONTRACT_VERSION)
    if version.split(".")[0] != major or not version.partition(".")[2].isdigit():
        raise DemoLogError(path, None, f"metadata '{METADATA_NAME}' has contract_version {version!r}, this reader reads "
                                       f"{major}.x (e.g. '{CONTRACT_VERSION}')", fix)
    for key, names in (("state_layout", STATE_NAMES), ("input_layout", INPUT_NAMES), ("o_bar_layout", STATE_NAMES)):
        if key in md and json_or_none(md[key]) != list(names):
            raise DemoLogError(path, None, f"metadata '{METADATA_NAME}' has {key} {md[key]}, expected {list(names)}",
                               "reorder the logged vectors to the layouts of tubenerf_flow.frames")
    meta = json_or_none(md.get("meta", "{}"))
    if not isinstance(meta, dict):
        raise DemoLogError(path, None, f"metadata '{METADATA_NAME}' key 'meta' is not a JSON object", fix)
    return meta


def json_or_none(s: str | bytes) -> Any:
    """The JSON value of ``s``, or None where it is not JSON."""
    try:
        return json.loads(s)
    except (json.JSONDecodeError, UnicodeDecodeError):
        return None
