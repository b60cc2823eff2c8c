"""``tubenerf-flow``: run, inspect and maintain the Tube-NeRF pipeline.

Exit codes: 0 success, 1 a stage failed (its message and log path are printed),
2 bad input (config, data files, usage), 130 interrupted (the store stays consistent),
141 the reader of the output went away (`… | head`).
"""

from __future__ import annotations

import argparse
import errno
import json
import os
import re
import sys
from dataclasses import dataclass
from pathlib import Path

from tubenerf_flow.flow.paths import PathError, check_user_path, working_folder

EPILOG = """examples:
  tubenerf-flow run train                      build everything up to a trained policy (quick profile)
  tubenerf-flow run evaluate -s train.method=bc,tn100-bc   a sweep: two variants, shared upstream
  tubenerf-flow status train --profile tiny    what would rerun, and why
  tubenerf-flow show nerf --json               the manifest of the current nerf artifact
  tubenerf-flow view demo nerf                 a Rerun recording of those artifacts
"""


class UsageError(Exception):
    pass


class _Parser(argparse.ArgumentParser):
    """argparse, with a usage error on one line (the verb's --help has the rest)."""

    def error(self, message: str):
        self.exit(2, f"error: {self.prog}: {message}; see {self.prog} --help\n")


def _at_least(lo: int, flag: str):
    def parse(text: str) -> int:
        try:
            n = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
        if n < lo:
            raise argparse.ArgumentTypeError(f"{flag} must be >= {lo}, got {n}")
        return n
    return parse


_DEVICE = re.compile(r"cpu|mps|cuda(:\d+)?")


def check_device(device: str, source: str) -> str:
    """The syntax of a torch device name, checked before anything runs."""
    if not _DEVICE.fullmatch(device):
        raise UsageError(f"{source} {device!r}: not a device; use cpu, cuda, cuda:N or mps")
    return device


def check_device_present(device: str) -> None:
    """Refuse, before a stage runs on it, a device this machine does not have (imports torch)."""
    import torch

    if device.startswith("cuda"):
        if not torch.cuda.is_available():
            why = "torch was built without CUDA" if torch.version.cuda is None else "no CUDA device is visible"
            raise UsageError(f"--device {device}: this machine cannot run it ({why}, torch {torch.__version__}); "
                             "use --device cpu, or install a CUDA build of torch on a machine with a GPU")
        n = torch.cuda.device_count()
        index = int(device.split(":")[1]) if ":" in device else 0
        if index >= n:
            raise UsageError(f"--device {device}: this machine has {n} CUDA device(s), cuda:0 to cuda:{n - 1}; pick one")
    if device == "mps" and not torch.backends.mps.is_available():
        raise UsageError("--device mps: Apple's Metal backend is not available here; use --device cpu")


