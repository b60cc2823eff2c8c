"""One hashing module, one primitive: every key and digest is ``hash_struct`` over a
canonical JSON encoding (sorted keys, no whitespace, floats by ``repr``).

Tests pin exact digests, so a change of format is always deliberate.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from pathlib import Path
from typing import Any

_CHUNK = 1 << 20


def canonical(obj: Any) -> bytes:
    """The canonical encoding ``hash_struct`` hashes. Rejects NaN and non-JSON types."""
    return json.dumps(_norm(obj), sort_keys=True, separators=(",", ":"), ensure_ascii=False,
                      allow_nan=False).encode()


def _norm(obj: Any) -> Any:
    t = type(obj)
    if t is str or t is int or t is bool or obj is None:  # most of a key: digests and plain params
        return obj
    if isinstance(obj, dict):
        return {str(k): _norm(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_norm(v) for v in obj]
    if isinstance(obj, float):
        if not math.isfinite(obj):
            raise ValueError(f"cannot hash non-finite float {obj!r}")
        return {"f": repr(obj)}  # keeps 1.0 and 1 distinct, and is exact
    if isinstance(obj, (bool, int, str)):
        return obj
    raise TypeError(f"cannot hash {type(obj).__name__}: {obj!r}")


def hash_struct(obj: Any) -> str:
    """sha256 hex digest of the canonical encoding of a JSON-like structure."""
    return hashlib.sha256(canonical(obj)).hexdigest()


def hash_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def hash_file(path: str | os.PathLike) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(_CHUNK):
            h.update(chunk)
    return h.hexdigest()


def list_tree(root: Path) -> list[tuple[str, int, int]]:
    """Files under ``root`` as sorted (relative posix path, size, mtime_ns)."""
    out = []
    base = os.fspath(root)
    cut = len(os.path.join(base, ""))
    for dirpath, dirnames, filenames in os.walk(base):
        dirnames.sort()
        for name in filenames:
            path = os.path.join(dirpath, name)
            st = os.stat(path)
            out.append((path[cut:].replace(os.sep, "/"), st.st_size, st.st_mtime_ns))
    out.sort()
    return out


def hash_tree(root: Path) -> str:
    """Digest of a folder: names, sizes and contents of every file (not times)."""
    entries = [[rel, size, hash_file(root / rel)] for rel, size, _ in list_tree(root)]
    return hash_struct(["tree/1", entries])
