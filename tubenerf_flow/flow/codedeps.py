"""The code digest of a stage: its module and every project module it imports,
transitively, found by parsing the source (imports inside functions count too).

Hashing only the stage function would leave caches stale when a helper changes
(redun #23, #99). A file's digest is of its normalised syntax tree, not its bytes: comments,
docstrings and every other statement that is only a string literal (the field docstrings
under ``Params``) are left out, and so are line numbers, so editing documentation or moving
code reruns nothing. The tree is written out as ``ast.dump`` writes it without attributes and
without empty fields (Python 3.13's default), so it reads the same on every Python the
project supports.

A stage module's presentation hooks (``view``, ``sweep_report`` and ``summary``: top-level functions that
only read finished artifacts) are left out of its digest, with the imports inside them, so
restyling a Rerun view or a report never reruns a stage; so is ``preflight``, which only checks
an input before the stage runs and never changes an output.

Everything is cached in the store (``cache/code.json``): per file, its digest and imports by
(size, mtime_ns); per dotted import name, the files it resolves to, checked against the
mtimes of the folders that resolution looked in. A no-op run stats each project file and
folder it depends on once and reads no source. Only a name whose top-level package or module
is under the project root is looked up at all (``numpy.linalg`` costs a set lookup).

A file the store's cache does not know is looked up by its content in the user's cache
(:class:`SourceCache`: ``$TUBENERF_CACHE_DIR``, else ``$XDG_CACHE_HOME/tubenerf-flow``, else
``~/.cache/tubenerf-flow``), shared by every store, so that a new store does not parse the
project again (1.2 s of a 1.5 s ``status`` on the 2-core machine). Its key is the file's bytes,
its path and whether it is a stage, so an entry can only ever be the value it stands for.
"""

from __future__ import annotations

import contextlib
import json
import os
from pathlib import Path

from tubenerf_flow.flow.graph import GraphError
from tubenerf_flow.flow.hashing import hash_bytes, hash_struct
from tubenerf_flow.flow.paths import entry_kind

PRESENTATION_HOOKS = ("view", "sweep_report", "summary", "preflight")
CACHE_FORMAT = "codedeps/2"


