"""The layering of README "How the code is laid out", as a test: an AST walk of every import in
``tubenerf_flow/``, at module level and inside functions (a cycle hidden by a function-level import is
still a cycle), checked against the picture's layers, and no import cycle among the modules."""

from __future__ import annotations

import ast
import graphlib
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PKG = REPO / "tubenerf_flow"

BASE = {"frames", "camera", "npz", "timing"}
"""The shared vocabulary (``tubenerf_flow/<name>.py``): every layer may import it; it imports no other layer."""
LIBRARIES = {"control": set(), "world": set(), "vision": set(), "nerf": set(), "policy": set(), "logs": {"vision"}}
"""Each library and the libraries it may import (logs: inspect counts a flight's SIFT keypoints)."""
SETTINGS = {"flow.ranges", "flow.cachedir"}
"""The engine's settings vocabulary (a field's ``Range``; where the user's caches live), standard library only:
every layer may import it, so that a library's config declares its ranges once and every cache finds one
folder; it imports nothing of the package."""
PRESENTATION = {"logs.rerun_view"}
"""The Rerun views: they may import the engine (a stage module's ``view`` hook, its Artifact)."""
ALLOWED = {
    "root": set(),  # tubenerf_flow/__init__.py: the version
    "base": {"base"},
    "engine": {"engine", "root"},  # flow/: no domain package
    **{lib: {"base", lib, *deps} for lib, deps in LIBRARIES.items()},
    "imitation": {"base", "imitation", *LIBRARIES},  # joins the libraries, never the engine
    "presentation": {"base", "engine", "presentation", *LIBRARIES},
    "cli": {"cli", "root", "base", "engine", "presentation"},
}
"""Layer -> the layers its modules may import. stages/ may import anything; nothing here imports stages."""
ALLOWED = {name: {*may, "settings"} for name, may in ALLOWED.items()} | {"settings": set()}


def layer(module: str) -> str:
    """The layer of ``tubenerf_flow.<...>``, or ``stages`` for a stage module however it is named."""
    parts = module.split(".")
    if parts[0] == "stages" or parts[:2] == ["tubenerf_flow", "stages"]:
        return "stages"
    rest = parts[1:]
    if not rest:
        return "root"
    if ".".join(rest[:2]) in PRESENTATION:
        return "presentation"
    if ".".join(rest[:2]) in SETTINGS:
        return "settings"
    top = rest[0]
    return ("base" if top in BASE else "engine" if top == "flow" else top if top in ALLOWED
            else f"unknown ({top}: add it to a layer of README 'How the code is laid out' and here)")