def _selection(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("selection (the same for every verb)")
    g.add_argument("--profile", help="profile from pipeline.toml: tiny, quick (default) or paper")
    g.add_argument("-s", "--set", dest="overrides", action="append", default=[], metavar="STAGE.KEY=VALUE",
                   help="override a parameter; a comma list makes a sweep (repeatable)")
    g.add_argument("--store", help="store folder (default: $TUBENERF_STORE, where set and not empty, else artifacts/ "
                   "beside the pipeline.toml found, else in the working folder)")
    g.add_argument("--project", help="project root holding pipeline.toml and stages/ (default: found from cwd)")
    g.add_argument("--config", metavar="FILE", help="the pipeline.toml to use (default: ./pipeline.toml here or in "
                   "the nearest parent folder, else the packaged default)")
    g.add_argument("--device", default=None, help="torch device for stages that use one: cpu (default) or cuda")
    g.add_argument("--debug", action="store_true", help="show tracebacks")


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="tubenerf-flow", description=__doc__.split("\n")[0],
                                 epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--version", action="store_true",
                    help="print the version, and those of the libraries that enter the stage keys")
    sub = ap.add_subparsers(dest="verb", metavar="VERB")
    p = sub.add_parser("init", help="write a commented pipeline.toml to edit, here or in DIR")
    p.add_argument("dir", nargs="?", default=".", metavar="DIR", help="the folder to write it in (default: here)")
    p.add_argument("--debug", action="store_true", help="show tracebacks")
    p = sub.add_parser("run", help="build targets and what they need")
    p.add_argument("targets", nargs="+", metavar="TARGET")
    p.add_argument("-j", "--jobs", type=_at_least(1, "-j"), default=1, help="stages run in parallel (default 1)")
    p.add_argument("--force", action="append", default=[], metavar="STAGE", help="rebuild this stage even if fresh")
    p.add_argument("--dry-run", action="store_true", help="say what would run and why; build nothing")
    p.add_argument("--verify", action="store_true",
                   help="rehash every output it reuses (catches damage that kept size and mtime); a damaged one is rebuilt")
    p.add_argument("--json", action="store_true", help="one JSON object per line per stage event")
    p.add_argument("--executor", choices=["local", "serial", "ray"], help="fan-out executor (default from pipeline.toml)")
    p.add_argument("--ray-address", metavar="ADDR",
                   help="build each stage as a task on the Ray cluster at ADDR (HEAD:6379; implies --executor ray; "
                   "the store stays here, see the README's 'At scale')")
    p.add_argument("--rerun", nargs="?", const="rerun+http://127.0.0.1:9876/proxy", metavar="ADDR",
                   help="stream running stages to a listening Rerun viewer (localhost)")
    _selection(p)
    p = sub.add_parser("status", help="fresh, stale or missing per stage, with reasons")
    p.add_argument("targets", nargs="*", metavar="TARGET")
    p.add_argument("--json", action="store_true")
    _selection(p)
    p = sub.add_parser("show", help="the manifest of a stage's current artifact")
    p.add_argument("stage")
    p.add_argument("--json", action="store_true")
    _selection(p)
    p = sub.add_parser("dag", help="the stage graph")
    p.add_argument("--dot", action="store_true", help="Graphviz dot output")
    p.add_argument("--json", action="store_true", help="one JSON object per line per stage")
    _selection(p)
    p = sub.add_parser("verify", help="rehash every stored artifact and name the corrupted ones")
    p.add_argument("--repair", action="store_true",
                   help="then rebuild every corrupted artifact of the selection (default profile unless --profile)")
    p.add_argument("-j", "--jobs", type=_at_least(1, "-j"), default=1, help="stages rebuilt in parallel (default 1)")
    p.add_argument("--json", action="store_true", help="the findings as one JSON object")
    _selection(p)
    p = sub.add_parser("gc", help="remove what no current artifact of any profile needs")
    p.add_argument("--keep-last", type=_at_least(0, "--keep-last"), default=1, metavar="N",
                   help="also keep the last N builds per stage and profile (N >= 0)")
    p.add_argument("--dry-run", action="store_true", help="list what it would delete, with sizes; delete nothing")
    p.add_argument("--json", action="store_true", help="the entries as one JSON object")
    _selection(p)
    p = sub.add_parser("view", help="a Rerun recording of what the stages produced")
    p.add_argument("stages", nargs="*", metavar="STAGE", help="stages to show (default: all that are built)")
    p.add_argument("--out", metavar="FILE.rrd", help="where to write the recording (default: in the store)")
    p.add_argument("--spawn", action="store_true", help="also open the Rerun viewer (needs a display)")
    _selection(p)
    p = sub.add_parser("inspect", help="check a flight (Foxglove JSON or ROS 2 MCAP) against the import contract")
    p.add_argument("file", metavar="FILE.mcap")
    p.add_argument("--json", action="store_true", help="the report as one JSON object")
    _selection(p)
    p = sub.add_parser("params", help="every stage parameter with its default and docstring")
    p.add_argument("--markdown", action="store_true")
    p.add_argument("--json", action="store_true", help="one JSON object per line per stage")
    _selection(p)
    return ap


@dataclass(frozen=True)
class Project:
    """Where a command's pieces are: ``root`` holds the ``stages/`` it runs (a project's own, a
    checkout's, or the installed package's), ``config`` is the pipeline.toml in use, and ``home`` is
    the folder whose ``artifacts/`` is the default store (never a folder of the installed package)."""
    root: Path
    config: Path
    home: Path


def builtin_root() -> Path:
    """The folder holding the stages that come with the package, and beside them the default
    pipeline.toml: the package itself once installed from the wheel (``tubenerf_flow/stages/``,
    ``tubenerf_flow/pipeline.toml``), or the checkout an editable install or PYTHONPATH points into."""
    pkg = Path(__file__).resolve().parent
    for root in (pkg, pkg.parent):
        if (root / "stages").is_dir():
            return root
    raise UsageError(f"{pkg}: the package has no stages/ folder; reinstall tubenerf-flow")


def locate(args) -> Project:
    """The project of a command. Stages: ``--project DIR``'s, else those of the nearest folder, from
    the working one up, with a ``pipeline.toml`` and a ``stages/`` (a checkout), else the package's.
    Config: ``--config FILE``, else that folder's pipeline.toml, else the nearest ``pipeline.toml`` of
    the working folder or a parent (as git finds .git), else the packaged default. The default store
    is ``artifacts/`` in the folder of the config found, else in the working folder."""
    config = None
    if getattr(args, "config", None) is not None:
        config = check_user_path(args.config, "--config")
        if not config.exists():
            raise UsageError(f"--config {args.config}: no such file; give the path of a pipeline.toml "
                             "(tubenerf-flow init writes one)")
    if args.project is not None:
        root = check_user_path(args.project, "--project")
        if not (root / "stages").is_dir():
            raise UsageError(f"--project {args.project}: no stages/ folder there")
        return Project(root, config or root / "pipeline.toml", root)
    here = working_folder("--project")
    found = next((d for d in (here, *here.parents) if os.path.lexists(d / "pipeline.toml")), None)
    if found is not None and (found / "stages").is_dir():
        return Project(found, config or found / "pipeline.toml", found)
    root = builtin_root()
    if found is not None:
        return Project(root, config or found / "pipeline.toml", found)
    return Project(root, config or root / "pipeline.toml", here)


def _note_config(path: Path) -> None:
    """Name, on stderr, the pipeline.toml in use (``status`` and ``show``)."""
    packaged = (path.parent / "__init__.py").is_file()
    print(f"config: {path}" + (" (the packaged default; tubenerf-flow init writes one here to edit)" if packaged else ""),
          file=sys.stderr)