class CodeIndex:
    """Resolves project modules under ``root`` and caches per-file digests and imports.

    ``cache`` is the JSON-able dict this index keeps its entries in (the caller saves it when
    ``dirty``); one written by another format is started afresh. ``shared``: where a file the
    cache does not know is looked up by its content before it is parsed.
    """

    def __init__(self, root: Path, cache: dict | None = None, shared: SourceCache | None = None):
        self._installed = (root / "__init__.py").is_file()
        """``root`` is an installed package's own folder (the wheel's ``tubenerf_flow/``, with the
        stages inside it as ``tubenerf_flow/stages/``): only that package is the project's code, and
        its files are named as in the checkout (``stages/<name>.py``, ``tubenerf_flow/…``), so a
        stage's code digest, and its key, are the same from the wheel and from the checkout."""
        self.root = root.parent if self._installed else root
        self._package = root.name
        self._root = str(self.root)
        self.cache: dict = cache if cache is not None else {}
        self.shared = shared
        self.dirty = False
        if self.cache.get("format") != CACHE_FORMAT:
            self.cache.clear()
            self.cache.update(format=CACHE_FORMAT, files={}, modules={}, tops={})
            self.dirty = True
        self._stats: dict[str, list[int] | None] = {}   # this run's stat of each path, relative to root
        self._resolved: dict[str, list[str]] = {}       # this run's resolution of each dotted name
        self._known: dict[str, tuple[str, list[str]]] = {}  # this run's (digest, imported files) per file
        self._tops: set[str] | None = None
        self.skipped: dict[str, str] = {}
        """Project entries an import could name that are neither a regular file nor a folder (a link
        loop, a link to nothing, a FIFO…): left out of every digest, named by ``status``."""

    # --- file system, each path stat'ed at most once per run ---------------------------------
    def _sig(self, rel: str) -> list[int] | None:
        """[size, mtime_ns] of ``rel`` (``""`` is the root), None if it does not exist."""
        if rel not in self._stats:
            try:
                st = os.stat(os.path.join(self._root, rel) if rel else self._root)
                self._stats[rel] = [st.st_size, st.st_mtime_ns]
            except OSError:  # missing, or a link loop or a link to nothing (left out, see ``skipped``)
                self._stats[rel] = None
        return self._stats[rel]

    def _top_names(self) -> set[str]:
        """Top-level names importable from the root: its folders and its ``*.py`` files (for an
        installed package, that package alone: the rest of site-packages is not the project's)."""
        if self._tops is None and self._installed:
            self._tops = {self._package}
        if self._tops is None:
            hit, sig = self.cache["tops"], self._sig("")
            if hit.get("sig") != sig:
                names, skipped = set(), {}
                for e in os.scandir(self._root):
                    if e.name.endswith(".py") or e.name.isidentifier():
                        kind = entry_kind(e.path)
                        if kind in ("file", "folder"):
                            if (kind == "file") == e.name.endswith(".py"):
                                names.add(e.name[:-3] if kind == "file" else e.name)
                        else:
                            skipped[e.name] = kind
                hit = self.cache["tops"] = {"sig": sig, "names": sorted(names), "skipped": skipped}
                self.dirty = True
            self._tops = set(hit["names"])
            self.skipped.update(hit.get("skipped") or {})
        return self._tops

    # --- resolution ---------------------------------------------------------------------------
    def _module_files(self, dotted: str) -> list[str]:
        """Files (relative) a project import executes: each package ``__init__`` on the way, then
        the module. Nothing for a name outside the project."""
        if dotted.partition(".")[0] not in self._top_names():
            return []
        files = self._resolved.get(dotted)
        if files is None:
            hit = self.cache["modules"].get(dotted)
            if hit and all(self._sig(d) == sig for d, sig in hit["dirs"]) and all(self._sig(f) for f in hit["files"]):
                files = hit["files"]
            else:
                files, dirs, skipped = _resolve(self.root, dotted)
                hit = self.cache["modules"][dotted] = {"files": files, "dirs": [[d, self._sig(d)] for d in dirs],
                                                       "skipped": skipped}
                self.dirty = True
            self.skipped.update(hit.get("skipped") or {})
            self._resolved[dotted] = files
        return files

    # --- per-file entries ---------------------------------------------------------------------
    def _entry(self, rel: str, stage: bool = False) -> dict:
        sig = self._sig(rel)
        ckey = f"{rel}#stage" if stage else rel
        hit = self.cache["files"].get(ckey)
        if hit and hit["sig"] == sig:
            return hit
        try:
            src = (self.root / rel).read_bytes()
            key = hash_struct([CACHE_FORMAT, rel, stage, hash_bytes(src)])
            known = self.shared.get(key) if self.shared else None
            sha, imports = known or _digest_source(src, rel, stage)
            if self.shared and not known:
                self.shared.put(key, sha, imports)
        except SyntaxError as e:
            raise GraphError(f"{rel}{f':{e.lineno}' if e.lineno else ''}: {e.msg}; fix the syntax (every module a "
                             "stage imports is parsed)") from None
        except OSError as e:
            raise GraphError(f"{rel}: cannot be read ({e.strerror}); every module a stage imports is hashed: fix "
                             "its permissions") from None
        entry = {"sig": sig, "sha": sha, "imports": imports}
        self.cache["files"][ckey] = entry
        self.dirty = True
        return entry

    def _direct(self, rel: str, stage: bool) -> tuple[str, list[str]]:
        """(digest, project files it imports) of one file, worked out once per run."""
        ckey = f"{rel}#stage" if stage else rel
        hit = self._known.get(ckey)
        if hit is None:
            entry = self._entry(rel, stage)
            hit = self._known[ckey] = (entry["sha"], [f for d in entry["imports"] for f in self._module_files(d)])
        return hit

    def digest(self, module_file: Path) -> dict[str, str]:
        """{relative path: sha256} of ``module_file`` and its transitive project imports."""
        first = module_file.relative_to(self.root).as_posix()
        seen: dict[str, str] = {}
        todo = [first]
        while todo:
            rel = todo.pop()
            if rel not in seen:
                seen[rel], files = self._direct(rel, stage=rel == first)
                todo.extend(files)
        return dict(sorted((self._name(rel), sha) for rel, sha in seen.items()))

    def _name(self, rel: str) -> str:
        """The name a file has in digests and ``status`` reasons: its path from the root, with an
        installed package's ``<package>/stages/`` named ``stages/`` as in the checkout."""
        inside = f"{self._package}/stages/"
        return "stages/" + rel[len(inside):] if self._installed and rel.startswith(inside) else rel


