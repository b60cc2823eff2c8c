"""Stages by convention: ``stages/<name>.py`` under the project root is one stage.

A stage module declares ``Params`` (a frozen dataclass, one docstring per field), a typed
``run(ctx, params, <upstream>...)`` whose parameter names are the upstream stages it
reads, optionally ``VERSIONS`` (libraries whose version changes results),
``USES_DEVICE = True`` (its results depend on ``--device``) and
``inputs(params) -> list[str]`` (the subset of its upstream that these params need) and
``check(params) -> None`` (raise ``ValueError`` when its Params do not fit the other stages':
``params`` maps every stage's name to its Params; called once the whole selection is resolved) and
``preflight(params) -> None`` (raise ``ValueError`` when an external input, such as an imported file,
cannot be used: called before any stage runs, for each stage the run will build) and
``derive(params) -> {stage: {key: value}}`` (other stages' keys that its Params fix: computed, not
restated in the config; see ``Resolver._derive``).
Importing a stage module must stay cheap: heavy imports belong inside ``run``.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import inspect
import sys
import typing
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any, Callable

from tubenerf_flow.flow.api import Artifact
from tubenerf_flow.flow.paths import entry_kind
from tubenerf_flow.flow.ranges import Range, field_ranges


class GraphError(Exception):
    """The stage graph is malformed (a bad stage module, a cycle, an unknown stage)."""


@dataclass(frozen=True)
class FieldInfo:
    name: str
    type: Any
    default: Any
    range: Range | None = None
    """Declared beside the field (``Annotated[int, Range(1, 300)]``); the engine checks values against it."""


@dataclass(frozen=True)
class StageSpec:
    name: str
    file: Path
    doc: str
    params_cls: type
    fields: tuple[FieldInfo, ...]
    run: Callable
    inputs: tuple[str, ...]
    optional: frozenset[str]
    versions: tuple[str, ...]
    uses_device: bool
    select_inputs: Callable[[Any], list[str]] | None
    sweep_report: Callable[[list], str] | None = None
    summary: Callable[[list], dict] | None = None
    check: Callable[[dict[str, Any]], None] | None = None
    preflight: Callable[[Any], None] | None = None
    """``preflight(params)``: checks the stage's external inputs (an imported file) once a run knows it
    will build the stage, before any stage starts; raises ``ValueError`` with the one-line refusal."""
    derive: Callable[[Any], dict[str, dict[str, Any]]] | None = None
    """``derive(params)``: ``{stage: {key: value}}``, other stages' keys that follow from this stage's Params."""

    def used_inputs(self, params: Any, selection: dict[str, Any] | None = None) -> tuple[str, ...]:
        """The inputs ``inputs(params)`` picks; ``inputs(params, selection)`` also sees every stage's
        Params of the variant (an input that only another stage's setting can call for)."""
        if self.select_inputs is None:
            return self.inputs
        fn = self.select_inputs
        chosen = set(fn(params, selection or {}) if len(inspect.signature(fn).parameters) == 2 else fn(params))
        bad = chosen - set(self.inputs)
        if bad:
            raise GraphError(f"stages/{self.name}.py: inputs() names {sorted(bad)}, not parameters of run()")
        return tuple(i for i in self.inputs if i in chosen)


def field_docs(spec: "StageSpec") -> dict[str, str]:
    """Docstrings written under each Params field (``x: int = 1`` then a string literal), read
    from the source of Params and of the dataclasses it extends (a stage may reuse a library's
    config as its base).

    Read from the source only when asked (``params`` verb, tests): a no-op run never parses.
    """
    import ast
    import textwrap

    docs: dict[str, str] = {}
    for cls in reversed(spec.params_cls.__mro__):
        if not dataclasses.is_dataclass(cls):
            continue
        body = ast.parse(textwrap.dedent(inspect.getsource(cls))).body[0].body
        for prev, node in zip(body, body[1:]):
            if (isinstance(prev, ast.AnnAssign) and isinstance(prev.target, ast.Name)
                    and isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant)
                    and isinstance(node.value.value, str)):
                docs[prev.target.id] = inspect.cleandoc(node.value.value)
    missing = [f.name for f in spec.fields if f.name not in docs]
    if missing:
        raise GraphError(f"stages/{spec.name}.py: Params.{missing[0]} needs a docstring on the line after it")
    return docs


def load_module(name: str, file: Path) -> ModuleType:
    """The stage module ``stages/<name>.py``, executed once per process as ``stages.<name>`` (as
    ``tubenerf_flow.stages.<name>`` from the wheel, the name it imports by there: a pool worker
    unpickling one of its functions imports it by that name).

    The one place stage modules are imported: the runner, the worker and the viewer all come here.
    """
    root = file.parent.parent
    modname = f"stages.{name}" if import_path(root) else f"{root.name}.stages.{name}"
    mod = sys.modules.get(modname)
    if mod is not None and getattr(mod, "__file__", None) == str(file):
        return mod
    spec = importlib.util.spec_from_file_location(modname, file)
    assert spec and spec.loader
    mod = importlib.util.module_from_spec(spec)
    sys.modules[modname] = mod
    try:
        spec.loader.exec_module(mod)
    except Exception as e:
        del sys.modules[modname]
        raise GraphError(f"stages/{name}.py failed to import: {type(e).__name__}: {e}") from e
    return mod