def store_path(arg: str | None, root: Path) -> tuple[str, Path]:
    """(how messages name it, its checked path) of the store: ``--store``, else ``$TUBENERF_STORE``
    (set but empty means unset; blanks are refused, never a folder name), else the default."""
    env = os.environ.get("TUBENERF_STORE", "")
    if arg is not None:
        return "--store", check_user_path(arg, "--store")
    if env:
        if not env.strip():
            raise UsageError(f"TUBENERF_STORE={env!r}: only blanks; set it to a folder, or unset it "
                             "(set but empty means unset)")
        return "TUBENERF_STORE", check_user_path(env, "TUBENERF_STORE")
    return "the default store", check_user_path(root / "artifacts", "the default store")


def open_pipeline(args, write: bool = False, check_store: bool = True, create: bool = True):
    """The project, its checked pipeline.toml and its store, opened for reading (a verb that
    builds calls ``flow.store.ensure_writable`` once it knows it will write) or for writing; a verb
    that never touches the store (``dag``, ``params``) passes ``check_store=False``."""
    from tubenerf_flow.flow.config import Resolver, check_config, load_config
    from tubenerf_flow.flow.graph import discover
    from tubenerf_flow.flow.runner import Pipeline
    from tubenerf_flow.flow.store import LocalStore, open_store

    if args.device:
        device = check_device(args.device, "--device")
    else:
        device = check_device(os.environ.get("TUBENERF_DEVICE") or "cpu", "TUBENERF_DEVICE")
    project = locate(args)
    root = project.root
    flag, store_dir = store_path(args.store, project.home)
    config = load_config(project.config, cache=store_dir / "cache" / "config.json")
    specs = discover(root)
    check_config(config, specs)
    store = open_store(store_dir, write=write, flag=flag, create=create) if check_store else LocalStore(store_dir)
    executor = dict(config.section("executor")) or {"kind": "local"}
    if getattr(args, "executor", None):
        executor["kind"] = args.executor
    if getattr(args, "ray_address", None) is not None:
        if not args.ray_address.strip():
            raise UsageError("--ray-address: an empty value; give the cluster's address, HEAD:6379, or leave it out")
        if args.executor not in (None, "ray"):
            raise UsageError(f"--ray-address {args.ray_address} builds on a Ray cluster; drop --executor {args.executor}, "
                             "or the address")
        executor.update(kind="ray", address=args.ray_address)
    pipe = Pipeline(root, specs, config, store, device=device, executor=executor,
                    rehash=True if getattr(args, "verify", False) else None)
    profile = args.profile or config.default_profile
    Resolver(specs, config, checked=True).profile_values(profile)  # every verb refuses an unknown --profile
    return pipe, profile


def _before_building(pipe, todo) -> None:
    """What a run checks once it knows it will build ``todo``, before any stage starts: the store
    is writable, the device is there, the executor is installed."""
    import importlib.util

    from tubenerf_flow.flow.store import ensure_writable

    if pipe.device != "cpu" and any(n.spec.uses_device for n in todo):
        check_device_present(pipe.device)
    if pipe.executor.get("kind") == "ray" and importlib.util.find_spec("ray") is None:
        raise UsageError("executor kind \"ray\": Ray is not installed; pip install '.[ray]', or use --executor local")
    if pipe.executor.get("kind") == "ray" and pipe.executor.get("address"):
        from tubenerf_flow.flow.ray_cluster import check_address

        check_address(pipe.executor["address"])  # before the store is made: bad input leaves it as it was
    preflight(todo)
    ensure_writable(pipe.store)


def preflight(todo) -> None:
    """Each stage's ``preflight`` on the nodes a run would build: an imported file is judged before any
    stage starts (and by ``--dry-run``), not after the stages above it have run."""
    for n in todo:
        if n.spec.preflight is not None:
            try:
                n.spec.preflight(n.params)
            except ValueError as e:
                raise UsageError(str(e)) from None


def cmd_run(args) -> int:
    from tubenerf_flow.flow.runner import Event

    pipe, profile = open_pipeline(args)
    force = set(args.force)
    order = pipe.plan(args.targets, profile, args.overrides, force)
    if args.dry_run:
        preflight([n for n in order if n.state != "fresh"])
        for n in order:
            row = {"stage": n.stage, "state": n.state, "reasons": n.reasons, "key": n.key}
            if args.json:
                print(json.dumps(row))
            else:
                verb = "cached" if n.state == "fresh" else "would run"
                print(f"{n.stage:<10} {verb:<10} {'; '.join(n.reasons)}")
        pipe.save_caches()
        return 0
    todo = [n for n in order if n.state != "fresh"]
    ui = _make_ui(args.json, todo) if todo else _PlainUI(args.json)  # a no-op imports no rich

    def report(ev: Event) -> None:
        ui.stage_done(ev)

    if todo:
        _before_building(pipe, todo)
    for n in order:
        if n.state == "fresh":
            report(Event(n.stage, "cached", n.key, 0.0))
    if not todo:
        pipe.save_caches()
        _results(pipe, order, args.targets, profile, args.json)
        return 0
    with ui:
        events = pipe.execute(order, jobs=args.jobs, force=force, report=report, on_progress=ui.progress,
                              after_stage=_rerun_hook(args.rerun))
    failed = [e for e in events if e.status == "failed"]
    if failed:
        return _failed(failed[0], f"stage {failed[0].stage} failed")
    _results(pipe, order, args.targets, profile, args.json)
    return 0


