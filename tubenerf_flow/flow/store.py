"""The local store: content-addressed outputs, manifests keyed by stage key, per-key locks.

Layout under the store root::

    tubenerf-store.json           the marker: this folder is a store (format, settings)
    objects/<digest>/...          finished outputs, read-only, named by their content digest
    manifests/<stage>/<key>.json  one per built key, written last (fsync + rename)
    refs/<scope>/<stage>.json     keys recently built under a profile/variant (for status and gc)
    locks/<key>.lock              flock()ed while a key builds; the kernel frees it if the holder dies
    staging/<key>.<pid>.<n>/      where a stage writes; renamed into objects/ when done
    logs/<stage>/<key>.log        the stage's captured stdout, stderr and logging
    corrupt/                      outputs that failed verification, kept for inspection
    cache/, reports/, views/      code digests, sweep reports, Rerun recordings

A crash at any point leaves either a staging folder (ignored, cleaned by ``gc``), an
object no manifest names yet (reused when the same bytes are built again), or a complete
artifact. Nothing is written in place.

:func:`open_store` checks a folder before any verb uses it (a folder, readable, writable when
the verb writes, a store or empty); :meth:`LocalStore.audit` names every entry the store did not
write, so ``verify`` reports them and ``gc`` never deletes them.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import itertools
import json
import os
import re
import shutil
import stat
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

from tubenerf_flow.flow.hashing import hash_file, hash_tree, list_tree
from tubenerf_flow.flow.paths import naming

_counter = itertools.count()

MARKER = "tubenerf-store.json"
STORE_FORMAT = "tubenerf-store/1"
MANIFEST_FORMAT = "tubenerf-manifest/1"
FOLDERS = ("objects", "manifests", "refs", "locks", "staging", "logs", "corrupt", "cache", "reports", "views")
CACHE_FILES = ("code.json", "files.json", "config.json")
"""What `cache/` may hold: the code digests, the file digests, the parsed pipeline.toml."""
_ROOT_FILES = (MARKER, "README.md")  # the project's default store keeps a README
_HEX64 = re.compile(r"[0-9a-f]{64}")
_TMP = re.compile(r"\..+\.\d+\.\d+\.tmp")  # atomic_write_text's temporary name


class StoreError(Exception):
    """The store folder cannot serve this verb: names the path and the fix."""


def atomic_write_text(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` so that readers see the old file or the whole new one."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{next(_counter)}.tmp")
    try:
        with naming(path), open(tmp, "w") as f:  # a full disk's write() names no file: name the one meant
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()  # never a .<name>.<pid>.<n>.tmp left behind
        raise
    _fsync_dir(path.parent)


def write_cache_text(path: Path, text: str) -> bool:
    """Write a cache file (a store's or the user's) so that readers see the old file or the whole new
    one, without fsync: a cache only saves time. A write that fails (a read-only folder, a full disk,
    a file in the way) leaves nothing behind and returns False; the next run works the value out again."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{next(_counter)}.tmp")
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
        return True
    except OSError:
        with contextlib.suppress(OSError):
            tmp.unlink()
        return False


def atomic_write_json(path: Path, obj) -> None:
    atomic_write_text(path, json.dumps(obj, indent=1, sort_keys=True))


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _read_json(path: Path) -> Any:
    """The JSON in ``path``, or None when it is missing or is not UTF-8 JSON (never raises for
    bad bytes: callers check the shape of what they get)."""
    try:
        return json.loads(path.read_bytes().decode("utf-8"))
    except (OSError, UnicodeDecodeError, ValueError):
        return None


