"""Plan (keys, freshness and the reasons for it) and execute the stage graph.

Key = hash of (stage name, code digest, params, upstream *output* digests, library
versions, device where it matters, external input files). Keying on upstream output
digests gives early cutoff. A no-op rerun reads only manifests and file stats.
Cache policy lives here alone; executors only submit work and report.

SIGINT or SIGTERM to the runner (its pid alone, as supervisors send them, or its process group)
raises :class:`Interrupted` while stages run: the stage processes are stopped (SIGTERM, then
SIGKILL after ``STOP_GRACE_S``), their staging folders dropped, and nothing is committed.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from tubenerf_flow.flow.api import InputFile
from tubenerf_flow.flow.codedeps import CodeIndex, SourceCache
from tubenerf_flow.flow.config import ConfigError, PipelineConfig, Resolver, Variant, params_dict
from tubenerf_flow.flow.graph import StageSpec, import_path, topo_order
from tubenerf_flow.flow.hashing import hash_struct
from tubenerf_flow.flow.paths import NO_SPACE, naming
from tubenerf_flow.flow.store import FileDigests, LocalStore, _read_json, atomic_write_json, atomic_write_text

KEY_FORMAT = "tubenerf-key/1"
STOP_GRACE_S = 3.0
"""Seconds a stage process gets to stop after SIGTERM before it is killed."""


class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM reached the runner while stages ran; the exit code is 128 + ``signum``."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


@dataclass
class Node:
    """One stage of one variant (deduplicated across variants that share it)."""

    stage: str
    spec: StageSpec
    params: Any
    inputs: dict[str, "Node"]
    parts: dict
    plan_id: str
    scopes: list[str] = field(default_factory=list)
    labels: list[str] = field(default_factory=list)
    key: str | None = None
    manifest: dict | None = None
    state: str = "missing"
    reasons: list[str] = field(default_factory=list)
    corrupt: bool = False  # its manifest is there but its output is damaged or gone

    def compute_key(self) -> str | None:
        digests = {}
        for name, up in self.inputs.items():
            if up.manifest is None:
                return None
            digests[name] = up.manifest["output_digest"]
        self.parts["inputs"] = digests
        self.key = hash_struct([KEY_FORMAT, self.parts])
        return self.key


@dataclass
class Event:
    stage: str
    status: str  # cached | ran | failed
    key: str | None
    seconds: float
    message: str = ""
    log_path: str = ""
    bad_input: bool = False
    metrics: dict = field(default_factory=dict)
    no_space: bool = False  # a full disk: ``message`` is the whole story (the path, the free space, the fix)


class StageFailed(Exception):
    def __init__(self, event: Event):
        super().__init__(event.message)
        self.event = event


def _versions(names: set[str], cache: dict) -> dict[str, str]:
    """Installed versions of the named distributions, cached per environment."""
    out = {}
    for n in sorted(names):
        if n not in cache:
            from importlib import metadata

            try:
                cache[n] = metadata.version(n)
            except metadata.PackageNotFoundError:
                cache[n] = "absent"
        out[n] = cache[n]
    return out


class Pipeline:
    """A project (root with ``stages/`` and ``pipeline.toml``) bound to a store."""

    def __init__(self, root: Path, specs: dict[str, StageSpec], config: PipelineConfig, store: LocalStore,
                 device: str = "cpu", executor: dict | None = None, rehash: bool | None = None):
        self.root, self.specs, self.config, self.store = root, specs, config, store
        self.device = device
        self.executor = executor or {"kind": "local"}
        self.rehash = bool(store.settings.get("rehash_on_run", False)) if rehash is None else rehash
        """Rehash every reused output while planning (``run --verify``, or the store's setting
        ``"rehash_on_run": true`` in tubenerf-store.json): catches damage that kept size and mtime."""
        self.cache_path = store.root / "cache" / "code.json"
        cache = _code_cache(_read_json(self.cache_path))
        env_sig = [sys.prefix, _site_mtime()]
        self._versions_cache = cache["versions"] if cache["env"] == env_sig else {}
        self._env_sig = env_sig
        self.code = CodeIndex(root, cache["files"], SourceCache.default())
        self._files = FileDigests(store.root)
        self._procs: set = set()  # the running stage processes (subprocess.Popen), stopped on an interrupt
        self._procs_lock = threading.Lock()
        self.cluster: Any = None
        """While :meth:`execute` runs with a Ray address: the :class:`~tubenerf_flow.flow.ray_cluster.RayStages`
        that builds each stage as a task on the cluster (the runner stays the one committer)."""

    def save_caches(self) -> None:
        """Save what planning learnt (code and file digests); skipped on a store this user cannot
        write, or that no build has marked yet (the caches only save time)."""
        if not self.store.marked or not self.store.writable:
            return
        try:
            if self.code.dirty or self._versions_dirty:
                atomic_write_json(self.cache_path, {"files": self.code.cache, "env": self._env_sig,
                                                    "versions": self._versions_cache})
            self._files.save()
        except OSError:  # a full disk, a folder in the way: the caches only save time (the next run works them out again)
            pass
        self.config.save_cache()

    _versions_dirty = False

    # --- planning -------------------------------------------------------------------------
    def plan(self, targets: list[str], profile: str, overrides: list[str], force: set[str] = frozenset()) -> list[Node]:
        unknown = [t for t in targets + sorted(force) if t not in self.specs]
        if unknown:
            from tubenerf_flow.flow.config import _nearest

            t = unknown[0]
            raise ConfigError(f"unknown stage `{t}`{_nearest(t, self.specs)}; stages: {', '.join(self.specs)}")
        variants = Resolver(self.specs, self.config).variants(profile, overrides)
        nodes: dict[str, Node] = {}
        order: list[Node] = []
        n_versions = len(self._versions_cache)
        for v in variants:
            scope = profile + (f"~{hash_struct(v.label)[:10]}" if v.label else "")
            self._plan_variant(v, targets, scope, nodes, order)
        self._versions_dirty = len(self._versions_cache) != n_versions
        for node in order:
            self._freshness(node, force)
        return order

    def _plan_variant(self, v: Variant, targets, scope, nodes, order) -> None:
        used = lambda n: self.specs[n].used_inputs(v.params[n], v.params)  # noqa: E731
        local: dict[str, Node] = {}
        for name in topo_order(self.specs, targets, used):
            spec, params = self.specs[name], v.params[name]
            pdict = params_dict(params)
            parts = {
                "stage": name,
                "code": self.code.digest(spec.file),
                "params": pdict,
                "versions": _versions(set(spec.versions), self._versions_cache),
            }
            if spec.uses_device:
                parts["device"] = self.device
            files = self._input_files(spec, params)
            if files:
                parts["files"] = files
            ups = {i: local[i] for i in used(name)}
            plan_id = hash_struct(["plan", parts, {i: u.plan_id for i, u in ups.items()}])
            node = nodes.get(plan_id)
            if node is None:
                node = nodes[plan_id] = Node(name, spec, params, ups, parts, plan_id)
                order.append(node)
            if scope not in node.scopes:
                node.scopes.append(scope)
            if v.label not in node.labels:
                node.labels.append(v.label)
            local[name] = node

    def _input_files(self, spec: StageSpec, params) -> dict[str, str]:
        out = {}
        for f in spec.fields:
            if f.type is InputFile or (isinstance(f.type, type) and issubclass(f.type, InputFile)):
                value = getattr(params, f.name)
                if not value:
                    continue
                out[f.name] = self._files.digest(_input_file(f"{spec.name}.{f.name}", value))
        return out

    def _freshness(self, node: Node, force: set[str]) -> None:
        key = node.compute_key()
        if key is not None:
            m = self.store.manifest(node.stage, key)
            if m is not None and node.stage not in force:
                if self._reusable(m):
                    node.manifest, node.state, node.reasons = m, "fresh", []
                    return
                node.state, node.corrupt = "stale", True
                node.reasons = ["output corrupted or missing: the next run rebuilds it"]
                return
        last = self._last_manifest(node)
        node.state = "stale" if last is not None else "missing"
        node.reasons = self._diff(node, last) if last is not None else ["never built"]
        if node.stage in force:
            node.reasons.insert(0, "forced")

    def _reusable(self, m: dict) -> bool:
        """The output ``m`` names is there as recorded (size and mtime of every file; with
        ``rehash``, every byte), or with other mtimes only and its bytes intact (a copied store)."""
        path = self.store.object_path(m["output_digest"])
        if self.store.intact(path, m["files"]):
            return not self.rehash or self.store.rehash_ok(path, m["output_digest"])
        return self.store.restamped(m)

    def _last_manifest(self, node: Node) -> dict | None:
        for scope in node.scopes:
            for k in self.store.ref(scope, node.stage):
                m = self.store.manifest(node.stage, k)
                if m is not None:
                    return m
        return None

    def _diff(self, node: Node, last: dict) -> list[str]:
        old, new = last["parts"], node.parts
        reasons = []
        for k in sorted(set(old["params"]) | set(new["params"])):
            a, b = old["params"].get(k, "∅"), new["params"].get(k, "∅")
            if a != b:
                reasons.append(f"params.{node.stage}.{k} {_short(a)}→{_short(b)}")
        for f in sorted(set(old["code"]) | set(new["code"])):
            if old["code"].get(f) != new["code"].get(f):
                reasons.append(f"code {f}")
        for name, up in node.inputs.items():
            if up.manifest is None:
                reasons.append(f"input {name} ({up.state})")
            elif old.get("inputs", {}).get(name) != up.manifest["output_digest"]:
                reasons.append(f"input {name}")
        for lib in sorted(set(old["versions"]) | set(new["versions"])):
            if old["versions"].get(lib) != new["versions"].get(lib):
                reasons.append(f"version {lib} {old['versions'].get(lib)}→{new['versions'].get(lib)}")
        if old.get("device") != new.get("device"):
            reasons.append(f"device {old.get('device')}→{new.get('device')}")
        if old.get("files") != new.get("files"):
            reasons.append("input file " + ", ".join(k for k in new.get("files", {}) if old.get("files", {}).get(k) != new["files"][k]))
        return reasons or ["output corrupted or missing: will rebuild"]

    # --- execution ------------------------------------------------------------------------
    def execute(self, order: list[Node], jobs: int = 1, force: set[str] = frozenset(),
                report: Callable[[Event], None] = lambda e: None,
                on_progress: Callable[[dict], None] = lambda e: None, after_stage: dict | None = None,
                only: set[str] | None = None) -> list[Event]:
        """Build what is not fresh, dependencies first, up to ``jobs`` stages at once (``only``: just
        these plan ids, e.g. :meth:`repair_set`). ``after_stage`` (``{"call": "package.module:function",
        "arg": ...}``) runs in each stage's process once its output is finished (see ``flow/worker.py``)."""
        import threading
        from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait

        events: list[Event] = []
        done: set[str] = {n.plan_id for n in order if n.state == "fresh" and n.stage not in force}
        failed: Event | None = None
        pending = [n for n in order if n.plan_id not in done and (only is None or n.plan_id in only)]
        running: dict = {}
        stop = threading.Event()
        remote = bool(pending) and self.executor.get("kind") == "ray" and bool(self.executor.get("address"))
        if remote:
            jobs = len(pending)  # every stage whose inputs are built goes to the cluster; Ray queues them
        with _signals_interrupt(), self._on_cluster(remote), ThreadPoolExecutor(max_workers=max(1, jobs)) as pool:
            try:
                while pending or running:
                    if failed is None:
                        for node in list(pending):
                            if len(running) >= max(1, jobs):
                                break
                            if all(u.plan_id in done for u in node.inputs.values()):
                                pending.remove(node)
                                fut = pool.submit(self._build, node, node.stage in force, on_progress, stop, after_stage)
                                running[fut] = node
                    if not running:
                        break
                    finished, _ = wait(list(running), return_when=FIRST_COMPLETED)
                    for fut in finished:
                        node = running.pop(fut)
                        try:
                            ev = fut.result()
                        except StageFailed as e:
                            ev = e.event
                            failed = failed or ev
                        events.append(ev)
                        report(ev)
                        if ev.status != "failed":
                            done.add(node.plan_id)
            except KeyboardInterrupt:
                stop.set()
                self._stop_workers()
                raise
        self.save_caches()
        return events

    @contextlib.contextmanager
    def _on_cluster(self, remote: bool):
        """With ``remote``, :attr:`cluster` connected to the Ray address for the block (closed once the
        builds' threads are done)."""
        if not remote:
            yield
            return
        from tubenerf_flow.flow.ray_cluster import RayStages

        self.cluster = RayStages(self.executor, self.root, self.store.root)
        try:
            self.cluster.start()
            yield
        finally:
            self.cluster.close()
            self.cluster = None

    def repair_set(self, order: list[Node]) -> list[Node]:
        """The nodes ``verify --repair`` rebuilds: each whose output is corrupt, and below it each
        that was built before (its key is known again once its inputs are rebuilt)."""
        chosen: dict[str, Node] = {}
        for n in order:  # dependencies first
            if n.corrupt or (n.key is None and any(u.plan_id in chosen for u in n.inputs.values())
                             and self._last_manifest(n) is not None):
                chosen[n.plan_id] = n
        return list(chosen.values())

    def sweep_reports(self, order: list[Node], targets: list[str], profile: str) -> list[Path]:
        """For a sweep, one report per target stage that defines ``sweep_report(variants)``:
        the built variants as (label, Artifact), written to ``<store>/reports/``."""
        out = []
        for t in targets:
            nodes = [n for n in order if n.stage == t and n.manifest is not None]
            fn = self.specs[t].sweep_report
            if fn is None or len(nodes) < 2:
                continue
            variants = [(", ".join(n.labels), self._artifact(n)) for n in nodes]
            path = self.store.root / "reports" / f"{t}-{profile}-{hash_struct([n.key for n in nodes])[:12]}.md"
            atomic_write_text(path, fn(variants))
            out.append(path)
        return out

    def summaries(self, order: list[Node], targets: list[str]) -> list[tuple[str, dict]]:
        """Per target stage that defines ``summary(variants)``: ``(stage, {"rows": [...], "reports": [...]})``
        over its built variants (one, or a sweep's), for the command line to print."""
        out = []
        for t in targets:
            fn = self.specs[t].summary
            nodes = [n for n in order if n.stage == t and n.manifest is not None]
            if fn is None or not nodes:
                continue
            out.append((t, fn([(", ".join(n.labels), self._artifact(n)) for n in nodes])))
        return out

    def _artifact(self, n: Node):
        from tubenerf_flow.flow.api import Artifact

        m = n.manifest
        return Artifact(n.stage, Path(m["output_path"]), m["output_digest"], m["params"], m["metrics"])

    def _build(self, node: Node, forced: bool, on_progress, stop, after_stage) -> Event:
        """:meth:`_build_one`; a full disk met by the runner's own writes (staging, the stage's spec, the
        manifest, the refs) fails the stage with one line naming the path, the free space and the fix."""
        from tubenerf_flow.flow.paths import no_space_message

        t0 = time.perf_counter()
        try:
            return self._build_one(node, forced, on_progress, stop, after_stage)
        except OSError as e:
            if e.errno not in NO_SPACE:
                raise
            if node.key and self.store.manifest(node.stage, node.key) is None:
                with contextlib.suppress(OSError):  # its build is not stored: nothing points at its log
                    (self.store.root / "logs" / node.stage / f"{node.key}.log").unlink()
            raise StageFailed(Event(node.stage, "failed", node.key, time.perf_counter() - t0,
                                    no_space_message(e.filename, self.store.root), no_space=True)) from None

    def _build_one(self, node: Node, forced: bool, on_progress, stop, after_stage) -> Event:
        from tubenerf_flow.flow.store import _rmtree

        t0 = time.perf_counter()
        key = node.compute_key()
        assert key is not None, "upstream must be built first"
        with self.store.lock(key):
            m = self.store.manifest(node.stage, key)
            if m is not None and not forced and self._reusable(m):
                node.manifest = m
                self._push_refs(node)
                return Event(node.stage, "cached", key, time.perf_counter() - t0, log_path=m.get("log_path", ""))
            if m is not None and not forced and self.store.object_path(m["output_digest"]).exists():
                self.store.quarantine(self.store.object_path(m["output_digest"]))
            staging = self.store.new_staging(key)
            try:
                log_path = self.store.log_path(node.stage, key)
                result = self._run_worker(node, staging, log_path, on_progress, stop, after_stage)
                seconds = time.perf_counter() - t0
                if stop.is_set():  # interrupted: commit nothing, even a stage that just finished
                    result = {"status": "error", "message": "interrupted"}
                if result.get("status") != "ok":
                    raise StageFailed(Event(node.stage, "failed", key, seconds, result.get("message", "stage failed"),
                                            str(log_path), result.get("status") == "bad_input",
                                            no_space=result.get("status") == "no_space"))
                digest, path, files = self.store.commit(staging)
            except BaseException as e:  # nothing half-built stays in staging/, whatever stopped the build
                with contextlib.suppress(OSError):
                    _rmtree(staging, retry_s=2.0)
                if isinstance(e, StageFailed) and e.event.no_space:
                    with contextlib.suppress(OSError):
                        log_path.unlink()  # cut short by the full disk; the one line says it all
                raise
            manifest = {
                "format": "tubenerf-manifest/1",
                "stage": node.stage,
                "key": key,
                "parts": node.parts,
                "params": node.parts["params"],
                "inputs": node.parts["inputs"],
                "output_digest": digest,
                "output_path": str(path),
                "files": files,
                "metrics": result.get("metrics", {}),
                "seconds": round(seconds, 3),
                "cpu_seconds": result.get("cpu_s"),
                "versions": {**node.parts["versions"], "python": sys.version.split()[0]},
                "device": self.device if node.spec.uses_device else None,
                "log_path": str(log_path),
                "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                "scopes": node.scopes,
            }
            self.store.put_manifest(manifest)
            node.manifest = manifest
            self._push_refs(node)
            return Event(node.stage, "ran", key, seconds, log_path=str(log_path), metrics=manifest["metrics"])

    def _push_refs(self, node: Node) -> None:
        for scope in node.scopes:
            if self.store.ref(scope, node.stage)[:1] != [node.key]:
                self.store.push_ref(scope, node.stage, node.key)

    def _stop_workers(self) -> None:
        """SIGTERM every running stage process, SIGKILL those still there after STOP_GRACE_S."""
        import subprocess

        if self.cluster is not None:
            self.cluster.cancel()
        with self._procs_lock:
            procs = list(self._procs)
        for proc in procs:
            with contextlib.suppress(ProcessLookupError):
                proc.terminate()
        deadline = time.monotonic() + STOP_GRACE_S
        for proc in procs:
            try:
                proc.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:  # busy in native code (COLMAP's mapper) or ignoring SIGTERM
                with contextlib.suppress(ProcessLookupError):
                    proc.kill()

    @contextlib.contextmanager
    def _tracked(self, proc, stop):
        """While the block runs, ``proc`` is among the stage processes an interrupt stops."""
        with self._procs_lock:
            self._procs.add(proc)
        if stop.is_set():
            proc.terminate()
        try:
            yield
        finally:
            with self._procs_lock:
                self._procs.discard(proc)

    def _run_worker(self, node: Node, staging: Path, log_path: Path, on_progress, stop, after_stage) -> dict:
        from tubenerf_flow.flow.store import _rmtree
        from tubenerf_flow.flow.worker import spawn

        spec = {
            "root": str(self.root),
            "stage": node.stage,
            "file": str(node.spec.file),
            "params": node.parts["params"],
            "inputs": {name: {"path": str(self.store.object_path(up.manifest["output_digest"])),
                              "digest": up.manifest["output_digest"], "params": up.manifest["params"],
                              "metrics": up.manifest["metrics"]}
                       for name, up in node.inputs.items()},
            "unused": [i for i in node.spec.inputs if i not in node.inputs],
            "out": str(staging),
            "device": self.device,
            "executor": self.executor,
            "log_path": str(log_path),
            "after_stage": after_stage,
            "runner_pid": os.getpid(),
        }
        # The spec, the result and the stage's TMPDIR live beside its staging folder, in the store:
        # whatever kills whom, nothing is left in the system temp directory (gc removes the folder
        # of a runner that died; its name carries the runner's pid as the staging folder's does).
        # Short names (r.PID.N/t): a process pool's fork server puts its socket in TMPDIR, and a
        # socket's path has at most 107 bytes (flow/executors.py).
        run_dir = staging.with_name("r." + staging.name.split(".", 1)[1])
        spec_path, result_path, tmp = run_dir / "spec.json", run_dir / "result.json", run_dir / "t"
        spec.update(result=str(result_path), tmp=str(tmp))
        if self.cluster is not None:  # built on a Ray node, its inputs and output sent as bytes
            result, rc = self.cluster.build(dict(spec, versions=node.parts["versions"]), staging, log_path, stop)
            return result or {"status": "error", "message": f"stage {node.stage} crashed on a Ray node (exit code {rc}); see {log_path}"}
        try:
            tmp.mkdir(parents=True)
            with naming(spec_path):
                spec_path.write_text(json.dumps(spec))
            env = dict(os.environ, TMPDIR=str(tmp),
                       PYTHONPATH=os.pathsep.join([*filter(None, [import_path(self.root)]), os.environ.get("PYTHONPATH", "")]))
            rc, piped = spawn(spec_path, env, on_progress, lambda proc: self._tracked(proc, stop))
            result = _read_json(result_path) or piped
        finally:
            _rmtree(run_dir, retry_s=2.0)  # a stage SIGKILLed outright may leave pool workers still writing
        if not result:
            from tubenerf_flow.flow.paths import nearly_full, no_space_message

            if nearly_full(staging):  # it died writing: the disk filled under it
                return {"status": "no_space", "message": no_space_message(None, staging)}
            result = {"status": "error", "message": f"stage {node.stage} crashed (exit code {rc}); see {log_path}"}
        return result