def _failed(e, what: str) -> int:
    """Report a failed stage: its message and log (exit 1; 2 for bad input), or, for a full disk,
    the one line that names the path, the free space and the fix (exit 2)."""
    if e.no_space:
        print(f"error: {e.stage}: {e.message}", file=sys.stderr)
        return 2
    print(f"error: {what}: {e.message}\n  log: {e.log_path}", file=sys.stderr)
    return 2 if e.bad_input else 1


def _rerun_hook(addr: str | None) -> dict | None:
    """``run --rerun ADDR``: each stage that runs streams its output, through its ``view``, to the viewer."""
    return {"call": "tubenerf_flow.logs.rerun_view:stream_artifact", "arg": addr} if addr else None


def _results(pipe, order, targets, profile, as_json: bool) -> None:
    """What a run ends with: a sweep's combined report per target stage that has one, and the
    results table of each target stage with a ``summary`` hook, on stdout (``--json``: one line
    ``{"stage", "status": "summary", "rows", "reports"}``). A failing report never fails the run:
    the artifacts are stored, only the summary is missing."""
    try:
        paths = pipe.sweep_reports(order, targets, profile)
        summaries = pipe.summaries(order, targets)
    except Exception as e:
        print(f"warning: the results summary failed: {type(e).__name__}: {e}", file=sys.stderr)
        return
    for path in paths:
        print(f"sweep report: {path}", file=sys.stderr)
    for stage, s in summaries:
        reports = [*s.get("reports", []), *map(str, paths)]
        if as_json:
            print(json.dumps({"stage": stage, "status": "summary", "rows": s["rows"], "reports": reports}), flush=True)
            continue
        print("\n".join(format_table(s["rows"])))
        for r in reports:
            print(f"report: {r}")


def format_table(rows: list[dict]) -> list[str]:
    """Plain-text columns of ``rows`` (the first row's keys; floats to 4 significant digits, lists joined by /)."""
    def cell(v) -> str:
        if isinstance(v, float):
            return f"{v:.4g}"
        if isinstance(v, (list, tuple)):
            return "/".join(cell(x) for x in v)
        return "" if v is None else str(v)

    if not rows:
        return []
    cols = list(rows[0])
    body = [[cell(r.get(c)) for c in cols] for r in rows]
    widths = [max(len(c), *(len(b[i]) for b in body)) for i, c in enumerate(cols)]
    line = lambda cells: "  ".join(x.rjust(w) if i else x.ljust(w) for i, (x, w) in enumerate(zip(cells, widths)))
    return [line(cols), line(["-" * w for w in widths]), *map(line, body)]


class _PlainUI:
    def __init__(self, as_json: bool):
        self.as_json = as_json

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def stage_done(self, ev) -> None:
        if self.as_json:
            print(json.dumps({"stage": ev.stage, "status": ev.status, "key": ev.key, "seconds": round(ev.seconds, 3)}),
                  flush=True)
        else:
            mark = {"cached": "·", "ran": "✓", "failed": "✗"}[ev.status]
            print(f"{mark} {ev.stage:<10} {ev.status:<7} {ev.seconds:7.1f} s", file=sys.stderr, flush=True)
            for w in _warnings(ev.metrics):
                print(f"  warning: {w}", file=sys.stderr, flush=True)

    def progress(self, event: dict) -> None:
        pass


class _RichUI(_PlainUI):
    """Progress bars for the stage list and each stage's inner loop."""

    def __init__(self, todo):
        super().__init__(False)
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

        self.bar = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                            TimeElapsedColumn(), transient=False)
        self.stages = self.bar.add_task("stages", total=len(todo))
        self.inner: dict = {}

    def __enter__(self):
        self.bar.__enter__()
        return self

    def __exit__(self, *exc):
        return self.bar.__exit__(*exc)

    def stage_done(self, ev) -> None:
        if ev.status != "cached" or ev.seconds > 0:
            self.bar.advance(self.stages)
        mark = {"cached": "[dim]·[/]", "ran": "[green]✓[/]", "failed": "[red]✗[/]"}[ev.status]
        self.bar.console.print(f"{mark} {ev.stage:<10} {ev.status:<7} {ev.seconds:7.1f} s")
        for w in _warnings(ev.metrics):
            self.bar.console.print(f"  [yellow]warning:[/] {w}", markup=True, highlight=False)
        for k in [k for k in self.inner if k[0] == ev.stage]:
            self.bar.remove_task(self.inner.pop(k))

    def progress(self, event: dict) -> None:
        if event.get("event") != "task":
            return
        k = (event["stage"], event.get("desc", ""))
        if k not in self.inner:
            self.inner[k] = self.bar.add_task(f"  {event['stage']}: {event.get('desc', '')}", total=event.get("total"))
        self.bar.update(self.inner[k], completed=event.get("done", 0), total=event.get("total"))