def manifest_problem(m: Any, stage: str, key: str) -> str | None:
    """Why ``m`` (read from manifests/<stage>/<key>.json) is not a manifest this store wrote."""
    if not isinstance(m, dict):
        return f"not a manifest (a JSON {type(m).__name__})"
    if m.get("format") != MANIFEST_FORMAT:
        return f"not a manifest (format {m.get('format')!r}, expected {MANIFEST_FORMAT!r})"
    if m.get("stage") != stage or m.get("key") != key:
        return f"names stage {m.get('stage')!r} key {m.get('key')!r}, not its own path"
    if not isinstance(m.get("output_digest"), str) or not _HEX64.fullmatch(m["output_digest"]):
        return "has no output_digest"
    files = m.get("files")
    if not isinstance(files, list) or not all(
            isinstance(f, list) and len(f) == 3 and isinstance(f[0], str) and all(type(x) is int for x in f[1:])
            for f in files):
        return "has no valid file list"
    parts = m.get("parts")
    if not isinstance(parts, dict) or not all(isinstance(parts.get(k), dict) for k in ("params", "code", "versions", "inputs")):
        return "has no valid key parts"
    for k, t in (("params", dict), ("metrics", dict), ("inputs", dict), ("output_path", str), ("log_path", str)):
        if not isinstance(m.get(k), t):
            return f"has no valid {k}"
    return None


def _read_manifest(path: Path) -> tuple[dict | None, str | None]:
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        return None, None
    except OSError as e:
        return None, f"unreadable ({e.strerror})"
    try:
        m = json.loads(raw.decode("utf-8"))
    except UnicodeDecodeError:
        return None, "not a manifest (binary bytes, not UTF-8 JSON)"
    except ValueError as e:
        return None, f"not valid JSON ({e})"
    problem = manifest_problem(m, path.parent.name, path.stem)
    return (None, problem) if problem else (m, None)


@dataclass(frozen=True)
class Finding:
    """An entry of the store folder that the store did not write (or can no longer read)."""

    path: Path
    problem: str