class SourceCache:
    """(digest, imports) of a source file by its content, one small JSON file an entry, shared by
    every store and process of this user. Only a cache: what cannot be read or written is worked
    out again, and a file that is not a well-formed entry is ignored."""

    def __init__(self, folder: Path):
        self.folder = folder

    @classmethod
    def default(cls) -> SourceCache:
        from tubenerf_flow.flow.cachedir import user_cache_dir

        return cls(user_cache_dir() / "code")

    def _path(self, key: str) -> Path:
        return self.folder / key[:2] / f"{key}.json"

    def get(self, key: str) -> tuple[str, list[str]] | None:
        try:
            data = json.loads(self._path(key).read_bytes())
            sha, imports = data["sha"], data["imports"]
        except (OSError, ValueError, TypeError, KeyError):
            return None
        if isinstance(sha, str) and len(sha) == 64 and isinstance(imports, list) and all(isinstance(i, str) for i in imports):
            return sha, imports
        return None

    def put(self, key: str, sha: str, imports: list[str]) -> None:
        from tubenerf_flow.flow.store import write_cache_text

        path = self._path(key)
        with contextlib.suppress(OSError):  # a read-only home, a file in the way: the next process parses again
            path.parent.mkdir(parents=True, exist_ok=True)
        write_cache_text(path, json.dumps({"sha": sha, "imports": imports}))


def _resolve(root: Path, dotted: str) -> tuple[list[str], list[str], dict[str, str]]:
    """(files, folders looked in, entries skipped: what is there but neither a regular file nor a
    folder), all relative to ``root``, for a dotted import name."""
    parts = dotted.split(".")
    files, dirs, skipped = [], [""], {}
    for i in range(1, len(parts) + 1):
        rel = "/".join(parts[:i])
        init, module, folder = (entry_kind(str(root / p)) for p in (f"{rel}/__init__.py", f"{rel}.py", rel))
        for p, kind in ((f"{rel}/__init__.py", init), (f"{rel}.py", module), (rel, folder)):
            if kind not in ("file", "folder", None):
                skipped[p] = kind
        if init == "file":
            files.append(f"{rel}/__init__.py")
            dirs.append(rel)
        elif module == "file":
            files.append(f"{rel}.py")
            break
        elif folder == "folder":
            dirs.append(rel)  # a namespace package
        else:
            break
    return files, dirs, skipped


def _digest_source(src: bytes, rel: str, stage: bool) -> tuple[str, list[str]]:
    """(sha256 of the normalised tree, sorted dotted imports) of one module's source. For a stage
    module, its top-level presentation hooks (and their decorators and imports) are left out."""
    import ast

    tree = ast.parse(src, filename=rel)
    if stage:
        tree.body = [n for n in tree.body
                     if not (isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef)) and n.name in PRESENTATION_HOOKS)]
    return hash_bytes(_dump(tree).encode()), sorted(_imports(tree, rel))


def _dump(node) -> str:
    """``ast.dump(node)`` without attributes, empty fields or string-literal statements."""
    import ast

    if isinstance(node, ast.AST):
        fields = (f"{k}={_dump(v)}" for k, v in ast.iter_fields(node) if v is not None and v != [])
        return f"{type(node).__name__}({', '.join(fields)})"
    if isinstance(node, list):
        return "[" + ", ".join(_dump(v) for v in node if not _is_string_statement(v)) + "]"
    return repr(node)


def _is_string_statement(node) -> bool:
    """A docstring, or any other statement that is only a string literal (it does nothing)."""
    import ast

    return isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant) and isinstance(node.value.value, str)


def _imports(tree, rel: str) -> set[str]:
    """Dotted names a module may import (``from a import b`` yields a and a.b)."""
    import ast

    package = rel[:-3].replace("/", ".").rsplit(".", 1)[0] if "/" in rel else ""
    if rel.endswith("__init__.py"):
        package = rel[: -len("/__init__.py")].replace("/", ".")
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".") if package else []
                up = up[: len(up) - (node.level - 1)] if node.level > 1 else up
                base = ".".join([*up, base] if base else up)
            if base:
                names.add(base)
                names.update(f"{base}.{a.name}" for a in node.names if a.name != "*")
    return names