def _warnings(metrics: dict) -> list[str]:
    """A stage's ``warnings`` metric: what passed its floors but deserves a look (colmap's few keypoints)."""
    w = metrics.get("warnings") if isinstance(metrics, dict) else None
    return [str(x) for x in w] if isinstance(w, list) else []


def _make_ui(as_json: bool, todo):
    if as_json or not sys.stderr.isatty():
        return _PlainUI(as_json)
    return _RichUI(todo)


def cmd_status(args) -> int:
    pipe, profile = open_pipeline(args)
    targets = args.targets or list(pipe.specs)
    order = pipe.plan(targets, profile, args.overrides)
    for n in order:
        if args.json:
            print(json.dumps({"stage": n.stage, "state": n.state, "reasons": n.reasons, "key": n.key}))
        else:
            print(f"{n.stage:<10} {n.state:<8} {'; '.join(n.reasons)}")
    _note_skipped(pipe)
    _note_config(pipe.config.path)
    pipe.save_caches()
    return 0


def _note_skipped(pipe) -> None:
    """Name, on stderr, each project entry the code walk left out (a link loop, a link to nothing, a FIFO)."""
    for name, kind in sorted(pipe.code.skipped.items()):
        print(f"note: {name} in the project is {kind}: left out of the code digests (no stage can import it)",
              file=sys.stderr)


def cmd_show(args) -> int:
    pipe, profile = open_pipeline(args)
    order = pipe.plan([args.stage], profile, args.overrides)
    nodes = [n for n in order if n.stage == args.stage]
    for n in nodes:
        m = n.manifest or pipe._last_manifest(n)
        why = "; ".join(_built_for_another_selection(pipe, n, m)) if m is not None and n.manifest is None else ""
        if m is None or why:
            raise UsageError(f"{args.stage} has not been built for this selection{f' ({why})' if why else ''}; "
                             f"run: tubenerf-flow run {args.stage}" + (f" --profile {profile}" if args.profile else ""))
        m = dict(m, state=n.state, reasons=n.reasons)
        if args.json:
            print(json.dumps(m))
        else:
            print(f"{m['stage']}  {n.state}  key {m['key'][:16]}  {m['seconds']} s\n  output {m['output_path']}\n"
                  f"  log    {m['log_path']}\n  params {json.dumps(m['params'])}\n  metrics {json.dumps(m['metrics'])}"
                  + "".join(f"\n  warning {w}" for w in _warnings(m['metrics'])))
    _note_config(pipe.config.path)
    return 0


def _built_for_another_selection(pipe, node, m: dict, memo: dict | None = None) -> list[str]:
    """What differs between this selection and the one that built manifest ``m`` of ``node``: the
    parameters or input files of the stage or of any stage upstream (traced through the input
    digests ``m`` records). A code or version change is not a change of selection."""
    memo = {} if memo is None else memo
    if (node.plan_id, m["key"]) in memo:
        return memo[node.plan_id, m["key"]]
    out = [f"{node.stage}: params.{node.stage}.{k}" for k in sorted(set(m["parts"]["params"]) | set(node.parts["params"]))
           if m["parts"]["params"].get(k) != node.parts["params"].get(k)]
    if m["parts"].get("files") != node.parts.get("files"):
        out.append(f"{node.stage}: input file")
    for name, up in node.inputs.items():
        built = [c for c in [up.manifest] + [pipe.store.manifest(up.stage, k) for sc in up.scopes for k in pipe.store.ref(sc, up.stage)]
                 if c and c["output_digest"] == m["parts"].get("inputs", {}).get(name)]
        if built:  # else the upstream manifest is gone (gc): nothing to compare
            out += min((_built_for_another_selection(pipe, up, c, memo) for c in built), key=len)
    memo[node.plan_id, m["key"]] = out
    return out


def cmd_dag(args) -> int:
    pipe, _ = open_pipeline(args, check_store=False)
    if args.json:
        for s in pipe.specs.values():
            print(json.dumps({"stage": s.name, "inputs": list(s.inputs), "optional": sorted(s.optional), "doc": s.doc}))
    elif args.dot:
        print("digraph tubenerf {\n  rankdir=LR;")
        for s in pipe.specs.values():
            for i in s.inputs:
                print(f'  "{i}" -> "{s.name}"{" [style=dashed]" if i in s.optional else ""};')
        print("}")
    else:
        for s in pipe.specs.values():
            ins = ", ".join(f"{i}?" if i in s.optional else i for i in s.inputs) or "-"
            print(f"{s.name:<10} <- {ins:<36} {_one_line(s.doc)}")
    return 0


def _one_line(doc: str, width: int = 90) -> str:
    text = " ".join(doc.split())
    return text if len(text) <= width else text[:width].rsplit(" ", 1)[0] + " …"