class LocalStore:
    """Key -> manifest and digest -> folder, on a local file system."""

    def __init__(self, root: Path, where: str = ""):
        self.root = root
        self.where = where or f"--store {root}"
        """How messages name the store: the flag or variable it came from, and its path."""
        marker = _read_json(root / MARKER)
        self.settings: dict = marker if isinstance(marker, dict) else {}

    @property
    def marked(self) -> bool:
        """Whether a build has marked the folder as a store (see :func:`ensure_writable`)."""
        return (self.root / MARKER).is_file()

    @property
    def writable(self) -> bool:
        """Whether this user can write in the store (False also when the folder does not exist yet)."""
        return not writability_problem(self.root)

    # --- manifests ------------------------------------------------------------------------
    def manifest_path(self, stage: str, key: str) -> Path:
        return self.root / "manifests" / stage / f"{key}.json"

    def manifest(self, stage: str, key: str) -> dict | None:
        """The manifest of (stage, key), or None when there is none or it is not a valid one
        (the key then builds again, and its new manifest replaces the bad file)."""
        m = _read_manifest(self.manifest_path(stage, key))[0]
        return m and self._here(m)

    def _here(self, m: dict) -> dict:
        """A manifest's paths as this store has them: a store that was moved or copied reads its own
        objects and logs, never those of the folder it was built in."""
        m["output_path"] = str(self.object_path(m["output_digest"]))
        m["log_path"] = str(self._log_file(m["stage"], m["key"])) if m.get("log_path") else ""
        return m

    def put_manifest(self, m: dict) -> None:
        atomic_write_json(self.manifest_path(m["stage"], m["key"]), m)

    def drop_manifest(self, stage: str, key: str) -> None:
        with contextlib.suppress(FileNotFoundError):
            self.manifest_path(stage, key).unlink()

    def manifests(self) -> Iterator[dict]:
        """Every valid manifest (an invalid one is skipped here and named by :meth:`audit`)."""
        for p in sorted((self.root / "manifests").glob("*/*.json")):
            m, _ = _read_manifest(p)
            if m is not None:
                yield self._here(m)

    # --- objects --------------------------------------------------------------------------
    def object_path(self, digest: str) -> Path:
        return self.root / "objects" / digest

    def new_staging(self, key: str) -> Path:
        path = self.root / "staging" / f"{key[:16]}.{os.getpid()}.{next(_counter)}"
        path.mkdir(parents=True)
        return path

    def commit(self, staging: Path) -> tuple[str, Path, list]:
        """Hash a finished staging folder and move it into the object store. An object already
        stored under the same digest is kept only if its bytes still hash to it; a damaged one is
        quarantined and replaced (a same-digest rebuild repairs it)."""
        for rel, _, _ in list_tree(staging):
            p = staging / rel
            with open(p, "rb") as f:
                os.fsync(f.fileno())
            p.chmod(stat.S_IRUSR | stat.S_IRGRP | stat.S_IROTH)
        digest = hash_tree(staging)
        dest = self.object_path(digest)
        dest.parent.mkdir(parents=True, exist_ok=True)
        if dest.is_dir() and self.rehash_ok(dest, digest):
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

    def restamped(self, m: dict) -> bool:
        """A copy that kept the bytes but not the mtimes (``cp -r``, ``rsync`` without ``-t``, an
        unpacked archive): when every recorded file of ``m``'s output is there with its size, the
        bytes are rehashed; if they still hash to the output's digest, the manifest records the new
        mtimes (a writable store), so that the next check is the cheap one again."""
        path, files = self.object_path(m["output_digest"]), m.get("files")
        try:
            now = list_tree(path)
        except FileNotFoundError:
            return False
        if files is None or [list(f[:2]) for f in now] != [list(f[:2]) for f in files] or \
                not self.rehash_ok(path, m["output_digest"]):
            return False
        if self.writable:
            self.put_manifest({**m, "files": [list(f) for f in now]})
        return True

    @staticmethod
    def rehash_ok(path: Path, digest: str) -> bool:
        """Full check: the folder's bytes hash to ``digest`` (reads every byte)."""
        try:
            return path.is_dir() and hash_tree(path) == digest
        except OSError:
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
            with naming(path):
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
        return _ref_keys(_read_json(self.ref_path(scope, stage))) or []

    def push_ref(self, scope: str, stage: str, key: str, keep: int = 20) -> None:
        keys = [key] + [k for k in self.ref(scope, stage) if k != key]
        atomic_write_json(self.ref_path(scope, stage), {"keys": keys[:keep]})

    def refs(self) -> Iterator[tuple[str, str, list[str]]]:
        for p in sorted((self.root / "refs").glob("*/*.json")):
            keys = _ref_keys(_read_json(p))
            if keys:
                yield p.parent.name, p.stem, keys

    # --- logs -----------------------------------------------------------------------------
    def _log_file(self, stage: str, key: str) -> Path:
        return self.root / "logs" / stage / f"{key}.log"

    def log_path(self, stage: str, key: str) -> Path:
        """The stage log's path, its folder made (for writing it)."""
        path = self._log_file(stage, key)
        path.parent.mkdir(parents=True, exist_ok=True)
        return path

    # --- maintenance ----------------------------------------------------------------------
    def verify(self) -> list[dict]:
        """Rehash every artifact a valid manifest names; return the corrupted ones' manifests."""
        return [m for m in self.manifests() if not self.rehash_ok(self.object_path(m["output_digest"]), m["output_digest"])]

    def audit(self) -> list[Finding]:
        """Every entry of the store folder the store did not write: unknown files and folders, and
        manifests or refs it cannot read. Nothing here is parsed into a crash, and nothing is changed."""
        out: list[Finding] = []
        if not self.root.is_dir():
            return out
        for p in sorted(self.root.iterdir()):
            if (p.name in _ROOT_FILES or _TMP.fullmatch(p.name)) and p.is_file():
                continue  # the marker, the README, or a marker write a crash interrupted
            if p.name not in FOLDERS:
                out.append(Finding(p, "not part of a tubenerf-flow store"))
            elif not p.is_dir():  # a link to a folder elsewhere (a bigger disk) is fine
                out.append(Finding(p, "should be a folder"))
            else:
                out += _AUDITS.get(p.name, lambda d: [])(p)
        return out

    def gc(self, keep: set[tuple[str, str]], dry_run: bool = False) -> list[tuple[Path, int]]:
        """Drop manifests not in ``keep`` ((stage, key) pairs) with their logs, unreferenced objects,
        stale staging folders and quarantined copies. Only entries the store wrote are touched (the
        caller refuses a store with :meth:`audit` findings). Returns each entry removed (with
        ``dry_run``, each it would remove; nothing is touched) and its size in bytes."""
        files: list[tuple[Path, int]] = []
        live_digests = set()
        for m in list(self.manifests()):
            if (m["stage"], m["key"]) in keep:
                live_digests.add(m["output_digest"])
                continue
            logs = self.root / "logs" / m["stage"]
            for f in (self.manifest_path(m["stage"], m["key"]), logs / f"{m['key']}.log", logs / f"{m['key']}.pstats"):
                if f.is_file():
                    files.append((f, f.lstat().st_size))
        folders: list[tuple[Path, int]] = []
        for folder in ("objects", "staging", "corrupt"):
            for p in sorted((self.root / folder).glob("*")):
                if folder == "objects" and (p.name in live_digests or not _HEX64.fullmatch(p.name)):
                    continue
                if folder == "staging" and _pid_alive(p.name):
                    continue
                folders.append((p, _du(p)))
        if not dry_run:
            for f, _ in files:  # the manifests first: a gc cut short leaves no manifest without its output
                with contextlib.suppress(FileNotFoundError):
                    f.unlink()
            for p, _ in folders:
                _rmtree(p)
        return files + folders