def load_stage(name: str, file: Path) -> StageSpec:
    mod = load_module(name, file)
    where = f"stages/{name}.py"
    params_cls = getattr(mod, "Params", None)
    if params_cls is None or not dataclasses.is_dataclass(params_cls):
        raise GraphError(f"{where}: define `@dataclass(frozen=True) class Params` (it may be empty)")
    if not params_cls.__dataclass_params__.frozen:  # type: ignore[attr-defined]
        raise GraphError(f"{where}: Params must be frozen: use @dataclass(frozen=True)")
    run = getattr(mod, "run", None)
    if not callable(run):
        raise GraphError(f"{where}: define `def run(ctx: Context, params: Params, <upstream>: Artifact, ...)`")
    hints = typing.get_type_hints(run)
    sig = inspect.signature(run)
    names = list(sig.parameters)
    if names[:2] != ["ctx", "params"]:
        raise GraphError(f"{where}: run() must start with (ctx, params, ...), got ({', '.join(names)})")
    inputs, optional = [], set()
    for pname in names[2:]:
        hint = hints.get(pname)
        if hint is None:
            raise GraphError(f"{where}: run() parameter `{pname}` needs a type hint: `{pname}: Artifact`")
        args = typing.get_args(hint)
        if hint is not Artifact and not (Artifact in args and type(None) in args):
            raise GraphError(f"{where}: run() parameter `{pname}` must be `Artifact` or `Artifact | None`")
        inputs.append(pname)
        if type(None) in args:
            optional.add(pname)
    ftypes, ranges = typing.get_type_hints(params_cls), field_ranges(params_cls)
    fields = []
    for f in dataclasses.fields(params_cls):
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()  # type: ignore[misc]
        fields.append(FieldInfo(f.name, ftypes[f.name], default, ranges.get(f.name)))
    return StageSpec(
        name=name, file=file, doc=inspect.cleandoc(mod.__doc__ or name).split("\n\n")[0],
        params_cls=params_cls, fields=tuple(fields), run=run, inputs=tuple(inputs),
        optional=frozenset(optional), versions=tuple(getattr(mod, "VERSIONS", ())),
        uses_device=bool(getattr(mod, "USES_DEVICE", False)),
        select_inputs=getattr(mod, "inputs", None), sweep_report=getattr(mod, "sweep_report", None),
        summary=getattr(mod, "summary", None),
        check=getattr(mod, "check", None), preflight=getattr(mod, "preflight", None),
        derive=getattr(mod, "derive", None),
    )


def import_path(root: Path) -> str | None:
    """The ``sys.path`` entry that lets a project's stages import its own modules: ``root``, or
    None where ``root`` is an installed package's own folder (the wheel's ``tubenerf_flow/``, its
    stages inside it): its modules import by the package's name, and on the path its subpackages
    (``stages``, ``flow``…) would become top-level names."""
    return None if (root / "__init__.py").is_file() else str(root)


def discover(root: Path) -> dict[str, StageSpec]:
    """Every ``stages/<name>.py`` under ``root``, checked, with its upstream known to exist."""
    folder = root / "stages"
    if not folder.is_dir():
        raise GraphError(f"no stages/ folder under {root}")
    path = import_path(root)
    if path and path not in sys.path:
        sys.path.insert(0, path)
    files = [f for f in sorted(folder.glob("*.py")) if not f.stem.startswith("_")]
    for f in files:
        kind = entry_kind(str(f))
        if kind != "file":
            raise GraphError(f"stages/{f.name}: {kind or 'gone'}, not a stage module; remove it, or make it the "
                             "stage's source file")
    specs = {f.stem: load_stage(f.stem, f) for f in files}
    for s in specs.values():
        for i in s.inputs:
            if i not in specs:
                raise GraphError(f"stages/{s.name}.py: run() reads `{i}`, but there is no stages/{i}.py")
    order = topo_order(specs, list(specs))
    return {n: specs[n] for n in order}


def topo_order(specs: dict[str, StageSpec], targets: list[str], used=None) -> list[str]:
    """Targets and their upstream, dependencies first. ``used(name)`` gives the inputs in use."""
    used = used or (lambda n: specs[n].inputs)
    order: list[str] = []
    state: dict[str, int] = {}

    def visit(n: str, path: list[str]) -> None:
        if state.get(n) == 2:
            return
        if state.get(n) == 1:
            raise GraphError(f"cycle in the stage graph: {' -> '.join(path + [n])}")
        state[n] = 1
        for i in used(n):
            visit(i, path + [n])
        state[n] = 2
        order.append(n)

    for t in targets:
        visit(t, [])
    return order