def cmd_verify(args) -> int:
    """Rehash every artifact. A corrupted one is moved to corrupt/ (when the store is writable),
    so the next run of a target that needs it rebuilds it; ``--repair`` rebuilds them now.
    Exit 0 all intact, 1 corrupted artifacts, 2 entries the store did not write (named, untouched)."""
    pipe, profile = open_pipeline(args, write=args.repair, create=False)
    store = pipe.store
    require_store(store)
    report: dict = {"store": str(store.root), "verified": 0, "corrupted": [], "foreign": [], "repaired": [], "not_repaired": []}
    say = (lambda line: None) if args.json else print  # --json: one object at the end instead of the lines
    findings = store.audit()
    for f in findings:
        rel = _rel(store, f.path)
        hint = (f"; if it was a current build of {f.path.parent.name}, the next run that needs it rebuilds it and writes "
                "a valid manifest in its place") if rel.startswith("manifests/") and f.path.suffix == ".json" else ""
        report["foreign"].append({"path": rel, "problem": f.problem})
        say(f"not the store's: {rel}: {f.problem} (left as it is{hint})")
    bad = store.verify()
    total = report["verified"] = sum(1 for _ in store.manifests())
    moved = store.writable
    for m in bad:
        obj = store.object_path(m["output_digest"])
        if not obj.exists():
            what, state, where = "its output is missing", "missing", None
        elif moved:
            where = _rel(store, store.quarantine(obj))
            what, state = f"moved to {where}", "moved"
        else:
            what, state, where = f"at {obj}", "in_place", str(obj)
        report["corrupted"].append({"stage": m["stage"], "key": m["key"], "state": state, "path": where})
        say(_corrupt_line(m, what, moved, args.repair))
    say(f"verified {total} artifacts: {len(bad)} corrupted" + (f", {len(findings)} entries not the store's" if findings else ""))
    rc = 1 if bad else 0
    if bad and args.repair:
        rc = _repair(pipe, profile, args, {(m["stage"], m["key"]) for m in bad}, report, say)
    if args.json:
        print(json.dumps(report))
    if findings:
        f = findings[0]
        print(f"error: {store.root} holds {len(findings)} entr{'y' if len(findings) == 1 else 'ies'} the store did not "
              f"write (first: {_rel(store, f.path)}: {f.problem}); nothing was changed there: move them out of the store",
              file=sys.stderr)
        return 2
    return rc


def require_store(store) -> None:
    """Refuse a folder where no store exists (missing, or empty): "verified 0 artifacts" would hide
    that the store meant is elsewhere."""
    if not store.root.is_dir() or not any(store.root.iterdir()):
        raise UsageError(f"{store.where}: there is no store there ({'no such folder' if not store.root.is_dir() else 'an empty folder'}); "
                         "check the path (--store DIR, or TUBENERF_STORE)")


def _rel(store, path: Path) -> str:
    return path.relative_to(store.root).as_posix()


def _built_with(m: dict | None) -> str:
    """``--profile P`` when the manifest names the one profile that built it (a sweep variant's
    -s is not recorded: the run that built it knows it)."""
    scopes = sorted({s.split("~")[0] for s in (m or {}).get("scopes") or [] if isinstance(s, str)})
    return f" --profile {scopes[0]}" if len(scopes) == 1 else ""


def _corrupt_line(m: dict, what: str, writable: bool, repairing: bool) -> str:
    head = f"corrupted: {m['stage']} key {m['key'][:16]}: {what}"
    sel = _built_with(m)
    if not writable:
        return (f"{head}; the store is read-only, so it stays in place and no run here can rebuild it; "
                f"make the store writable, then: tubenerf-flow verify --repair{sel}")
    if repairing:
        return f"{head}; rebuilding it now"
    return f"{head}; the next run of a target that needs {m['stage']} rebuilds it (now: tubenerf-flow verify --repair{sel})"


def _repair(pipe, profile: str, args, bad: set[tuple[str, str]], report: dict, say) -> int:
    """Rebuild the corrupted artifacts that the selection's plan holds, and below them what was
    built on them; name those it cannot rebuild (another profile or an older key): each line
    through ``say``, and in ``report``'s "repaired" and "not_repaired"."""
    order = pipe.plan(list(pipe.specs), profile, args.overrides)
    todo = pipe.repair_set(order)
    if todo:
        _before_building(pipe, todo)
        ui = _PlainUI(False)
        events = pipe.execute(order, jobs=args.jobs, report=ui.stage_done, only={n.plan_id for n in todo})
        failed = [e for e in events if e.status == "failed"]
        if failed:
            return _failed(failed[0], f"repairing {failed[0].stage} failed")
        for n in todo:
            if (n.stage, n.key) in bad:
                report["repaired"].append({"stage": n.stage, "key": n.key})
                say(f"repaired: {n.stage} key {n.key[:16]} (rebuilt)")
    left = sorted((stage, key) for stage, key in bad if not _intact(pipe.store, stage, key))
    for stage, key in left:
        report["not_repaired"].append({"stage": stage, "key": key})
        say(f"not repaired: {stage} key {key[:16]} is not built by this selection (profile {profile}"
              f"{''.join(' -s ' + o for o in args.overrides)}); the run that built it rebuilds it, or: "
              f"tubenerf-flow verify --repair{_built_with(pipe.store.manifest(stage, key))} with the -s it was built with")
    pipe.save_caches()
    return 1 if left else 0


def _intact(store, stage: str, key: str) -> bool:
    m = store.manifest(stage, key)
    return m is not None and store.rehash_ok(store.object_path(m["output_digest"]), m["output_digest"])