def imports(module: str, source: str, is_package: bool = False) -> list[tuple[str, int]]:
    """(module imported, line) of every import of the project in ``source``, wherever it stands; a
    ``from PKG import name`` names the submodule PKG.name where that is a file of the package."""
    package = module if is_package else module.rpartition(".")[0]
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found += [(a.name, node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[:len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, *([node.module] if node.module else [])])
            subs = {f"{base}.{a.name}" for a in node.names}
            found += [(m, node.lineno) for m in sorted({s if _is_module(s) else base for s in subs})]
    return [(m, line) for m, line in found if m.split(".")[0] in ("tubenerf_flow", "stages")]


def _is_module(name: str) -> bool:
    path = REPO.joinpath(*name.split("."))
    return path.with_suffix(".py").is_file() or (path / "__init__.py").is_file()


def violations(module: str, source: str, is_package: bool = False) -> list[str]:
    """The imports of ``module`` (its ``source``) that run against the layering."""
    mine = layer(module)
    if mine == "stages":
        return []
    out = []
    for target, line in imports(module, source, is_package):
        theirs = layer(target)
        if theirs not in ALLOWED.get(mine, ()):
            out.append(f"{module}:{line} ({mine}) imports {target} ({theirs})")
    return out


def _modules() -> dict[str, tuple[str, bool]]:
    """tubenerf_flow's modules: name -> (source, is a package)."""
    mods = {}
    for path in sorted(PKG.rglob("*.py")):
        parts = path.relative_to(REPO).with_suffix("").parts
        is_package = parts[-1] == "__init__"
        mods[".".join(parts[:-1] if is_package else parts)] = (path.read_text(), is_package)
    return mods


def cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle of ``graph`` (module -> modules it imports), or None."""
    try:
        graphlib.TopologicalSorter(graph).prepare()
    except graphlib.CycleError as e:
        return e.args[1]
    return None


def _graph(mods: dict[str, tuple[str, bool]]) -> dict[str, set[str]]:
    return {m: {t for t, _ in imports(m, src, pkg) if t != m} for m, (src, pkg) in mods.items()}


def test_every_import_runs_the_way_the_readme_draws_it():
    found = [v for m, (src, pkg) in _modules().items() for v in violations(m, src, pkg)]
    assert found == [], "\n".join(found)


def test_no_import_cycle_among_the_modules():
    assert cycle(_graph(_modules())) is None


def _readme_rows() -> dict[str, str]:
    """The picture under README "Imports go one way": its rows, left of the arrow -> right of it."""
    block = (REPO / "README.md").read_text().split("Imports go one way", 1)[1].split("```")[1]
    return dict((left.strip(), right.strip()) for left, right in
                (line.split("──►", 1) for line in block.splitlines() if "──►" in line))


def test_the_readme_draws_the_same_layers():
    rows = _readme_rows()
    drawn = {lib: {w.rstrip("/") for w in rows.get(f"{lib}/", "").split()} & set(LIBRARIES) for lib in LIBRARIES}
    assert drawn == LIBRARIES and cycle(LIBRARIES) is None
    alone = next(left for left, right in rows.items() if right.startswith("no other library"))
    assert {w.rstrip("/") for w in alone.split()} == {lib for lib, deps in LIBRARIES.items() if not deps}
    assert {w.removesuffix(".py") for w in rows["every layer but flow/"].split() if w.endswith(".py")} == BASE
    assert {f"{m.replace('.', '/')}.py" for m in PRESENTATION} <= set(rows) and rows["flow/"].startswith("no domain")
    assert {w for w in rows["every layer"].split() if w.endswith(".py")} == {f"{m.replace('.', '/')}.py" for m in SETTINGS}
    assert {p.name for p in PKG.iterdir() if (p / "__init__.py").is_file()} == {*LIBRARIES, "flow", "imitation"}


@pytest.mark.parametrize("module, source", [
    # the imports named in issue 34
    ("tubenerf_flow.nerf.evaluate", "def f():\n    from tubenerf_flow.imitation.augment import sample_tube_states\n"),
    ("tubenerf_flow.nerf.evaluate", "def f():\n    from ..imitation import world_sim\n"),
    ("tubenerf_flow.imitation.demonstration", "def f():\n    from tubenerf_flow.flow.executors import SerialExecutor\n"),
    ("tubenerf_flow.vision.colmap", "from tubenerf_flow.logs.npz import save_npz\n"),
    ("tubenerf_flow.world.renderer", "from tubenerf_flow.vision.camera import Camera\n"),
    ("tubenerf_flow.logs.mcap_io", "from tubenerf_flow.flow.graph import load_module\n"),
    ("tubenerf_flow.flow.ranges", "from tubenerf_flow.flow.paths import entry_kind\n"),
    # the engine and the rest of the rules
    ("tubenerf_flow.flow.runner", "import tubenerf_flow.control.model\n"),
    ("tubenerf_flow.flow.graph", "def f():\n    from tubenerf_flow.frames import NX\n"),
    ("tubenerf_flow.frames", "from tubenerf_flow.vision import texture\n"),
    ("tubenerf_flow.cli", "from stages import demo\n"),
    ("tubenerf_flow.flow.graph", "import tubenerf_flow.stages.demo\n"),
    ("tubenerf_flow.cli", "from tubenerf_flow.nerf.io import load\n"),
    ("tubenerf_flow.logs.rerun_view", "from tubenerf_flow.imitation import methods\n"),
])
def test_the_checker_refuses_each_wrong_way_import(module, source):
    assert len(violations(module, source)) == 1


@pytest.mark.parametrize("module, source", [
    ("tubenerf_flow.logs.rerun_view", "from tubenerf_flow.flow.graph import load_module\n"),
    ("tubenerf_flow.logs.inspect", "def f():\n    from tubenerf_flow.vision.texture import median_keypoints\n"),
    ("tubenerf_flow.imitation.augment", "from tubenerf_flow.control.rtmpc import ancillary\n"),
    ("tubenerf_flow.nerf.render", "from tubenerf_flow.camera import Camera\n"),
    ("tubenerf_flow.flow.worker", "from . import executors\n"),
    ("tubenerf_flow.vision.colmap_config", "from tubenerf_flow.flow.ranges import Range\n"),
])
def test_the_checker_accepts_what_the_picture_allows(module, source):
    assert violations(module, source) == []


def test_the_cycle_check_sees_function_level_imports():
    """logs/mcap_io.py and the ROS 2 reader imported each other inside functions (until the contract got its module)."""
    mods = {"tubenerf_flow.logs.mcap_io": ("def read():\n    from tubenerf_flow.logs import read_ros2\n", False),
            "tubenerf_flow.logs.read_ros2": ("def scan():\n    from tubenerf_flow.logs.mcap_io import DemoLogError\n", False)}
    assert set(cycle(_graph(mods))) == set(mods)
    mods["tubenerf_flow.logs.read_ros2"] = ("from tubenerf_flow.logs.contract import DemoLogError\n", False)
    assert cycle(_graph(mods)) is None