def _input_file(name: str, value: str) -> Path:
    """The regular file an ``InputFile`` parameter names (relative to the working folder): a link loop, a
    link to nothing, a folder or a FIFO is refused naming the parameter."""
    from tubenerf_flow.flow.paths import PathError, check_user_path, entry_kind

    try:
        path = check_user_path(value, name)
    except PathError as e:
        raise ConfigError(str(e)) from None
    kind = entry_kind(str(path))
    if kind != "file":
        what = {None: "no such file", "folder": "a folder, not a file"}.get(kind, f"{kind}, not a file")
        raise ConfigError(f"{name} = {value!r}: {what}; give the path of an existing file")
    return path


def _code_cache(data: Any) -> dict:
    """cache/code.json as {"files", "env", "versions"}, its bad parts dropped (it is only a cache)."""
    data = data if isinstance(data, dict) else {}
    files = data.get("files") if isinstance(data.get("files"), dict) else {}  # CodeIndex checks its own format
    versions = data.get("versions") if isinstance(data.get("versions"), dict) else {}
    return {"files": files, "env": data.get("env"), "versions": {k: v for k, v in versions.items() if isinstance(v, str)}}


@contextlib.contextmanager
def _signals_interrupt():
    """While the block runs, the first SIGINT or SIGTERM raises :class:`Interrupted` in the main
    thread (later ones are ignored while the stages stop); signals set to SIG_IGN stay ignored."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    fired: list[int] = []

    def handler(signum, frame):
        if not fired:
            fired.append(signum)
            raise Interrupted(signum)

    old = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    for s, h in old.items():
        if h is not signal.SIG_IGN:
            signal.signal(s, handler)
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def _short(v: Any) -> str:
    s = json.dumps(v) if not isinstance(v, str) else v
    return s if len(s) <= 40 else s[:37] + "..."


def _site_mtime() -> int:
    """mtime of the environment's site-packages folder: an install or an uninstall changes it.
    (``site`` is loaded already; ``sysconfig`` would cost a no-op 2 ms to import.)"""
    import site

    try:
        return os.stat(site.getsitepackages()[0]).st_mtime_ns
    except (OSError, AttributeError, IndexError):
        return 0
