"""The code digest of a stage: its module and every project module it imports,
transitively, found by parsing the source (imports inside functions count too).

Hashing only the stage function would leave caches stale when a helper changes
(redun #23, #99). Results are cached by (size, mtime_ns) so a no-op rerun reads no source.

A stage module's presentation hooks (``view`` and ``sweep_report``: top-level functions that
only read finished artifacts) are left out of its digest, with the imports inside them, so
restyling a Rerun view or a report never reruns a stage.
"""

from __future__ import annotations

from pathlib import Path

from tubenerf_flow.flow.hashing import hash_bytes

PRESENTATION_HOOKS = ("view", "sweep_report")


class CodeIndex:
    """Resolves project modules under ``root`` and caches per-file digests and imports."""

    def __init__(self, root: Path, cache: dict | None = None):
        self.root = root
        self.cache: dict = cache if cache is not None else {}
        self.dirty = False

    def _entry(self, path: Path, stage: bool = False) -> dict:
        rel = path.relative_to(self.root).as_posix()
        st = path.stat()
        sig = [st.st_size, st.st_mtime_ns]
        ckey = f"{rel}#stage" if stage else rel
        hit = self.cache.get(ckey)
        if hit and hit["sig"] == sig:
            return hit
        src = path.read_bytes()
        if stage:
            src = _without_hooks(src, rel)
        entry = {"sig": sig, "sha": hash_bytes(src), "imports": sorted(_imports(src, rel))}
        self.cache[ckey] = entry
        self.dirty = True
        return entry

    def _module_files(self, dotted: str) -> list[Path]:
        """Files a project import executes: each package ``__init__`` on the way, then the module."""
        parts = dotted.split(".")
        files = []
        for i in range(1, len(parts) + 1):
            base = self.root.joinpath(*parts[:i])
            if (base / "__init__.py").is_file():
                files.append(base / "__init__.py")
            elif base.with_suffix(".py").is_file():
                files.append(base.with_suffix(".py"))
                break
            elif not base.is_dir():
                break
        return files

    def digest(self, module_file: Path) -> dict[str, str]:
        """{relative path: sha256} of ``module_file`` and its transitive project imports."""
        seen: dict[str, str] = {}
        todo = [module_file]
        while todo:
            path = todo.pop()
            rel = path.relative_to(self.root).as_posix()
            if rel in seen:
                continue
            entry = self._entry(path, stage=path == module_file)
            seen[rel] = entry["sha"]
            for dotted in entry["imports"]:
                todo.extend(self._module_files(dotted))
        return dict(sorted(seen.items()))


def _without_hooks(src: bytes, rel: str) -> bytes:
    """The source with its top-level presentation hooks (and their decorators) blanked out."""
    import ast

    lines = src.split(b"\n")
    for node in ast.parse(src, filename=rel).body:
        if isinstance(node, ast.FunctionDef) and node.name in PRESENTATION_HOOKS:
            first = min([node.lineno, *(d.lineno for d in node.decorator_list)])
            lines[first - 1:node.end_lineno] = [b""] * (node.end_lineno - first + 1)
    return b"\n".join(lines)


def _imports(src: bytes, rel: str) -> set[str]:
    """Dotted names a module may import (``from a import b`` yields a and a.b)."""
    import ast

    tree = ast.parse(src, filename=rel)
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