def cmd_gc(args) -> int:
    pipe, _ = open_pipeline(args, write=not args.dry_run, create=False)
    findings = pipe.store.audit()
    if findings:
        f = findings[0]
        raise UsageError(f"gc: {pipe.store.root} holds {len(findings)} entr{'y' if len(findings) == 1 else 'ies'} the "
                         f"store did not write (first: {_rel(pipe.store, f.path)}: {f.problem}); nothing was deleted: "
                         "move them out of the store (tubenerf-flow verify lists them), then rerun gc")
    keep: set[tuple[str, str]] = set()
    for profile in pipe.config.profiles or [pipe.config.default_profile]:
        for n in pipe.plan(list(pipe.specs), profile, []):
            if n.key:
                keep.add((n.stage, n.key))
    for _, stage, keys in pipe.store.refs():
        keep.update((stage, k) for k in keys[: args.keep_last])
    entries = pipe.store.gc(keep, dry_run=args.dry_run)
    freed = sum(n for _, n in entries)
    if args.json:
        print(json.dumps({"dry_run": args.dry_run, "freed_bytes": freed, "kept": len(keep),
                          "entries": [{"path": _rel(pipe.store, p), "bytes": n} for p, n in entries]}))
        return 0
    for p, n in entries if args.dry_run else []:
        print(f"would remove {_rel(pipe.store, p)}  ({_size(n)})")
    print(f"{'would free' if args.dry_run else 'freed'} {_size(freed)} ({len(entries)} entries); kept {len(keep)} artifacts")
    return 0


def _size(n: int) -> str:
    return f"{n / 1e6:.1f} MB" if n >= 100_000 else f"{n / 1e3:.1f} kB"


def cmd_params(args) -> int:
    pipe, _ = open_pipeline(args, check_store=False)
    from tubenerf_flow.flow.config import _type_name
    from tubenerf_flow.flow.graph import field_docs

    for s in pipe.specs.values():
        docs = field_docs(s)
        if args.json:
            print(json.dumps({"stage": s.name, "doc": s.doc, "params": [
                {"key": f.name, "type": _type_name(f.type), "default": f.default,
                 "range": str(f.range) if f.range else None, "doc": " ".join(docs[f.name].split())}
                for f in s.fields]}, default=str))
            continue
        if args.markdown:
            print(f"\n### `{s.name}` — {s.doc}\n\n| key | type | default | range | meaning |\n|---|---|---|---|---|")
        else:
            print(f"\n{s.name}: {s.doc}")
        for f in s.fields:
            doc = " ".join(docs[f.name].split())
            if args.markdown:
                print(f"| `{s.name}.{f.name}` | {_type_name(f.type)} | `{f.default!r}` | {f.range or ''} | {doc} |")
            else:
                print(f"  {s.name}.{f.name} = {f.default!r}  ({_type_name(f.type)}{f', {f.range}' if f.range else ''})  {doc}")
    return 0


def cmd_view(args) -> int:
    """One .rrd of the chosen stages' artifacts; a stage not built yet is named, never half-logged."""
    from tubenerf_flow.flow.graph import GraphError  # noqa: F401 - keep import errors typed
    from tubenerf_flow.flow.hashing import hash_struct

    pipe, profile = open_pipeline(args)
    wanted = args.stages or list(pipe.specs)
    order = pipe.plan(wanted, profile, args.overrides)
    chosen = [n for n in order if n.stage in wanted]
    missing = [n for n in chosen if n.manifest is None]
    for n in missing:
        sel = (f" --profile {profile}" if args.profile else "") + "".join(f" -s {o}" for o in args.overrides)
        print(f"not built: {n.stage} ({n.state}); build it with: tubenerf-flow run {n.stage}{sel}", file=sys.stderr)
    built = [n for n in chosen if n.manifest is not None]
    if not built:
        raise UsageError("nothing to view: none of " + ", ".join(wanted) + " is built for this selection")
    out = check_user_path(args.out, "--out") if args.out else pipe.store.root / "views" / (
        f"{profile}-{hash_struct([n.key for n in built])[:12]}.rrd")
    from tubenerf_flow.logs.rerun_view import spawn_viewer, write_recording

    write_recording(out, [(n.stage, n.spec.file, n.manifest) for n in built])
    print(f"wrote {out} ({', '.join(n.stage for n in built)})\nopen it with: rerun {out}")
    if args.spawn:
        print(spawn_viewer(out))
    return 0


def cmd_inspect(args) -> int:
    """Every problem of a flight file, each with its fix; exit 0 when ``-s demo.source=FILE`` would import it."""
    from tubenerf_flow.flow.config import Resolver

    pipe, profile = open_pipeline(args)
    if "demo" not in pipe.specs:
        raise UsageError("inspect reads the topic names from the demo stage's parameters, and this project has no stages/demo.py")
    demo = Resolver(pipe.specs, pipe.config).variants(profile, args.overrides)[0].params["demo"]
    check_user_path(args.file, "FILE")  # a link loop or a link to nothing, refused as for every path given
    # the demo stage's own verdict (its read_config limits and ros_* mapping), as a run gets it before any stage
    report = pipe.specs["demo"].preflight(demo, args.file)
    print(json.dumps(report.to_json(), indent=1) if args.json else report.render())
    return 0 if report.usable else 2


