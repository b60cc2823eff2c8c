"""The local store: content-addressed outputs, manifests keyed by stage key, per-key locks.

Layout under the store root::

    objects/<digest>/...          finished outputs, read-only, named by their content digest
    manifests/<stage>/<key>.json  one per built key, written last (fsync + rename)
    refs/<scope>/<stage>.json     keys recently built under a profile/variant (for status and gc)
    locks/<key>.lock              flock()ed while a key builds; the kernel frees it if the holder dies
    staging/<key>.<pid>.<n>/      where a stage writes; renamed into objects/ when done
    logs/<stage>/<key>.log        the stage's captured stdout, stderr and logging
    corrupt/                      outputs that failed verification, kept for inspection

A crash at any point leaves either a staging folder (ignored, cleaned by ``gc``), an
object no manifest names yet (reused when the same bytes are built again), or a complete
artifact. Nothing is written in place.
"""

from __future__ import annotations

import contextlib
import fcntl
import itertools
import json
import os
import shutil
import stat
import time
from pathlib import Path
from typing import Iterator

from tubenerf_flow.flow.hashing import hash_file, hash_tree, list_tree

_counter = itertools.count()


def atomic_write_text(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` so that readers see the old file or the whole new one."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{next(_counter)}.tmp")
    with open(tmp, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    _fsync_dir(path.parent)


def atomic_write_json(path: Path, obj) -> None:
    atomic_write_text(path, json.dumps(obj, indent=1, sort_keys=True))


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _read_json(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return None


class LocalStore:
    """Key -> manifest and digest -> folder, on a local file system."""

    def __init__(self, root: Path):
        self.root = root

    # --- manifests ------------------------------------------------------------------------
    def manifest_path(self, stage: str, key: str) -> Path:
        return self.root / "manifests" / stage / f"{key}.json"

    def manifest(self, stage: str, key: str) -> dict | None:
        return _read_json(self.manifest_path(stage, key))

    def put_manifest(self, m: dict) -> None:
        atomic_write_json(self.manifest_path(m["stage"], m["key"]), m)

    def drop_manifest(self, stage: str, key: str) -> None:
        with contextlib.suppress(FileNotFoundError):
            self.manifest_path(stage, key).unlink()

    def manifests(self) -> Iterator[dict]:
        for p in sorted((self.root / "manifests").glob("*/*.json")):
            m = _read_json(p)
            if m is not None:
                yield m

    # --- objects --------------------------------------------------------------------------
    def object_path(self, digest: str) -> Path:
        return self.root / "objects" / digest

    def new_staging(self, key: str) -> Path:
        path = self.root / "staging" / f"{key[:16]}.{os.getpid()}.{next(_counter)}"
        path.mkdir(parents=True)
        return path

    def commit(self, staging: Path) -> tuple[str, Path, list]:
        """Hash a finished staging folder and move it into the object store."""
        for rel, _, _ in list_tree(staging):
            p = staging / rel
            with open(p, "rb") as f:
                os.fsync(f.fileno())
            p.chmod(stat.S_IRUSR | stat.S_IRGRP | stat.S_IROTH)
        digest = hash_tree(staging)
        dest = self.object_path(digest)
        dest.parent.mkdir(parents=True, exist_ok=True)
        if dest.exists() and self.intact(dest, None):
            _rmtree(staging)  # the same bytes are already stored (early cutoff)
        else:
            if dest.exists():
                self.quarantine(dest)
            os.replace(staging, dest)
            _fsync_dir(dest.parent)
        return digest, dest, list_tree(dest)

    def intact(self, path: Path, files: list | None) -> bool:
        """Cheap check: every recorded file is there with its size and mtime."""
        if not path.is_dir():
            return False
        if files is None:
            return True
        try:
            return [list(f) for f in list_tree(path)] == [list(f) for f in files]
        except FileNotFoundError:
            return False

    def quarantine(self, path: Path) -> Path:
        dest = self.root / "corrupt" / f"{path.name}.{int(time.time())}.{os.getpid()}"
        dest.parent.mkdir(parents=True, exist_ok=True)
        os.replace(path, dest)
        return dest

    # --- locks ----------------------------------------------------------------------------
    @contextlib.contextmanager
    def lock(self, key: str) -> Iterator[None]:
        """Exclusive per-key lock. flock is released by the kernel if the holder dies."""
        path = self.root / "locks" / f"{key}.lock"
        path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
            os.ftruncate(fd, 0)
            os.write(fd, str(os.getpid()).encode())
            yield
        finally:
            fcntl.flock(fd, fcntl.LOCK_UN)
            os.close(fd)

    # --- refs -----------------------------------------------------------------------------
    def ref_path(self, scope: str, stage: str) -> Path:
        return self.root / "refs" / scope / f"{stage}.json"

    def ref(self, scope: str, stage: str) -> list[str]:
        data = _read_json(self.ref_path(scope, stage))
        return data["keys"] if data else []

    def push_ref(self, scope: str, stage: str, key: str, keep: int = 20) -> None:
        keys = [key] + [k for k in self.ref(scope, stage) if k != key]
        atomic_write_json(self.ref_path(scope, stage), {"keys": keys[:keep]})

    def refs(self) -> Iterator[tuple[str, str, list[str]]]:
        for p in sorted((self.root / "refs").glob("*/*.json")):
            data = _read_json(p)
            if data:
                yield p.parent.name, p.stem, data["keys"]

    # --- logs -----------------------------------------------------------------------------
    def log_path(self, stage: str, key: str) -> Path:
        path = self.root / "logs" / stage / f"{key}.log"
        path.parent.mkdir(parents=True, exist_ok=True)
        return path

    # --- maintenance ----------------------------------------------------------------------
    def verify(self) -> list[dict]:
        """Rehash every artifact a manifest names; return the corrupted ones' manifests."""
        bad = []
        for m in self.manifests():
            path = self.object_path(m["output_digest"])
            if not path.is_dir() or hash_tree(path) != m["output_digest"]:
                bad.append(m)
        return bad

    def gc(self, keep: set[tuple[str, str]]) -> tuple[int, int]:
        """Drop manifests not in ``keep`` ((stage, key) pairs), unreferenced objects,
        stale staging folders and logs. Returns (bytes freed, entries removed)."""
        freed = removed = 0
        live_digests = set()
        for m in list(self.manifests()):
            if (m["stage"], m["key"]) in keep:
                live_digests.add(m["output_digest"])
            else:
                self.drop_manifest(m["stage"], m["key"])
                with contextlib.suppress(FileNotFoundError):
                    self.log_path(m["stage"], m["key"]).unlink()
                removed += 1
        for folder in ("objects", "staging", "corrupt"):
            for p in sorted((self.root / folder).glob("*")):
                if folder == "objects" and p.name in live_digests:
                    continue
                if folder == "staging" and _pid_alive(p.name):
                    continue
                freed += _du(p)
                _rmtree(p)
                removed += 1
        return freed, removed


def _pid_alive(staging_name: str) -> bool:
    try:
        pid = int(staging_name.split(".")[1])
        os.kill(pid, 0)
        return True
    except (IndexError, ValueError, ProcessLookupError):
        return False
    except PermissionError:
        return True


def _du(path: Path) -> int:
    if path.is_file():
        return path.stat().st_size
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file())


def _rmtree(path: Path) -> None:
    """Remove a file or a folder whose files were made read-only."""
    if path.is_dir():
        for d, _, _ in os.walk(path):
            os.chmod(d, 0o755)
        shutil.rmtree(path)
    elif path.exists():
        path.unlink()


class FileDigests:
    """Digests of external input files, remembered by (inode, size, mtime_ns)."""

    def __init__(self, root: Path):
        self.path = root / "cache" / "files.json"
        self.data = _read_json(self.path) or {}

    def digest(self, file: Path) -> str:
        st = file.stat()
        sig = [st.st_ino, st.st_size, st.st_mtime_ns]
        key = str(file.resolve())
        hit = self.data.get(key)
        if hit and hit[0] == sig:
            return hit[1]
        d = hash_file(file)
        self.data[key] = [sig, d]
        atomic_write_json(self.path, self.data)
        return d