def _ref_keys(data: Any) -> list[str] | None:
    if isinstance(data, dict) and isinstance(data.get("keys"), list) and all(isinstance(k, str) for k in data["keys"]):
        return data["keys"]
    return None


def _entries(folder: Path) -> Iterator[Path]:
    for p in sorted(folder.iterdir()):
        yield p


def _audit_objects(folder: Path) -> list[Finding]:
    return [Finding(p, "not an object (objects/ holds folders named by a sha256 digest)")
            for p in _entries(folder) if not (_HEX64.fullmatch(p.name) and p.is_dir() and not p.is_symlink())]


def _audit_per_stage(folder: Path, suffix: str | tuple[str, ...], check) -> list[Finding]:
    """manifests/<stage>/<key>.json and logs/<stage>/<key>.log (and .pstats): one folder per stage."""
    suffixes = (suffix,) if isinstance(suffix, str) else suffix
    out = []
    for d in _entries(folder):
        if not d.is_dir() or d.is_symlink():
            out.append(Finding(d, f"should be a folder of {folder.name}"))
            continue
        for p in _entries(d):
            if _TMP.fullmatch(p.name) and p.is_file():
                continue  # a write a crash interrupted
            if not (p.suffix in suffixes and _HEX64.fullmatch(p.stem) and p.is_file()):
                out.append(Finding(p, f"not a {folder.name[:-1]} (expected <key>{suffixes[0]})"))
            elif check is not None and (problem := check(p)):
                out.append(Finding(p, problem))
    return out


def _audit_manifests(folder: Path) -> list[Finding]:
    return _audit_per_stage(folder, ".json", lambda p: _read_manifest(p)[1])


def _audit_logs(folder: Path) -> list[Finding]:
    return _audit_per_stage(folder, (".log", ".pstats"), None)  # .pstats: TUBENERF_FLOW_PROFILE=1


def _audit_refs(folder: Path) -> list[Finding]:
    out = []
    for d in _entries(folder):
        if not d.is_dir():
            out.append(Finding(d, "should be a folder of refs"))
            continue
        for p in _entries(d):
            if not (_TMP.fullmatch(p.name) or (p.suffix == ".json" and _ref_keys(_read_json(p)) is not None)):
                out.append(Finding(p, 'not a ref (expected {"keys": [...]})'))
    return out