def check_no_blank_values(parser: argparse.ArgumentParser, args) -> None:
    """Refuse an empty or blank value of any option or argument of the verb (``--profile ''``,
    ``--store '  '``, ``-s ''``), naming it: an empty value never means the option was left out."""
    verb = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices[args.verb]
    for action in verb._actions:
        values = getattr(args, action.dest, None)
        for v in values if isinstance(values, list) else [values]:
            if isinstance(v, str) and not v.strip():
                name = action.option_strings[0] if action.option_strings else action.metavar or action.dest
                raise UsageError(f"{name} {v!r}: an empty value; give one, or leave {name} out"
                                 if action.option_strings else f"{name} {v!r}: an empty value; name one")


INIT_HEADER = """\
# pipeline.toml, written by `tubenerf-flow init` (tubenerf-flow {version}): edit it to change runs.
# tubenerf-flow reads the pipeline.toml of the folder it runs in, or of the nearest folder above
# it (else its packaged default), and keeps its store in artifacts/ beside it.
# [profiles.<name>.<stage>] sets keys of one stage for `--profile <name>`; `tubenerf-flow params`
# lists every key with its default and meaning; `-s stage.key=value` wins over both.

"""


def cmd_init(args) -> int:
    """Write the packaged pipeline.toml, with a header, into DIR (made if missing); never overwrite one."""
    import tubenerf_flow

    folder = check_user_path(args.dir, "DIR")
    target = folder / "pipeline.toml"
    if os.path.lexists(target):
        raise UsageError(f"{target} exists; init never overwrites one: edit it, or move it away and rerun init")
    if folder.exists() and not folder.is_dir():
        raise UsageError(f"{args.dir}: not a folder; name the folder to write pipeline.toml in")
    text = INIT_HEADER.format(version=tubenerf_flow.__version__) + (builtin_root() / "pipeline.toml").read_text()
    folder.mkdir(parents=True, exist_ok=True)
    with open(target, "x", encoding="utf-8") as f:  # "x": nor one written since the check above
        f.write(text)
    print(f"wrote {target}; edit it, then run from {folder}: tubenerf-flow run train --profile tiny "
          f"(the store will be {folder / 'artifacts'})")
    return 0


def cmd_version() -> int:
    """``--version``: the package's, then those of the libraries that enter the stage keys (the
    stages' ``VERSIONS``, read as the keys read them)."""
    import tubenerf_flow
    from tubenerf_flow.flow.graph import discover
    from tubenerf_flow.flow.runner import _versions

    print(f"tubenerf-flow {tubenerf_flow.__version__}")
    specs = discover(locate(argparse.Namespace(project=None, config=None)).root)
    print("libraries that enter the stage keys:")
    for name, version in _versions({v for s in specs.values() for v in s.versions}, {}).items():
        print(f"  {name} {version}")
    return 0


VERBS = {"init": cmd_init, "run": cmd_run, "view": cmd_view, "status": cmd_status, "show": cmd_show, "dag": cmd_dag, "verify": cmd_verify,
         "gc": cmd_gc, "params": cmd_params, "inspect": cmd_inspect}


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    args.debug = getattr(args, "debug", False)  # --version has no verb
    if not args.verb and not args.version:
        parser.print_help()
        return 2
    from tubenerf_flow.flow.config import ConfigError
    from tubenerf_flow.flow.graph import GraphError
    from tubenerf_flow.flow.store import StoreError

    try:
        if args.version:
            return cmd_version()
        check_no_blank_values(parser, args)
        return VERBS[args.verb](args)
    except (ConfigError, GraphError, UsageError, StoreError, PathError) as e:
        if args.debug:
            raise
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as e:  # planning, hashing or building: the store only ever holds whole artifacts
        if args.debug:
            raise
        print("interrupted: finished stages are stored, nothing half-written is visible; rerun to resume",
              file=sys.stderr)
        return 128 + getattr(e, "signum", 2)  # 130 for SIGINT, 143 for SIGTERM (runner.Interrupted)
    except BrokenPipeError:  # `tubenerf-flow show … | head`: the reader left; say nothing more
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    except OSError as e:  # a store changed under us (permissions, a read-only remount): name it, no traceback
        in_the_way = (errno.ENOTDIR, errno.EISDIR, errno.EEXIST, errno.ELOOP, errno.ENAMETOOLONG)
        if args.debug or e.errno not in (errno.EACCES, errno.EPERM, errno.EROFS, errno.ENOSPC, errno.EDQUOT, *in_the_way):
            raise
        if e.errno in in_the_way:  # a file where the store keeps a folder, or the reverse
            print(f"error: {e.strerror}: {e.filename}; something is in the way there (a file where a folder should be, "
                  "or the reverse): move it (tubenerf-flow verify names what a store holds that it did not write)",
                  file=sys.stderr)
            return 2
        if e.errno in (errno.ENOSPC, errno.EDQUOT):
            from tubenerf_flow.flow.paths import no_space_message

            print(f"error: {no_space_message(e.filename, getattr(args, 'store', None) or 'the store')}", file=sys.stderr)
            return 2
        print(f"error: {e.strerror}: {e.filename}; fix its permissions or free space, or pass --store DIR elsewhere",
              file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