def _audit_locks(folder: Path) -> list[Finding]:
    return [Finding(p, "not a lock (expected <key>.lock)")
            for p in _entries(folder) if not (p.suffix == ".lock" and _HEX64.fullmatch(p.stem) and p.is_file())]


def _audit_cache(folder: Path) -> list[Finding]:
    return [Finding(p, "not a cache file of the store") for p in _entries(folder)
            if not (p.is_file() and (p.name in CACHE_FILES or _TMP.fullmatch(p.name)))]


# staging/ and corrupt/ are the store's own scratch areas (named by the runner, removed by gc);
# reports/ and views/ hold what the verbs wrote there.
_AUDITS = {"objects": _audit_objects, "manifests": _audit_manifests, "logs": _audit_logs, "refs": _audit_refs,
           "locks": _audit_locks, "cache": _audit_cache}


# --- opening a store folder -------------------------------------------------------------------
def writability_problem(root: Path) -> str | None:
    """Why this user cannot write in ``root`` and the folders the store writes, or None."""
    if not root.is_dir():
        return f"{root} does not exist"
    for p in [root, *(root / f for f in FOLDERS)]:
        if p.is_dir() and not os.access(p, os.W_OK | os.X_OK):
            if _read_only_fs(p):
                return f"{p} is on a read-only file system"
            return f"{p} is not writable by this user"
    return None


def _read_only_fs(p: Path) -> bool:
    try:
        return bool(os.statvfs(p).f_flag & os.ST_RDONLY)
    except OSError:
        return False


def _looks_like_a_store(root: Path, names: list[str]) -> bool:
    """A store written before the marker existed: only store folders, and a manifest or a code cache in them."""
    if any(n not in FOLDERS + _ROOT_FILES for n in names) or any((root / n).is_file() == (n in FOLDERS) for n in names):
        return False
    code = _read_json(root / "cache" / "code.json")
    if isinstance(code, dict) and isinstance(code.get("files"), dict):
        return True
    return any(_read_manifest(p)[0] is not None for p in itertools.islice((root / "manifests").glob("*/*.json"), 50))


def open_store(root: Path, write: bool, flag: str = "--store", create: bool = True) -> LocalStore:
    """Check ``root`` before a verb uses it and return its store.

    It must be a folder (or not exist yet: a verb that writes creates it), readable, writable when
    ``write``, and either empty or a tubenerf-flow store. Raises :class:`StoreError` naming the
    path and the fix. A verb that reads only is served by a read-only store; one that maintains a
    store (``create=False``: gc, repair) refuses a path where there is none."""
    where = f"{flag} {root}"
    if root.exists() or root.is_symlink():
        if not root.is_dir():
            kind = "a file" if root.exists() else "a link to nothing"
            raise StoreError(f"{where}: is {kind}, not a folder; pass a folder (a new one, or an existing store)")
        if not os.access(root, os.R_OK | os.X_OK):
            raise StoreError(f"{where}: not readable by this user; fix its permissions (chmod u+rx) or pass another --store")
        _check_recognised(root, where)
    else:
        above = next(p for p in root.parents if p.exists() or p.is_symlink())
        if not above.is_dir():
            raise StoreError(f"{where}: {above} is a file, so no folder can be made below it; pass a path outside it")
        if write and not create:
            raise StoreError(f"{where}: there is no store there (nothing was built in it); check the path")
        if not write:
            return LocalStore(root, where)  # nothing built yet: every stage is missing
    store = LocalStore(root, where)
    if write:
        ensure_writable(store)
    return store


def ensure_writable(store: LocalStore) -> None:
    """Create the store folder if needed and check that this user can write in it; mark it a store."""
    root, where = store.root, store.where
    if not root.exists():
        above = next(p for p in root.parents if p.exists())
        if not os.access(above, os.W_OK | os.X_OK):
            ro = " is on a read-only file system" if _read_only_fs(above) else " is not writable by this user"
            raise StoreError(f"{where}: cannot create it: {above}{ro}; pass --store DIR in a writable place")
        try:
            root.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise StoreError(f"{where}: cannot create it ({e.strerror}); pass --store DIR in a writable place") from None
    in_the_way = next((p for p in (root / f for f in FOLDERS) if (p.exists() or p.is_symlink()) and not p.is_dir()), None)
    if in_the_way is not None:
        raise StoreError(f"{where}: {in_the_way.name} is not a folder, and the store writes in it; move it out of the "
                         "store (tubenerf-flow verify lists what the store did not write)")
    problem = writability_problem(root)
    if problem:
        raise StoreError(f"{where}: {problem}, and this verb writes there; make it writable "
                         "(chmod -R u+w, or chown it to this user) or pass --store DIR elsewhere")
    if not (root / MARKER).is_file():
        atomic_write_json(root / MARKER, {"format": STORE_FORMAT, **store.settings})
        store.settings = _read_json(root / MARKER)


def _check_recognised(root: Path, where: str) -> None:
    names = sorted(n for n in os.listdir(root) if not _TMP.fullmatch(n))  # not a marker write cut short
    marker = root / MARKER
    if MARKER in names:
        data = _read_json(marker)
        if not isinstance(data, dict) or data.get("format") != STORE_FORMAT:
            raise StoreError(f"{where}: {MARKER} is not a marker this version reads (expected "
                             f'{{"format": "{STORE_FORMAT}"}}); pass another --store')
        return
    if set(names) - set(_ROOT_FILES) and not _looks_like_a_store(root, names):
        shown = ", ".join(names[:3]) + (", …" if len(names) > 3 else "")
        raise StoreError(f"{where}: not a tubenerf-flow store (it holds {shown} and no {MARKER}); "
                         "pass an empty or new folder, or an existing store")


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
    if path.is_file() or path.is_symlink():
        return path.lstat().st_size
    return sum(f.lstat().st_size for f in path.rglob("*") if f.is_file())


def _rmtree(path: Path, retry_s: float = 0.0) -> None:
    """Remove a file or a folder whose files were made read-only. A folder that changes meanwhile
    (a file appears or goes: the just-killed processes of a stage still leaving it) is tried again
    for up to ``retry_s`` seconds."""
    deadline = time.monotonic() + retry_s
    while True:
        try:
            if path.is_dir() and not path.is_symlink():
                for d, _, _ in os.walk(path):
                    os.chmod(d, 0o755)
                shutil.rmtree(path)
            elif path.exists() or path.is_symlink():
                path.unlink()
            return
        except OSError as e:
            if e.errno not in (errno.ENOTEMPTY, errno.ENOENT) or time.monotonic() > deadline:
                raise
            time.sleep(0.02)


class FileDigests:
    """Digests of external input files, remembered by (inode, size, mtime_ns); saved by :meth:`save`."""

    def __init__(self, root: Path):
        self.path = root / "cache" / "files.json"
        data = _read_json(self.path)
        self.data = {k: v for k, v in data.items() if _file_entry_ok(v)} if isinstance(data, dict) else {}
        self.dirty = False

    def digest(self, file: Path) -> str:
        st = file.stat()
        sig = [st.st_ino, st.st_size, st.st_mtime_ns]
        key = str(file.resolve())
        hit = self.data.get(key)
        if hit and hit[0] == sig:
            return hit[1]
        d = hash_file(file)
        self.data[key] = [sig, d]
        self.dirty = True
        return d

    def save(self) -> None:
        if self.dirty:
            atomic_write_json(self.path, self.data)
            self.dirty = False


def _file_entry_ok(v: Any) -> bool:
    return (isinstance(v, list) and len(v) == 2 and isinstance(v[0], list) and len(v[0]) == 3
            and all(type(x) is int for x in v[0]) and isinstance(v[1], str))
